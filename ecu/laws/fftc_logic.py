"""The FFTC's decisions, written once for both of its arithmetics.

The float law (``ecu.laws.fftc``) and the integer law (``ecu.laws.fftc_fixed``) compute the same
equations in two number systems, and the generated C (``ecu.firmware``) is checked bit for bit
against the integer law. What must never differ between them is the logic: when the target is a
step or a ramp, when the plate is held, sticks or breaks away, when a fault is additive or a loss
of effectiveness, when the motor crosses the gear's backlash. Each part here holds that logic and
its state once, and builds itself from the law's constants (``LawConstants``, below,
the calibration's settings) through the law's numbers: ``FloatNumbers`` or ``FixedNumbers``, which
quantise each constant in the format named here and do the few operations whose arithmetic differs
(a product in a Q format, a division rounded to nearest, a saturation). So the float and the integer
law cannot take different branches on the same signals, nor build a part from different constants.

Comparisons are written so that they mean the same in both systems: ``2 * abs(e) < band`` rather
than ``abs(e) < 0.5 * band`` (exact for floats, and the integer law has no 0.5), ``rate * last > 0``
for "the same sign".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from etv_hil.ecu.laws.fault_detection import HysteresisDetector
from etv_hil.ecu.laws.fixed_point import Coefficient, coefficient, divide, product, saturate32, to_fixed
from etv_hil.ecu.model.ts_model import back_emf_speed_share

if TYPE_CHECKING:
    from etv_hil.ecu.calibration import EcuCalibration, FftcSettings

N = TypeVar("N", int, float)
"""A number of the law's arithmetic: a float, or an integer in the Q format of its signal."""

# The Q formats of the integer law's signals (the table in ecu.laws.fftc_fixed's docstring).
Z = 24
W = 20
ACC = 16
V = 24
I = 24  # noqa: E741 - the current's format, named like the others
MU = 30
M2 = 20
R = 24
X = 24

MIN_EFFECTIVENESS = 0.2
"""A fitted effectiveness below this is not compensated further: dividing by it would turn the
command's noise into volts (and a bridge that weak is a case for limp-home, not for a gain)."""


