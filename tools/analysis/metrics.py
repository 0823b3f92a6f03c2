"""Run metrics from the recorded table: tracking, the response to every target step, faults.

Definitions (all on the true plate angle from ``TB_Truth`` against ``requested_rad``, the bench's
reference at each control step limited to the ECU's target clamp):

* a step starts where the request jumps by more than ``step_threshold_rad`` between two samples;
  the first step runs from the plate's initial angle to the first request;
* ``t90_s``: from the step's start to the first sample at 90 % of the way from ``from_rad`` to
  ``to_rad``, None if never reached before the next step; ``bang_bang_t90_s`` is the fault-free
  plant driven at its full supply voltage, ``limit_t90_s`` the same plant with the faults active at
  the step's start, driven at the ECU's duty clamp: the best any controller of this ECU can do;
* ``overshoot_rad``: largest excursion beyond ``to_rad`` in the step's direction (0 if none);
* ``steady_state_error_rad``: largest ``|angle - to_rad|`` from ``settle_window_s`` after the start
  to the end of the step (fault reactions within it included), None if the step is shorter;
* a *hold* is a sample where the request has not changed for ``settle_window_s`` and the applied
  faults not for ``FAULT_SETTLE_S``: the fault estimate is judged there against the equivalent
  fault (the terminal voltage error the faults make now, ``equivalent_fault_v``);
* a *fault edge* is a change of the applied actuator faults; ``fault_edge_peak_error_rad`` is the
  largest tracking error within ``FAULT_EDGE_WINDOW_S`` after it, over samples whose request is
  settled (a step's own transient is not the fault's).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from etv_hil.plant_emulator.faults import ActiveFaults
from etv_hil.plant_emulator.physics import ThrottleBody
from etv_hil.plant_emulator.profiles import ThrottleParameters

if TYPE_CHECKING:
    from etv_hil.tools.testbench.scenario import Scenario

STEP_THRESHOLD_RAD = 0.05
FAULT_SETTLE_S = 0.1
"""Fault-estimate accuracy is judged from this long after the applied fault changes."""
FAULT_EDGE_WINDOW_S = 0.3
REQUEST_CHANGE_RAD = 1e-6
ACTUATOR_FAULT_KINDS = ("ActuatorVoltage", "ActuatorEffectiveness")


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _target(table: dict[str, np.ndarray]) -> np.ndarray:
    return table["requested_rad"] if "requested_rad" in table else table["target_rad"]


def step_responses(
    time_s: np.ndarray,
    target_rad: np.ndarray,
    angle_rad: np.ndarray,
    settle_window_s: float,
    step_threshold_rad: float = STEP_THRESHOLD_RAD,
) -> list[dict[str, float | None]]:
    valid = np.isfinite(target_rad)
    if not valid.any():
        return []
    first = int(np.argmax(valid))
    jumps = np.flatnonzero(np.abs(np.diff(target_rad[first:])) > step_threshold_rad) + first + 1
    starts = [first, *jumps.tolist()]
    ends = [*jumps.tolist(), len(time_s)]
    steps = []
    for index, (start, end) in enumerate(zip(starts, ends, strict=True)):
        to_rad = float(target_rad[start])
        from_rad = float(angle_rad[start]) if index == 0 else float(target_rad[start - 1])
        if abs(to_rad - from_rad) <= step_threshold_rad:
            continue
        direction = math.copysign(1.0, to_rad - from_rad)
        window = angle_rad[start:end]
        progress = (window - from_rad) * direction
        reached = np.flatnonzero(progress >= 0.9 * abs(to_rad - from_rad))
        t_start = float(time_s[start])
        t90 = float(time_s[start + reached[0]]) - t_start if reached.size else None
        overshoot = max(float(np.max((window - to_rad) * direction)), 0.0)
        settled = time_s[start:end] >= t_start + settle_window_s
        steady = float(np.max(np.abs(window[settled] - to_rad))) if settled.any() else None
        steps.append(
            {
                "t_start_s": t_start,
                "from_rad": from_rad,
                "to_rad": to_rad,
                "t90_s": t90,
                "overshoot_rad": overshoot,
                "steady_state_error_rad": steady,
            }
        )
    return steps


def run_metrics(table: dict[str, np.ndarray], settle_window_s: float) -> dict[str, object]:
    """Tracking metrics of a recorded run (see the module docstring for the definitions)."""
    target = _target(table)
    error = target - table["true_angle_rad"]
    error = error[np.isfinite(error)]
    steps = step_responses(table["time_s"], target, table["true_angle_rad"], settle_window_s)
    return {
        "rms_error_rad": _finite(float(np.sqrt(np.mean(error**2)))) if error.size else None,
        "max_abs_error_rad": _finite(float(np.max(np.abs(error)))) if error.size else None,
        "settle_window_s": settle_window_s,
        "steps": steps,
    }


def _rising_edges(flags: np.ndarray) -> np.ndarray:
    flags = flags.astype(bool)
    return np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))


def _since_change(time_s: np.ndarray, changes: np.ndarray, window_s: float) -> np.ndarray:
    """True where no change happened within the last ``window_s``."""
    quiet = np.ones(time_s.size, dtype=bool)
    for index in changes:
        quiet &= ~((time_s >= time_s[index]) & (time_s < time_s[index] + window_s))
    return quiet


def _column(table: dict[str, np.ndarray], name: str) -> np.ndarray:
    return np.nan_to_num(table[name]) if name in table else np.zeros_like(table["time_s"])


def actuator_fault_state(table: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where an additive fault is applied, where a loss of effectiveness is, and the samples where
    the applied actuator faults change (their edges)."""
    additive = np.abs(_column(table, "applied_fault_v")) > 1e-9
    loss = _column(table, "effectiveness_loss")
    effectiveness = (_column(table, "fault_effectiveness_active") > 0.5) | (loss > 1e-9)
    changes = np.flatnonzero(
        (np.abs(np.diff(_column(table, "applied_fault_v"))) > 1e-9)
        | (np.abs(np.diff(loss)) > 1e-9)
        | (np.diff(effectiveness.astype(int)) != 0)
    )
    return additive, effectiveness, changes + 1


