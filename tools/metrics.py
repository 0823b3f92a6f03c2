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

import numpy as np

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