@dataclass(frozen=True)
class LawConstants:
    """The law's constants derived from its calibration, in floats and computed once for both
    arithmetics: the float law uses them as they are, the integer law (``ecu.laws.fftc_fixed``)
    quantises each in its format (most of them through the parts below), and the generated C gets
    those integers. Periods are counted at
    the calibration's control period."""

    detect_on_periods: int
    detect_off_periods: int
    prediction_periods: int
    """The target is extrapolated for this many periods without a new frame (``TargetPredictor``)."""
    decay: float
    """``a = exp(-R Ts / L)``: the armature current's decay over a period."""
    current_average: float
    """``(1 - a) L / (R Ts)``: where the current's mean over the period lies on its way from the
    measured towards the steady current (the armature's exact solution)."""
    speed_share: float
    """Where in the period the back-EMF speed is taken (``back_emf_speed_share``)."""
    residual_weight: float
    """The paper variant's residual low-pass weight."""
    velocity_gain: float
    """The slew's velocity loop, V per rad/s."""
    delay_s: float
    """The current's lag ``L / R`` and the loop's dead time the slew allows for."""
    x_inverse: tuple[float, float, float]
    """``X^-1`` of the PDC's certified ellipsoid ``{x : x^T X^-1 x <= 1}``: [0][0], [0][1], [1][1]."""
    coulomb_v: float
    """The Coulomb friction as a voltage."""
    breakaway_ramp_v: float
    """The break-away push's growth per period ..."""
    push_limit_v: float
    """... and its limit."""
    breakaway_debounce_periods: int
    crossing_weight: float
    """The compensation's low-pass weight while the motor may cross the backlash."""
    fit_settle_periods: int
    excitation_v2: float
    """The demand's variance the effectiveness fit needs."""
    unexplained_share: float
    """``corr^2`` below which a detected fault is additive."""

    @classmethod
    def of(cls, calibration: EcuCalibration) -> LawConstants:
        throttle, s, model = calibration.throttle, calibration.fftc.settings, calibration.fftc.model
        period = calibration.period_s

        def periods(seconds: float) -> int:
            return max(1, round(seconds / period))

        x = calibration.fftc.document["controller"]["X"]
        det = x[0][0] * x[1][1] - x[0][1] * x[1][0]
        coulomb_v = throttle.coulomb_friction_nm * throttle.volts_per_nm
        return cls(
            detect_on_periods=periods(s.detect_on_s),
            detect_off_periods=periods(s.detect_off_s),
            prediction_periods=round(s.prediction_frames * 0.01 / period),
            decay=math.exp(-throttle.resistance_ohm * period / throttle.inductance_h),
            current_average=(
                (1 - math.exp(-throttle.resistance_ohm * period / throttle.inductance_h))
                * throttle.inductance_h
                / (throttle.resistance_ohm * period)
            ),
            # The speed rises through the period (by up to 2.4 rad/s in a slew at 2 ms), and the
            # armature weighs the late part of its back-EMF more: for a speed linear in time the
            # exact solution of L di/dt = -R i - K w + u is the ZOH one at the speed taken this
            # share of the way from the period's start to its end (a first-order hold of the
            # back-EMF; 0.58 at 1 ms).
            speed_share=back_emf_speed_share(throttle, period),
            residual_weight=period / (s.residual_filter_s + period),
            velocity_gain=s.velocity_loop / (model.input_gain * period),
            delay_s=throttle.inductance_h / throttle.resistance_ohm + s.braking_delay_periods * period,
            x_inverse=(x[1][1] / det, -x[0][1] / det, x[0][0] / det),
            coulomb_v=coulomb_v,
            breakaway_ramp_v=s.breakaway_ramp_v_s * period,
            push_limit_v=s.breakaway_limit * coulomb_v,
            breakaway_debounce_periods=periods(s.breakaway_debounce_s),
            crossing_weight=period / (s.crossing_compensation_filter_s + period),
            fit_settle_periods=periods(s.effectiveness_settle_s),
            excitation_v2=s.effectiveness_excitation_v**2,
            unexplained_share=1.0 - s.effectiveness_explained,
        )


class FloatNumbers:
    """The float law's numbers: a constant is its value, formats are ignored, nothing saturates."""

    zero = 0.0
    one = 1.0

    def __init__(self, period_s: float) -> None:
        self.period = period_s

    @staticmethod
    def signal(value: float, frac: int) -> float:
        return value

    @staticmethod
    def gain(value: float) -> float:
        return value

    @staticmethod
    def add(a: float, b: float) -> float:
        return a + b

    @staticmethod
    def saturate(value: float) -> float:
        return value

    @staticmethod
    def scale(x: float, x_frac: int, c: float, out_frac: int) -> float:
        return x * c

    @staticmethod
    def ratio(a: float, b: float, out_frac: int) -> float:
        return a / b

    @staticmethod
    def mul_div(a: float, b: float, c: float) -> float:
        return a * b / c

    @staticmethod
    def toward(value: float, target: float, weight: float, frac: int) -> float:
        return value + weight * (target - value)

    def per_periods(self, x: float, x_frac: int, out_frac: int, periods: int) -> float:
        """``x`` per ``periods`` control periods (a rate)."""
        return x / (periods * self.period)

    def over_periods(self, x: float, x_frac: int, out_frac: int, periods: int) -> float:
        """A rate ``x`` over ``periods`` control periods."""
        return x * periods * self.period


