"""Run metrics from the recorded table: tracking error and the response to every target step.

Definitions (all on the true plate angle from ``TB_Truth`` against the target the ECU tracks, i.e.
after its clamp, from ``ECU_Estimates``):

* a step starts where the target jumps by more than ``step_threshold_rad`` between two samples;
  the first step runs from the plate's initial angle to the first target;
* ``t90_s``: from the step's start to the first sample at 90 % of the way from ``from_rad`` to
  ``to_rad``, None if never reached before the next step;
* ``overshoot_rad``: largest excursion beyond ``to_rad`` in the step's direction (0 if none);
* ``steady_state_error_rad``: largest ``|angle - to_rad|`` from ``settle_window_s`` after the start
  to the end of the step, None if the step is shorter than the window.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from etv_hil.plant_emulator.physics import ThrottleBody
from etv_hil.plant_emulator.profiles import ThrottleParameters

if TYPE_CHECKING:
    from etv_hil.tools.testbench.scenario import Scenario

STEP_THRESHOLD_RAD = 0.05


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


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
    error = table["target_rad"] - table["true_angle_rad"]
    error = error[np.isfinite(error)]
    steps = step_responses(table["time_s"], table["target_rad"], table["true_angle_rad"], settle_window_s)
    return {
        "rms_error_rad": _finite(float(np.sqrt(np.mean(error**2)))) if error.size else None,
        "max_abs_error_rad": _finite(float(np.max(np.abs(error)))) if error.size else None,
        "settle_window_s": settle_window_s,
        "steps": steps,
    }


FAULT_SETTLE_S = 0.1
"""Fault-estimate accuracy is judged from this long after the applied fault changes."""


def _rising_edges(flags: np.ndarray) -> np.ndarray:
    flags = flags.astype(bool)
    return np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))


def hold_phases(table: dict[str, np.ndarray], settle_window_s: float) -> np.ndarray:
    """Samples where the target is held (``settle_window_s`` after a step) and the applied fault
    has not changed for ``FAULT_SETTLE_S``."""
    time_s = table["time_s"]
    mask = np.isfinite(table["target_rad"]) & np.isfinite(table["est_fault_v"])
    target_changes = np.flatnonzero(np.abs(np.diff(table["target_rad"])) > STEP_THRESHOLD_RAD) + 1
    fault_changes = np.flatnonzero(np.abs(np.diff(table["applied_fault_v"])) > 1e-9) + 1
    for index, window in [(i, settle_window_s) for i in target_changes] + [
        (i, FAULT_SETTLE_S) for i in fault_changes
    ]:
        mask &= ~((time_s >= time_s[index]) & (time_s < time_s[index] + window))
    if time_s.size:
        mask &= time_s >= settle_window_s
    return mask


def fault_metrics(
    table: dict[str, np.ndarray], settle_window_s: float, accommodated_mode: int
) -> dict[str, object]:
    """Fault estimation and detection against the applied actuator fault (the plant's ground truth).

    * ``fault_estimate_error_v_max``: largest ``|f_hat - f|`` over the hold phases;
    * ``detection_delay_s``: for each onset of an applied fault, the time until the ECU reports the
      fault-accommodated mode (None if it does not before the fault ends);
    * ``false_detections``: entries into that mode while no fault is applied;
    * ``rms_error_during_faults_rad``: RMS tracking error while a fault is applied, and
      ``rms_error_during_faults_hold_rad`` the same over the hold phases only.
    """
    time_s = table["time_s"]
    fault = table["applied_fault_v"]
    detected = table["mode"] == accommodated_mode
    hold = hold_phases(table, settle_window_s)
    error = np.abs(table["est_fault_v"] - fault)[hold]
    faulty = np.abs(fault) > 1e-9
    delays: list[float | None] = []
    for onset in _rising_edges(faulty):
        end = onset + int(np.argmin(faulty[onset:])) if not faulty[onset:].all() else len(time_s)
        hits = np.flatnonzero(detected[onset:end])
        delays.append(float(time_s[onset + hits[0]] - time_s[onset]) if hits.size else None)
    false = [edge for edge in _rising_edges(detected) if not faulty[edge]]
    tracking = (table["target_rad"] - table["true_angle_rad"])[faulty]
    tracking = tracking[np.isfinite(tracking)]
    return {
        "fault_estimate_error_v_max": float(error.max()) if error.size else None,
        "detection_delay_s": delays,
        "false_detections": len(false),
        "rms_error_during_faults_rad": float(np.sqrt(np.mean(tracking**2))) if tracking.size else None,
        "rms_error_during_faults_hold_rad": hold_rms_error_during_faults_rad(table, settle_window_s),
    }


def bang_bang_t90_s(
    parameters: ThrottleParameters,
    friction: str,
    from_rad: float,
    to_rad: float,
    period_s: float = 0.001,
    substeps: int = 20,
    limit_s: float = 1.0,
) -> float | None:
    """The physical limit of a step: the plant from rest at ``from_rad`` driven at full supply
    voltage towards ``to_rad``, time to 90 % of the way (no noise, no fault, no controller)."""
    body = ThrottleBody(parameters, friction, initial_angle_rad=from_rad)  # type: ignore[arg-type]
    direction = math.copysign(1.0, to_rad - from_rad)
    goal = 0.9 * abs(to_rad - from_rad)
    for step in range(1, round(limit_s / period_s) + 1):
        body.advance(direction * parameters.supply_voltage_v, period_s, substeps)
        if (body.state.angle_rad - from_rad) * direction >= goal:
            return step * period_s
    return None


def hold_rms_error_during_faults_rad(table: dict[str, np.ndarray], settle_window_s: float) -> float | None:
    """RMS tracking error over the hold phases while a fault is applied: what fault accommodation
    is for (the step transients are the same for every controller and would drown it)."""
    mask = hold_phases(table, settle_window_s) & (np.abs(table["applied_fault_v"]) > 1e-9)
    error = (table["target_rad"] - table["true_angle_rad"])[mask]
    error = error[np.isfinite(error)]
    return float(np.sqrt(np.mean(error**2))) if error.size else None


def evaluate_run(
    table: dict[str, np.ndarray], scenario: Scenario, accommodated_mode: int
) -> dict[str, object]:
    """Every metric of a recorded run: tracking, each step against its physical limit (the plant as
    the scenario made it, driven bang-bang), fault estimation and detection."""
    tracking = run_metrics(table, scenario.settle_window_s)
    parameters = scenario.plant_parameters()
    for step in tracking["steps"]:  # type: ignore[union-attr]
        limit = bang_bang_t90_s(
            parameters, scenario.friction, step["from_rad"], step["to_rad"], scenario.control_period_s
        )
        step["bang_bang_t90_s"] = limit
        step["t90_vs_bang_bang"] = step["t90_s"] / limit if step["t90_s"] and limit else None
    return tracking | fault_metrics(table, scenario.settle_window_s, accommodated_mode)