def request_settled(table: dict[str, np.ndarray], settle_window_s: float) -> np.ndarray:
    """Samples whose request has not changed for ``settle_window_s`` (and not before it)."""
    time_s = table["time_s"]
    target = _target(table)
    changes = np.flatnonzero(np.abs(np.diff(target)) > REQUEST_CHANGE_RAD) + 1
    settled = _since_change(time_s, changes, settle_window_s) & np.isfinite(target)
    return settled & (time_s >= time_s[0] + settle_window_s) if time_s.size else settled


def hold_phases(table: dict[str, np.ndarray], settle_window_s: float) -> np.ndarray:
    """Holds: the request settled and the applied faults unchanged for ``FAULT_SETTLE_S``."""
    _, _, fault_changes = actuator_fault_state(table)
    hold = request_settled(table, settle_window_s) & np.isfinite(table["est_fault_v"])
    return hold & _since_change(table["time_s"], fault_changes, FAULT_SETTLE_S)


def _equivalent_fault(table: dict[str, np.ndarray]) -> np.ndarray:
    return table["equivalent_fault_v"] if "equivalent_fault_v" in table else _column(table, "applied_fault_v")


def fault_metrics(
    table: dict[str, np.ndarray], settle_window_s: float, accommodated_mode: int
) -> dict[str, object]:
    """Fault estimation and detection against the applied actuator faults (the plant's truth).

    * ``fault_estimate_error_v_max``: largest ``|f_hat - f|`` over the holds, ``f`` the equivalent
      fault; ``fault_estimate_error_v_rms`` its RMS there;
    * ``detection_delay_s``: for each onset of an actuator fault, the time until the ECU reports the
      fault-accommodated mode (None if it does not before the fault ends);
    * ``false_detections``: entries into that mode while no actuator fault is applied;
    * ``wrong_kind_reports``: samples where the ECU reports a fault's kind (``ActuatorFaultKind``)
      that is not the applied one, as a share of the samples with a fault applied and reported;
    * ``fault_edge_peak_error_rad``: per fault edge, the peak tracking error just after it;
    * ``rms_error_during_faults_rad`` (``..._hold_rad``: over the holds only).
    """
    time_s = table["time_s"]
    additive, effectiveness, edges = actuator_fault_state(table)
    faulty = additive | effectiveness
    detected = table["mode"] == accommodated_mode
    hold = hold_phases(table, settle_window_s)
    estimate_error = np.abs(table["est_fault_v"] - _equivalent_fault(table))[hold]
    delays: list[float | None] = []
    for onset in _rising_edges(faulty):
        end = onset + int(np.argmin(faulty[onset:])) if not faulty[onset:].all() else len(time_s)
        hits = np.flatnonzero(detected[onset:end])
        delays.append(float(time_s[onset + hits[0]] - time_s[onset]) if hits.size else None)
    false = [edge for edge in _rising_edges(detected) if not faulty[edge]]
    target = _target(table)
    tracking = target - table["true_angle_rad"]
    settled = request_settled(table, settle_window_s)
    peaks: list[float | None] = []
    for edge in edges:
        window = (time_s >= time_s[edge]) & (time_s < time_s[edge] + FAULT_EDGE_WINDOW_S) & settled
        values = np.abs(tracking[window])
        values = values[np.isfinite(values)]
        peaks.append(float(values.max()) if values.size else None)
    kinds = _column(table, "fault_kind")
    # Judged while a fault is applied: after it ends the detection holds for its off-debounce,
    # which is not a wrong kind.
    reported = detected & faulty & (kinds > 0)
    wrong = reported & (((kinds == 1) & ~additive) | ((kinds == 2) & ~effectiveness))
    during = tracking[faulty]
    during = during[np.isfinite(during)]
    held = tracking[hold & faulty]
    held = held[np.isfinite(held)]
    return {
        "fault_estimate_error_v_max": float(estimate_error.max()) if estimate_error.size else None,
        "fault_estimate_error_v_rms": float(np.sqrt(np.mean(estimate_error**2)))
        if estimate_error.size
        else None,
        "detection_delay_s": delays,
        "false_detections": len(false),
        "wrong_kind_reports": float(wrong.sum() / reported.sum()) if reported.any() else 0.0,
        "fault_edges_s": [float(time_s[edge]) for edge in edges],
        "fault_edge_peak_error_rad": peaks,
        "rms_error_during_faults_rad": float(np.sqrt(np.mean(during**2))) if during.size else None,
        "rms_error_during_faults_hold_rad": float(np.sqrt(np.mean(held**2))) if held.size else None,
    }