class FixedNumbers:
    """The integer law's numbers: a signal's constant in its Q format (``to_fixed``), a gain in the
    format its value needs (``coefficient``); products exact and rounded once, divisions rounded to
    nearest, stores saturated to 32 bits (``ecu.laws.fixed_point``)."""

    zero = 0
    one = 1 << MU

    def __init__(self, period_s: float) -> None:
        self.period = coefficient(period_s)
        self.per_period = coefficient(1.0 / period_s)

    signal = staticmethod(to_fixed)
    gain = staticmethod(coefficient)
    saturate = staticmethod(saturate32)

    @staticmethod
    def add(a: int, b: int) -> int:
        return saturate32(a + b)

    @staticmethod
    def scale(x: int, x_frac: int, c: Coefficient, out_frac: int) -> int:
        return product(x, x_frac, c.raw, c.frac, out_frac)

    @staticmethod
    def ratio(a: int, b: int, out_frac: int) -> int:
        """``a / b`` in ``Q(out_frac)`` for ``a`` and ``b`` in one format."""
        return divide(a << out_frac, b)

    @staticmethod
    def mul_div(a: int, b: int, c: int) -> int:
        return saturate32(divide(a * b, c))

    @staticmethod
    def toward(value: int, target: int, weight: Coefficient, frac: int) -> int:
        return saturate32(value + product(target - value, frac, weight.raw, weight.frac, frac))

    def per_periods(self, x: int, x_frac: int, out_frac: int, periods: int) -> int:
        per = self.per_period
        return divide(product(x, x_frac, per.raw, per.frac, out_frac), periods)

    def over_periods(self, x: int, x_frac: int, out_frac: int, periods: int) -> int:
        period = self.period
        return periods * product(x, x_frac, period.raw, period.frac, out_frac)


Numbers = FloatNumbers | FixedNumbers


def stop_pressed(y: N, predicted: N, low: N, high: N, zone: N) -> int:
    """-1 / +1 while the model drives the plate into the closed / open stop, else 0: within
    ``zone`` of a stop and predicted beyond it (the model has no stops)."""
    if y <= low + zone and predicted < low:
        return -1
    if y >= high - zone and predicted > high:
        return 1
    return 0


def held_on_stop(pressed: int, angle: N, speed: N, low: N, high: N, zero: N) -> tuple[N, N]:
    """The state kept on the stop it is pressed against, with no speed into it."""
    if pressed < 0:
        return low, max(speed, zero)
    if pressed > 0:
        return high, min(speed, zero)
    return angle, speed


class _Part:
    """A part of the law in its numbers: its state starts as a reset leaves it."""

    def __init__(self, numbers: Numbers) -> None:
        self._numbers = numbers
        self._zero = numbers.zero
        self.reset()

    def reset(self) -> None:
        raise NotImplementedError


class TargetPredictor(_Part, Generic[N]):
    """The target between setpoint frames (ecu/DESIGN.md, "The reference model"): the last frame's
    value moved on at its estimated speed.

    The speed is the setpoint's increment per frame, once two consecutive increments agree: a single
    jump is a step (small or large), not the start of a ramp, and extrapolating it would overshoot
    the new setpoint for a frame. An increment faster than ``step_speed`` is a step whatever follows
    (the reference model slews to it). Without a new frame the target is extrapolated for at most
    ``max_steps`` periods, then held. The target in Q(Z), its speed in Q(W), its acceleration in
    Q(ACC)."""

    def __init__(self, numbers: Numbers, step_speed: N, max_steps: int) -> None:
        self.step_speed = step_speed
        self.max_steps = max_steps
        super().__init__(numbers)

    @classmethod
    def of(cls, numbers: Numbers, constants: LawConstants, settings: FftcSettings) -> TargetPredictor:
        return cls(numbers, numbers.signal(settings.step_speed_rad_s, W), constants.prediction_periods)

    def reset(self) -> None:
        self.setpoint: N | None = None
        self.speed = self.acceleration = self.last_rate = self._zero
        self.since = 0

    def update(self, z_setpoint: N, fresh: bool) -> tuple[N, N, N]:
        """``(position, speed, acceleration)`` of the target this period."""
        zero, n = self._zero, self._numbers
        if self.setpoint is None:
            self.setpoint, self.since = z_setpoint, 0
        elif fresh:
            rate = n.per_periods(z_setpoint - self.setpoint, Z, W, self.since)
            last = self.last_rate
            step = abs(rate) > self.step_speed
            agree = rate * last > 0 and 2 * abs(rate - last) <= max(abs(rate), abs(last))
            if step or not agree:
                self.speed = self.acceleration = zero
            else:
                self.speed = rate
                self.acceleration = n.saturate(n.per_periods(rate - last, W, ACC, self.since))
            self.last_rate = zero if step else rate
            self.setpoint, self.since = z_setpoint, 0
        ahead = min(self.since, self.max_steps)
        self.since += 1
        position = n.add(self.setpoint, n.over_periods(self.speed, W, Z, ahead))
        if ahead >= self.max_steps:  # the frames stopped: hold, do not run away
            return position, zero, zero
        return position, self.speed, self.acceleration


