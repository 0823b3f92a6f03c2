"""Actuator fault detection from the motor current: what the angle-only observer cannot see.

The paper's observer estimates the additive actuator fault from the plate angle alone. At rest a
plate held by stiction can take any friction torque within its break-away band, so a fault inside
that band's voltage (``Fs R / Kt``, 1.1 V for the DV-E5) leaves the angle where it is and cannot be
told from friction until the plate moves (measured: the paper's -1.5 V fault, applied during a
hold, was seen only at the next step, 1 s later). The ECU also measures the motor current, and the
fault sits at the motor terminals: over one period of constant applied voltage ``u`` the armature
obeys ``i+ = a i + (1 - a) (u + f - Kv w) / R`` with ``a = exp(-R Ts / L)``, so

    r = R (i+ - a i) / (1 - a) - u + Kv w_hat

reads the fault voltage directly, whatever the friction. ``r`` is low-passed and compared with a
threshold with hysteresis and debounce (``HysteresisDetector``), the same logic for the float and
the fixed-point law.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class HysteresisDetector:
    """On after ``on_steps`` samples above ``on`` plus the sample's ``allowance``, off after
    ``off_steps`` below ``off`` plus its ``steady_allowance``.

    The allowance is the adaptive threshold (``ThresholdFilter``): what the part's tolerances can
    explain at this instant must not raise a detection. Only its steady part (the parameters'
    errors, which last) may keep one from clearing: a fault that has ended leaves the estimate
    within the noise band plus the part's parameter error, whatever the transient; a threshold
    grown in a transient must not clear a fault that is still there (it would also forget the
    fault's kind). The values may be floats or fixed-point integers, in one unit."""

    on: float
    off: float
    on_steps: int
    off_steps: int
    detected: bool = False
    _count: int = 0

    def update(self, magnitude: float, allowance: float = 0, steady_allowance: float = 0) -> bool:
        if not self.detected:
            self._count = self._count + 1 if magnitude - allowance > self.on else 0
            if self._count >= self.on_steps:
                self.detected, self._count = True, 0
        else:
            self._count = self._count + 1 if magnitude - steady_allowance < self.off else 0
            if self._count >= self.off_steps:
                self.detected, self._count = False, 0
        return self.detected

    def reset(self) -> None:
        self.detected, self._count = False, 0


class ThresholdFilter:
    """The adaptive threshold: the armature observer's own fault channel applied to a bound of the
    model's error (ecu/DESIGN.md, "Robust fault diagnosis").

    A part that is not the calibrated one (``R'``, ``L'``, ``Kv'``), a speed estimate that is off
    and a gear backlash all enter the armature's equation exactly where an additive fault does,
    as an equivalent input error ``e``. The fault estimate is then ``f_hat = H (f + e)``, ``H`` the
    linear map from that input to the estimate, whose impulse response ``h`` the ECU computes from
    its certified gains (``impulse_response``). Where ``h >= 0`` (checked on load),
    ``|H e| <= H |e| <= H b`` for any bound ``b >= |e|``: running the same filter on ``b`` gives at
    every period the part of ``|f_hat|`` the part's tolerances can explain, and the detector
    watches what exceeds it. The state is the true current under ``b`` and the observer's copy:
    three numbers. ``update`` takes the bound of the period that has just ended (the current
    measured now tells it) and returns the bound of the estimate made now: the estimate made at
    ``k`` first sees the error of period ``k - 1``, so the filter is on time."""

    def __init__(self, a: tuple[float, ...], input_gain: float, gains: tuple[float, float]) -> None:
        self.a, self.input_gain, self.gains = a, input_gain, gains
        self.reset()

    def reset(self) -> None:
        self.current = self.current_estimate = self.fault_estimate = 0.0

    def update(self, bound_v: float) -> float:
        a, (l0, l1) = self.a, self.gains
        self.current = a[0] * self.current + self.input_gain * bound_v
        innovation = self.current - self.current_estimate
        self.current_estimate, self.fault_estimate = (
            a[0] * self.current_estimate + a[1] * self.fault_estimate + l0 * innovation,
            a[2] * self.current_estimate + a[3] * self.fault_estimate + l1 * innovation,
        )
        return self.fault_estimate


def impulse_response(
    a: tuple[float, ...], input_gain: float, gains: tuple[float, float], steps: int
) -> list[float]:
    """The fault estimate's response, period by period, to a unit input error in the first one."""
    response = ThresholdFilter(a, input_gain, gains)
    return [response.update(1.0 if step == 0 else 0.0) for step in range(steps)]


OFFSET_REGRESSOR = 0.25
"""The constant's regressor, against 1 A of current: holds draw nearly the same current, so that a
constant and a resistance error look alike over a few seconds; at a quarter, the constant takes
about 5 % of what the two share and learns only what persists uncorrelated with the current."""


class Identified:
    """Whether an identification (``ArmatureIdentification``, and the integer law's) has seen
    excitation enough to know the resistance and the motor constant: its ``excitation_current``
    and ``excitation_speed`` contractions reached their ``current_amount`` and ``speed_amount``."""

    excitation_current: float
    excitation_speed: float
    current_amount: float
    speed_amount: float

    @property
    def resistance_identified(self) -> bool:
        return self.excitation_current >= self.current_amount

    @property
    def constant_identified(self) -> bool:
        return self.excitation_speed >= self.speed_amount


@dataclass
class ArmatureIdentification(Identified):
    """Slow identification of the winding resistance and the motor constant while no fault is
    detected: normalised least mean squares of the fault estimate on ``[1, i, Kv w]``.

    With the observer fed ``u - dR i`` and ``Kv (1 + dk) w``, what is left of a resistance error is
    ``-(R' - R - dR) i`` and of a motor-constant error ``-(Kv' - Kv (1 + dk)) w``: they follow the
    current and the speed, an additive fault does neither, and the constant ``c`` takes it (and is
    not compensated: it is what a fault is). Each estimate is bounded to the calibration's
    tolerance; the caller updates only on clean data (no detection, the unidentifiable part of the
    error bound small). ``excitation_*`` integrate ``i^2`` and ``(Kv w)^2`` over the data used: the
    parameters count as identified past the calibration's amounts, and from then on follow the part
    at ``tracking_step`` only (a winding warms over minutes): a fault the threshold does not yet see
    would otherwise be learnt as the part within a second or two."""

    step: float
    """The normalised step until a parameter is identified ..."""
    tracking_step: float
    """... and after."""
    resistance_range: tuple[float, float]
    constant_range: tuple[float, float]
    offset_limit_v: float
    current_amount: float
    """The resistance counts as identified once its error has contracted by ``exp(-amount)``: each
    update contracts the error along the current's regressor by ``step i^2 / norm``, and
    ``excitation_current`` adds those up (an approximation: the three estimates share the data)."""
    speed_amount: float
    """The same for the motor constant, along ``Kv w``."""
    offset_v: float = 0.0
    resistance_error_ohm: float = 0.0
    constant_error: float = 0.0
    excitation_current: float = 0.0
    excitation_speed: float = 0.0

    def reset(self) -> None:
        self.offset_v = self.resistance_error_ohm = self.constant_error = 0.0
        self.excitation_current = self.excitation_speed = 0.0

    def update(self, fault_v: float, current_a: float, emf_v: float) -> None:
        error = fault_v - self.offset_v
        w = OFFSET_REGRESSOR
        step_share = self.step / (w * w + current_a * current_a + emf_v * emf_v)
        gain = step_share * error
        resistance_gain = gain * self.tracking_step / self.step if self.resistance_identified else gain
        constant_gain = gain * self.tracking_step / self.step if self.constant_identified else gain
        low, high = self.resistance_range
        self.resistance_error_ohm = min(
            max(self.resistance_error_ohm - resistance_gain * current_a, low), high
        )
        low, high = self.constant_range
        self.constant_error = min(max(self.constant_error - constant_gain * emf_v, low), high)
        limit = self.offset_limit_v
        self.offset_v = min(max(self.offset_v + w * w * resistance_gain, -limit), limit)
        self.excitation_current = min(
            self.excitation_current + step_share * current_a * current_a, self.current_amount
        )
        self.excitation_speed = min(self.excitation_speed + step_share * emf_v * emf_v, self.speed_amount)