def bang_bang_t90_s(
    parameters: ThrottleParameters,
    friction: str,
    from_rad: float,
    to_rad: float,
    period_s: float = 0.001,
    substeps: int = 20,
    limit_s: float = 1.0,
    voltage_v: float | None = None,
    faults: ActiveFaults | None = None,
) -> float | None:
    """The physical limit of a step: the plant from rest at ``from_rad`` driven at a constant
    voltage (default its full supply) towards ``to_rad``, with ``faults`` on its terminals, time
    to 90 % of the way (no noise, no controller)."""
    body = ThrottleBody(parameters, friction, initial_angle_rad=from_rad)  # type: ignore[arg-type]
    direction = math.copysign(1.0, to_rad - from_rad)
    goal = 0.9 * abs(to_rad - from_rad)
    drive = parameters.supply_voltage_v if voltage_v is None else voltage_v
    faults = faults or ActiveFaults()
    voltage = direction * drive * (1.0 - faults.actuator_effectiveness_loss) + faults.actuator_voltage_v
    for step in range(1, round(limit_s / period_s) + 1):
        body.advance(voltage, period_s, substeps)
        if (body.state.angle_rad - from_rad) * direction >= goal:
            return step * period_s
    return None


def evaluate_run(
    table: dict[str, np.ndarray],
    scenario: Scenario,
    accommodated_mode: int,
    duty_limit_pct: float | None = None,
) -> dict[str, object]:
    """Every metric of a recorded run: tracking, each step against its physical limits (the plant as
    the scenario made it, driven bang-bang), fault estimation and detection."""
    tracking = run_metrics(table, scenario.settle_window_s)
    parameters = scenario.plant_parameters()
    schedule = scenario.faults
    for step in tracking["steps"]:  # type: ignore[union-attr]
        limit = bang_bang_t90_s(
            parameters, scenario.friction, step["from_rad"], step["to_rad"], scenario.control_period_s
        )
        step["bang_bang_t90_s"] = limit
        step["t90_vs_bang_bang"] = step["t90_s"] / limit if step["t90_s"] and limit else None
        if duty_limit_pct is not None:
            active = ActiveFaults()
            for fault in schedule:
                if fault.active_at(step["t_start_s"]) and fault.kind in (
                    "ActuatorVoltage",
                    "ActuatorEffectiveness",
                ):
                    active.add(fault.kind, fault.value)
            clamp = duty_limit_pct / 100 * parameters.supply_voltage_v
            reachable = bang_bang_t90_s(
                parameters,
                scenario.friction,
                step["from_rad"],
                step["to_rad"],
                scenario.control_period_s,
                voltage_v=clamp,
                faults=active,
            )
            step["limit_t90_s"] = reachable
            step["t90_vs_limit"] = step["t90_s"] / reachable if step["t90_s"] and reachable else None
    return tracking | fault_metrics(table, scenario.settle_window_s, accommodated_mode)