class FrictionCompensation(_Part, Generic[N]):
    """The disturbance compensation ``d_c`` of eq. (29) for the next period (ecu/DESIGN.md,
    "Friction"). While the plate moves, ``d_c = d_hat`` cancels what the model does not know (in a
    hold while the motor may cross the backlash, low-passed by ``follow(d_c, d_hat)``: the estimate
    swings with the gear's free play, and followed at once its swings sustained a 20-25 Hz limit
    cycle). At rest within the hold deadband ``d_c = 0`` leaves the stiction band centred, so that a
    fault's torque must exceed the whole break-away friction to move the plate. Stuck beyond the
    deadband for ``debounce`` periods, the Coulomb voltage breaks the plate away, ramping up by
    ``ramp`` a period up to ``push_limit``; back within half the deadband, it holds again (a
    hysteresis, so that the push does not flicker). Angles in Q(Z), speeds Q(W), voltages Q(V)."""

    def __init__(self, numbers: Numbers, constants: LawConstants, settings: FftcSettings) -> None:
        n, k = numbers, constants
        self.rest_speed = n.signal(settings.rest_speed_rad_s, W)
        self.deadband = n.signal(settings.hold_deadband_rad, Z)
        self.debounce = k.breakaway_debounce_periods
        # the Coulomb voltage, the push's growth a period and its limit, all voltages
        self.coulomb, self.ramp, self.push_limit = (
            n.signal(volts, V) for volts in (k.coulomb_v, k.breakaway_ramp_v, k.push_limit_v)
        )
        self.crossing_weight = n.gain(k.crossing_weight)
        super().__init__(n)

    def reset(self) -> None:
        self.compensation = self._zero
        self.stuck_periods = 0
        self.breaking_away = False

    def update(
        self, z_t: N, v_t: N, reference: list[N], estimate: list[N], disturbance: N, crossing: bool
    ) -> None:
        """One period on, from the target, the reference model's and the observer's state, the
        disturbance estimate and whether the motor may be crossing the backlash."""
        rest_speed, deadband = self.rest_speed, self.deadband
        # The reference model rests at the target: a hold, whatever the plate does.
        holding = v_t == 0 and abs(reference[1]) < rest_speed and abs(reference[0] - z_t) < deadband
        if not (holding and abs(estimate[1]) < rest_speed):
            if holding and crossing:
                self.compensation = self._numbers.toward(
                    self.compensation, disturbance, self.crossing_weight, V
                )
            else:
                self.compensation = disturbance
            self.stuck_periods = 0
            self.breaking_away = False
            return
        error = z_t - estimate[0]
        # Beyond the deadband for the debounce (the angle's noise alone must not start it).
        self.stuck_periods = self.stuck_periods + 1 if abs(error) > deadband else 0
        if self.stuck_periods >= self.debounce:
            self.breaking_away = True
        elif 2 * abs(error) < deadband:
            self.breaking_away = False
        if not self.breaking_away:
            self.compensation = self._zero
            return
        sign = 1 if error > 0 else -1
        push = max(-sign * self.compensation, self.coulomb)
        push = min(push + self.ramp, self.push_limit)
        self.compensation = -sign * push


class FaultClassifier(_Part, Generic[N]):
    """Additive fault or loss of effectiveness (ecu/DESIGN.md, "Faults"), the kind by its name in
    ``FAULT_KINDS`` of ``ecu.laws.fftc``.

    The terminal error is fitted against the *demand* ``u_n`` (what the law wants the terminals to
    get, before any fault compensation). An additive error does not follow the demand; a loss of
    effectiveness does: whichever way it is compensated (as additive, or as a gain with the armature
    observer taking the rest), at a steady demand the command settles at ``u_n / eta`` and the error
    at ``f = (eta - 1) u = (1 - 1/eta) u_n``. Against the command itself an additive fault would
    look like a gain: its compensation moves the command with the fault. The fit starts once the
    loop has absorbed the fault's onset (``settle`` periods); once the demand has varied enough
    (``excitation``, V^2) and the fit explains the error, a loss beyond ``threshold`` is compensated
    as a gain ``eta = effectiveness_of(slope) = 1 / (1 - slope)`` (and the fit goes on refining
    it); an additive verdict stays open to a loss later data show. The effectiveness in Q(MU), the
    fit's variance in Q(M2).

    ``fit`` offers ``reset``, ``update(u, f)``, ``variance``, ``slope`` and ``explains(share)``
    (``corr(f, u)^2 >= share``)."""

    def __init__(self, numbers: Numbers, fit: Any, constants: LawConstants, settings: FftcSettings) -> None:
        n = numbers
        self.fit = fit
        self.settle = constants.fit_settle_periods
        self.excitation = n.signal(constants.excitation_v2, M2)
        self.threshold = n.signal(settings.effectiveness_threshold, MU)
        self.explained = n.gain(settings.effectiveness_explained)
        self.unexplained = n.gain(constants.unexplained_share)
        self.min_effectiveness = n.signal(MIN_EFFECTIVENESS, MU)
        self._one = n.one
        super().__init__(n)

    def reset(self) -> None:
        self.kind = "None"
        self.effectiveness = self._one
        self.since_detection = 0
        self.fit.reset()

    def detected_as_additive(self, detected: bool) -> None:
        """The paper variant's verdict: any detected fault is additive (its observer sees no gain)."""
        self.kind = "Additive" if detected else "None"

    def update(self, detected: bool, demand: N, fault: N) -> None:
        """One period of the detector's verdict ``detected``, the demand ``u_n`` and the fault
        estimate as the terminal error it makes now."""
        one = self._one
        if not detected:
            self.kind, self.effectiveness = "None", one
            return
        if self.kind == "None":
            self.fit.reset()
            self.kind = "Undetermined"
            self.since_detection = 0
        self.since_detection += 1
        if self.since_detection <= self.settle:
            return
        fit = self.fit
        fit.update(demand, fault)
        if fit.variance() < self.excitation:
            return
        slope = fit.slope()
        effectiveness = self._numbers.ratio(one, one - slope, MU) if slope < 0 else one
        loss = one - effectiveness
        if loss > self.threshold and fit.explains(self.explained):
            self.kind = "Effectiveness"
            self.effectiveness = max(effectiveness, self.min_effectiveness)
        elif self.kind != "Effectiveness" and (
            # Additive only when the data say so: a clearly small slope, or an error the demand
            # does not explain; in between the verdict stays Undetermined (no guess on CAN).
            2 * loss < self.threshold or not fit.explains(self.unexplained)
        ):
            self.kind, self.effectiveness = "Additive", one


class BacklashCrossing(_Part, Generic[N]):
    """Whether, and how much faster than the plate, the motor may be moving while it crosses the
    gear's backlash after its torque reversed (ecu/DESIGN.md, "Robust fault diagnosis").

    A reversal is a current beyond ``reversal_current`` of the other sign (from rest too: which
    flank the gear rests on is not known). The fastest motor (the least inertia, ``a = Kt_max |i|
    / J_motor_min``) would then be at ``V = integral a dt`` having travelled ``S = integral V dt``;
    a motor ``k`` times heavier is at ``V / k`` and crosses the gap when ``S / k`` reaches it: so
    no motor is faster than ``V min(1, backlash / S)``, and once ``S`` exceeds ``travel_limit`` (the
    slowest one's travel), every motor has crossed. ``V`` in Q(W), ``S`` and the gap in Q(Z), the
    current in Q(I); the fastest motor accelerates by ``Kt_max |i| / J_motor_min`` (Q(ACC))."""

    def __init__(self, numbers: Numbers, robust: Any) -> None:
        """``robust``: the bounds of ``ecu.laws.fftc.RobustDiagnosis``."""
        n = numbers
        self.backlash = n.signal(robust.backlash_rad, Z)
        self.travel_limit = n.signal(robust.backlash_travel_rad, Z)
        self.reversal_current = n.signal(robust.reversal_current_a, I)
        self.acceleration_gain = n.gain(robust.backlash_acceleration)
        super().__init__(n)

    def reset(self) -> None:
        self.current_sign = 0
        self.crossing = False
        self.excess_speed = self.excess_travel = self._zero

    def on_current(self, current: N) -> None:
        """Start a crossing when the motor current reverses."""
        limit = self.reversal_current
        sign = 1 if current > limit else -1 if current < -limit else 0
        if sign and sign != self.current_sign:
            self.crossing = self.backlash > 0
            self.excess_speed = self.excess_travel = self._zero
            self.current_sign = sign

    def speed(self, current: N) -> N:
        """The motor's speed beyond the plate's this period, at most."""
        if not self.crossing:
            return self._zero
        n = self._numbers
        acceleration = n.scale(abs(current), I, self.acceleration_gain, ACC)
        self.excess_speed = n.add(self.excess_speed, n.scale(acceleration, ACC, n.period, W))
        self.excess_travel = n.add(self.excess_travel, n.scale(self.excess_speed, W, n.period, Z))
        if self.excess_travel > self.travel_limit:
            self.crossing = False
            return self._zero
        if self.excess_travel <= self.backlash:
            return self.excess_speed
        return self._numbers.mul_div(self.excess_speed, self.backlash, self.excess_travel)


class FftcParts:
    """What both laws hold alike: their parts, each reset by ``reset_parts``, and what they tell of
    the actuator from their ``detector`` and their ``faults``."""

    target: TargetPredictor
    friction: FrictionCompensation
    faults: FaultClassifier
    backlash: BacklashCrossing
    detector: HysteresisDetector
    threshold: Any
    """The armature observer's fault channel on the error bound's transient part ..."""
    steady_threshold: Any
    """... and on its steady part (``ecu.laws.fault_detection.ThresholdFilter`` and its integers)."""
    identification: Any
    """The resistance and motor constant's identification (``ArmatureIdentification`` and its
    integers)."""

    ZEROED: tuple[str, ...]
    """The law's state a reset zeroes, by attribute name (each law names its own)."""
    reference: list
    """The reference model's angle and speed (eq. 25)."""
    estimate: list
    """The observer's angle and speed."""
    _last_period: tuple
    """The measured current, back-EMF speed and speed error bound of the last period."""
    _previous: tuple | None
    """The paper variant's current, applied voltage and estimated speed of the previous period."""

    def reset_state(self, angle: N, zero: N) -> None:
        """The plate at ``angle`` (relative to the model's rest angle) at rest, in the law's numbers:
        the parts reset, the reference model and the observer there, every other state zero."""
        self.reset_parts()
        self.reference = [angle, zero]
        self.estimate = [angle, zero]
        for name in self.ZEROED:
            setattr(self, name, zero)
        self._last_period = (zero, zero, zero)
        self._previous = None

    def reset_parts(self) -> None:
        for part in (
            self.target,
            self.friction,
            self.faults,
            self.backlash,
            self.detector,
            self.threshold,
            self.steady_threshold,
            self.identification,
        ):
            part.reset()

    @property
    def fault_detected(self) -> bool:
        return self.detector.detected

    @property
    def fault_kind(self) -> str:
        """One of ``FAULT_KINDS`` (``ecu.laws.fftc``)."""
        return self.faults.kind

    @property
    def effectiveness(self) -> float | int:
        """The identified effectiveness ``eta`` of the actuator, 1 (or Q30's one) unless a loss
        is identified."""
        return self.faults.effectiveness
