"""The Fuzzy Fault Tolerant Controller (paper section 3) in discrete time, float reference version.

One ``step`` per control period, in the shifted state ``x = [theta - theta0, theta_dot]`` of the
T-S model (``ecu.model.ts_model``) and with the certified gains of the ECU's calibration
(``ecu.calibration``, section ``fftc``); ecu/DESIGN.md explains each part and why:

1. **Target** ("The reference model"): the setpoint arrives every 10 ms; its motion between frames
   is estimated (speed, acceleration) and extrapolated, unless it jumped faster than a pedal moves
   (a step), so that ramps, sines and pedal traces are followed without lag.
2. **Reference model** (eq. 25): the nominal T-S model driven towards the target. Near it, within
   a level set of the invariant ellipsoid where it is certified, by the PDC law ``u_r = u_ff -
   sum_j mu_j F_j (x_r - x_t)`` with the model-inverse feed-forward ``u_ff`` of the target's
   position, speed and acceleration; beyond, by a proximate time-optimal slew (a velocity loop on
   the braking curve of the model at the voltage it has left). Its input is limited to what the
   actuator can deliver now: the clamp, less the compensation the faults take.
3. **FTC law** (eq. 29): ``u_n = u_r + sum_j mu_j G_j (x_r - x_hat) - d_c`` is what the motor
   terminals should get; the command undoes the estimated actuator fault, ``u = (u_n - f_a) / eta``
   (``eta = 1``, ``f_a = f_hat``: the paper's ``-S f_hat`` with ``S = 1``, until a loss of
   effectiveness is identified), clamped to the duty limit. (The printed eq. 29 puts ``u`` inside
   the bracket of ``G_j``; eq. 32-33 need it outside.)
4. **Fault observer** ("The fault observer"): a cascade of two certified observers. The mechanics,
   driven by the measured current, estimate the state and the mechanical disturbance ``d``
   (friction, spring and preload errors); the armature, driven by the applied voltage, estimates the
   actuator fault ``f`` from the current. Friction cannot pass for a fault: it never enters the
   current's equation. The paper's angle-only PI observer (eq. 30) is the ``paper`` variant.
5. **Friction** ("Friction"): while the plate moves, ``d_c = d_hat`` cancels what the model does not
   know; at rest within the hold deadband ``d_c = 0`` leaves the stiction band centred, so that a
   fault's torque must exceed it to move the plate; at rest beyond the deadband the Coulomb voltage
   breaks the plate away, ramping up while it sticks.
6. **Faults** ("Faults"): the detector watches ``|f_hat|`` beyond an adaptive threshold, with
   hysteresis and debounce; a fit of ``f_hat = f_a + (eta - 1) u`` over the last half second tells
   an additive fault from a loss of effectiveness once the command has varied enough, and then the
   law compensates it as a gain.
7. **The part** ("Robust fault diagnosis"): the threshold is the armature observer's fault channel
   run on a bound of what the calibration's tolerances can make of the model's equations now; the
   winding resistance and the motor constant are identified while no fault is detected, fed to the
   observers as known inputs and compensated in the command.

The algebra is written out in scalars: this runs every millisecond.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from etv_hil.ecu.calibration import EcuCalibration, FftcCalibration, ObserverGains
from etv_hil.ecu.laws.fault_detection import ArmatureIdentification, HysteresisDetector, ThresholdFilter
from etv_hil.ecu.laws.fftc_logic import (
    BacklashCrossing,
    FaultClassifier,
    FftcParts,
    FloatNumbers,
    FrictionCompensation,
    LawConstants,
    TargetPredictor,
    held_on_stop,
    stop_pressed,
)
from etv_hil.ecu.laws.interface import ControlInputs, ControlOutputs

OBSERVERS = ("cascade", "paper")
FAULT_KINDS = ("None", "Additive", "Effectiveness", "Undetermined")
"""The kinds of actuator fault the detector tells, by their code: the DBC's ActuatorFaultKind value
table (a test ties the two) and the generated C's ``etv_fault_kind``."""


@dataclass(frozen=True)
class FftcVariant:
    """One law of the FFTC family: the same rules and gains, with or without the fault
    compensation of eq. (29), with the current-based cascade or the paper's observer (eq. 30)."""

    compensate_faults: bool
    observer: str
    float_type: str
    """The DBC's ``ControllerType`` of the float law ..."""
    fixed_type: str
    """... and of the fixed-point law and its generated C."""
    c_variant: int
    """The generated C's ``etv_variant``."""


FFTC_VARIANTS = {
    "fftc": FftcVariant(True, "cascade", "FFTCFloat", "FFTCFixed", 0),
    "pdc": FftcVariant(False, "cascade", "PDC", "PDC", 1),
    "fftc-paper": FftcVariant(True, "paper", "FFTCPaperFloat", "FFTCPaperFixed", 2),
}
"""The family by law name: ``pdc`` is the paper's point of comparison, ``fftc-paper`` kept so that
the comparison with the paper's observer stays reproducible. The law registry
(``ecu.laws.registry``) describes each; the firmware generator builds the C of all of them."""


def controller_type(compensate_faults: bool, observer: str, arith: str) -> str:
    """The DBC's ``ControllerType`` of an FFTC law: its variant's (``FFTC_VARIANTS``); any law
    without the compensation is a PDC."""
    for variant in FFTC_VARIANTS.values():
        if (variant.compensate_faults, variant.observer) == (compensate_faults, observer):
            return variant.float_type if arith == "float" else variant.fixed_type
    return "PDC"


def _rows(matrices: list, shape: tuple[int, int]) -> list[tuple[float, ...]]:
    return [tuple(float(v) for v in m.reshape(shape).ravel()) for m in matrices]


class _Rules:
    """The calibration's numbers as flat Python floats for the per-step arithmetic."""

    def __init__(self, calibration: FftcCalibration) -> None:
        self.a = _rows(calibration.a, (2, 2))
        self.b = _rows(calibration.b, (2, 1))
        self.f = _rows(calibration.controller_gains, (1, 2))
        self.g = _rows(calibration.tracking_gains, (1, 2))
        self.k = _rows(calibration.observer_state_gains, (2, 1))
        self.l = [float(fault[0, 0]) for fault in calibration.observer_fault_gains]
        self.s = list(calibration.fault_compensation)
        self.theta0 = calibration.model.theta0_rad
        mechanical: ObserverGains = calibration.mechanical
        self.ma = _rows(mechanical.a, (3, 3))
        self.mb = _rows(mechanical.b, (3, 1))
        self.ml = _rows(mechanical.gains, (3, 1))
        electrical: ObserverGains = calibration.electrical
        self.ea = _rows(electrical.a, (2, 2))[0]
        self.eb = _rows(electrical.b, (2, 1))[0]
        self.el = _rows(electrical.gains, (2, 1))[0]


class EffectivenessFit:
    """``f = f_a + m u`` fitted to the fault residual over an exponential window (least squares in
    closed form on running means): ``m = cov(f, u) / var(u)``, the loss of effectiveness as
    ``-m``. It can only tell once the command has varied (``var(u)`` large enough), and only a fit
    that explains the residual (``corr(f, u)^2`` high) says the fault scales with the command: an
    additive fault's residual does not follow the command, whatever its transients do."""

    def __init__(self, period_s: float, window_s: float) -> None:
        self.weight = period_s / window_s
        self.reset()

    def reset(self) -> None:
        self.mean_u = self.mean_f = self.mean_uu = self.mean_uf = self.mean_ff = 0.0
        self.started = False

    def update(self, u: float, f: float) -> None:
        if not self.started:
            # Start from the first sample, not from zero: a mean that grows from zero would show
            # a variance the data do not have.
            self.mean_u, self.mean_f, self.mean_uu, self.mean_uf, self.mean_ff = u, f, u * u, u * f, f * f
            self.started = True
            return
        w = self.weight
        self.mean_u += w * (u - self.mean_u)
        self.mean_f += w * (f - self.mean_f)
        self.mean_uu += w * (u * u - self.mean_uu)
        self.mean_uf += w * (u * f - self.mean_uf)
        self.mean_ff += w * (f * f - self.mean_ff)

    def variance(self) -> float:
        return max(self.mean_uu - self.mean_u * self.mean_u, 0.0)

    def covariance(self) -> float:
        return self.mean_uf - self.mean_u * self.mean_f

    def slope(self) -> float:
        return self.covariance() / self.variance()

    def explained(self) -> float:
        """``corr(f, u)^2``: the share of the residual's variance the slope explains."""
        residual_variance = max(self.mean_ff - self.mean_f * self.mean_f, 1e-12)
        return self.covariance() ** 2 / (self.variance() * residual_variance)

    def explains(self, share: float) -> bool:
        """``corr(f, u)^2 >= share``."""
        return self.explained() >= share


@dataclass(frozen=True)
class RobustDiagnosis:
    """What the calibration's tolerances allow the armature's model to be off by, as the constants
    of the error bound ``b >= |e|`` the adaptive threshold filters (ecu/DESIGN.md, "Robust fault
    diagnosis"). Over a period of constant voltage the true part ``(R', L')`` gives
    ``i_k = a' i_k-1 + g' v`` (ZOH exact, ``g = (1 - a) / R``, ``a = exp(-R Ts / L)``); the model
    ``(R, L)`` with the identified ``R_hat = R + dR`` gives the same current with the input error

        e = (1/g - 1/g') (i_k - i_k-1) - (R' - R_hat) i_k-1

    exactly. ``1/g' = R' / (1 - exp(-R' Ts / L'))`` grows with ``R'`` and with ``L'``: its extremes
    over the tolerance box are at its corners. The back-EMF adds ``-(Kv' - Kv_hat) w`` and
    ``-Kv' (w - w_hat)``."""

    inductive_ohm: float
    """``kappa = max |1/g - 1/g'|`` over the corners of the tolerance box."""
    resistance_ohm: float
    """``max |R' - R|`` before the resistance is identified ..."""
    identified_resistance_ohm: float
    """... and after."""
    motor_constant: float
    """``max |Kv' - Kv|`` (V s/rad) before the motor constant is identified ..."""
    identified_motor_constant: float
    """... and after."""
    motor_constant_max: float
    resistance_amount: float
    """The identification's contraction (``ArmatureIdentification.current_amount``) after which
    the resistance is known within its identified tolerance: ``ln(2 dR / dR_identified)``, the
    whole range's error shrunk to half the identified tolerance (the other half for the noise)."""
    constant_amount: float
    """The same for the motor constant."""
    resistance_range_ohm: tuple[float, float]
    """``R' - R`` the identification may reach."""
    constant_range: tuple[float, float]
    """``Kv' / Kv - 1`` the identification may reach."""
    inertia_share: float
    """The inertia's largest relative error: the share of the speed's recent change its estimate
    may be off by."""
    speed_weight: float
    backlash_rad: float
    backlash_acceleration: float
    """``Kt_max / J_motor_min``: the motor's largest acceleration beyond the plate's per ampere."""
    backlash_travel_rad: float
    """``backlash J_max / J_motor_min``: the fastest motor's travel by the time the slowest one
    (the whole part's inertia on the motor's side) has crossed the gap; the crossing is over."""
    reversal_current_a: float
    """A reversal of the motor torque is a current beyond this, of the other sign."""

    @classmethod
    def of(cls, calibration: EcuCalibration) -> RobustDiagnosis:
        throttle, tolerances, s = calibration.throttle, calibration.tolerances, calibration.fftc.settings
        period = calibration.period_s
        r, kv, j = throttle.resistance_ohm, throttle.back_emf_v_s_per_rad, throttle.inertia_kg_m2

        def inverse_gain(resistance: float, inductance: float) -> float:
            return resistance / (1.0 - math.exp(-resistance * period / inductance))

        nominal = inverse_gain(r, throttle.inductance_h)
        corners = [
            nominal - inverse_gain(resistance, inductance)
            for resistance in (tolerances.resistance_min_ohm, tolerances.resistance_max_ohm)
            for inductance in (tolerances.inductance_min_h, tolerances.inductance_max_h)
        ]
        backlash = tolerances.backlash_max_rad
        resistance = max(tolerances.resistance_max_ohm - r, r - tolerances.resistance_min_ohm)
        constant = max(tolerances.motor_constant_max - kv, kv - tolerances.motor_constant_min)
        return cls(
            inductive_ohm=max(abs(corner) for corner in corners),
            resistance_ohm=resistance,
            identified_resistance_ohm=s.identified_resistance_ohm,
            motor_constant=constant,
            identified_motor_constant=s.identified_motor_constant * kv,
            motor_constant_max=tolerances.motor_constant_max,
            resistance_amount=_contraction(resistance, s.identified_resistance_ohm),
            constant_amount=_contraction(constant, s.identified_motor_constant * kv),
            resistance_range_ohm=(tolerances.resistance_min_ohm - r, tolerances.resistance_max_ohm - r),
            constant_range=(
                tolerances.motor_constant_min / kv - 1.0,
                tolerances.motor_constant_max / kv - 1.0,
            ),
            inertia_share=max(tolerances.inertia_max_kg_m2 / j - 1.0, 1.0 - tolerances.inertia_min_kg_m2 / j),
            speed_weight=period / (s.speed_error_filter_s + period),
            backlash_rad=backlash,
            backlash_acceleration=tolerances.motor_constant_max / tolerances.motor_inertia_min_kg_m2,
            backlash_travel_rad=backlash * tolerances.inertia_max_kg_m2 / tolerances.motor_inertia_min_kg_m2,
            reversal_current_a=REVERSAL_CURRENT_A,
        )


def _contraction(tolerance: float, identified: float) -> float:
    return math.log(max(2.0 * tolerance / identified, 1.0))


REVERSAL_CURRENT_A = 0.1
"""Beyond the current sensor's noise (0.04 A at most in the tolerance campaign)."""


class FftcController(FftcParts):
    """The FFTC control law behind the ECU's control-task interface (``ecu.laws.interface``)."""

    def __init__(
        self, calibration: EcuCalibration, compensate_faults: bool = True, observer: str = "cascade"
    ) -> None:
        """``compensate_faults=False`` gives the PDC baseline: the same law without the fault
        compensation of eq. (29). ``observer="paper"`` runs the paper's angle-only PI observer
        (eq. 30), whose fault estimate carries the friction, and no friction handling."""
        if observer not in OBSERVERS:
            raise ValueError(f"unknown observer {observer!r}; expected one of {', '.join(OBSERVERS)}")
        self.calibration = calibration
        self.settings = calibration.fftc.settings
        self.compensate_faults = compensate_faults
        self.observer = observer
        self.controller_type = controller_type(compensate_faults, observer, "float")
        self.period_s = calibration.period_s
        self.model = calibration.fftc.model
        throttle = calibration.throttle
        self._resistance_ohm = throttle.resistance_ohm
        self._back_emf = throttle.back_emf_v_s_per_rad
        self._duty_limit_pct = calibration.safety.duty_limit_pct
        self._r = _Rules(calibration.fftc)
        s = self.settings
        k = self.constants = LawConstants.of(calibration)
        self._velocity_gain, self._delay_s = k.velocity_gain, k.delay_s
        self._current_average, self._speed_share = k.current_average, k.speed_share
        self._decay, self._residual_weight = k.decay, k.residual_weight
        self.detector = HysteresisDetector(
            s.detect_on_v, s.detect_off_v, k.detect_on_periods, k.detect_off_periods
        )
        numbers = FloatNumbers(self.period_s)
        self.target = TargetPredictor.of(numbers, k, s)
        self.friction = FrictionCompensation(numbers, k, s)
        self.faults = FaultClassifier(
            numbers, EffectivenessFit(self.period_s, s.effectiveness_window_s), k, s
        )
        robust = RobustDiagnosis.of(calibration)
        self._robust = robust
        self.backlash = BacklashCrossing(numbers, robust)
        gains = (self._r.el[0], self._r.el[1])
        self.threshold = ThresholdFilter(self._r.ea, self._r.ea[1], gains)
        """The transient part of the threshold: inductance, speed error, backlash."""
        self.steady_threshold = ThresholdFilter(self._r.ea, self._r.ea[1], gains)
        """Its steady part: the resistance's and the motor constant's errors."""
        self.identification = ArmatureIdentification(
            step=self.period_s / s.identification_time_s,
            tracking_step=self.period_s / s.identification_tracking_time_s,
            resistance_range=robust.resistance_range_ohm,
            constant_range=robust.constant_range,
            offset_limit_v=s.detect_off_v,
            current_amount=robust.resistance_amount,
            speed_amount=robust.constant_amount,
        )
        self.reset(self._r.theta0)

    ZEROED = (
        "disturbance_v",
        "current_a",
        "fault_estimate_v",
        "additive_fault_v",
        "residual_v",
        "threshold_v",
        "steady_threshold_v",
        "_slow_speed",
    )
    """The state a reset zeroes beside the parts' (``FftcParts.reset_state``)."""

    def reset(self, angle_rad: float) -> None:
        """Angle and speed (``estimate``: the mechanical observer's, or the paper observer's) and
        the reference model at ``angle_rad`` at rest, everything else as at start."""
        self.reset_state(angle_rad - self._r.theta0, 0.0)

    def _blend(self, mu: tuple[float, ...], x: list[float], u: float) -> tuple[float, float]:
        """``sum_i mu_i (Ad_i x + Bd_i u)`` of the reduced model."""
        next1 = next2 = 0.0
        for weight, a, b in zip(mu, self._r.a, self._r.b, strict=True):
            next1 += weight * (a[0] * x[0] + a[1] * x[1] + b[0] * u)
            next2 += weight * (a[2] * x[0] + a[3] * x[1] + b[1] * u)
        return next1, next2

    # --- the reference model ----------------------------------------------------------------------

    def _reference_voltage(
        self, z_t: float, v_t: float, a_t: float, low_v: float, high_v: float
    ) -> tuple[float, tuple[float, ...]]:
        """``u_r`` of this period within ``[low_v, high_v]``, and the reference model's memberships."""
        model, r, s = self.model, self._r, self.settings
        xr = self.reference
        mu = model.memberships(xr[0], xr[1])
        feed_forward = model.holding_voltage_v(z_t) + model.motion_voltage_v(v_t, a_t)
        d1, d2 = xr[0] - z_t, xr[1] - v_t
        xi = self.constants.x_inverse
        if xi[0] * d1 * d1 + 2 * xi[1] * d1 * d2 + xi[2] * d2 * d2 <= s.handover_level**2:
            u_r = feed_forward
            for weight, f in zip(mu, r.f, strict=True):
                u_r -= weight * (f[0] * d1 + f[1] * d2)
        else:
            # Proximate time-optimal slew: follow the speed from which the model can still stop at
            # the target with the braking voltage it has left (spring and friction included),
            # allowing for the current's lag and the loop's own dead time.
            error = z_t - xr[0]
            sign = 1.0 if error > 0 else -1.0
            braking_v = -low_v if sign > 0 else high_v
            deceleration = s.braking_share * (
                model.input_gain * (braking_v + sign * model.holding_voltage_v(z_t)) + model.friction
            )
            deceleration = max(deceleration, model.friction)
            lead = deceleration * self._delay_s
            root = math.sqrt(lead * lead + 2.0 * deceleration * abs(error))
            curve = root - lead
            acceleration = -sign * deceleration * curve / root
            u_r = feed_forward + acceleration / model.input_gain
            u_r += self._velocity_gain * (v_t + sign * curve - xr[1])
        return min(max(u_r, low_v), high_v), mu

    def _advance_reference(self, mu: tuple[float, ...], u_r: float, low: float, high: float) -> None:
        ref1, ref2 = self._blend(mu, self.reference, u_r)
        if ref1 <= low or ref1 >= high:
            ref1, ref2 = min(max(ref1, low), high), 0.0
        self.reference = [ref1, ref2]

    # --- the control step ---------------------------------------------------------------------------

    def step(self, inputs: ControlInputs) -> ControlOutputs:
        r, s, model = self._r, self.settings, self.model
        supply = max(inputs.supply_voltage_v, 1.0)
        limit_v = self._duty_limit_pct / 100.0 * supply
        z_t, v_t, a_t = self.target.update(inputs.target_rad - r.theta0, inputs.target_fresh)
        safety = self.calibration.safety
        z_t = min(max(z_t, safety.target_min_rad - r.theta0), safety.target_max_rad - r.theta0)
        y = inputs.angle_rad - r.theta0
        low, high = s.travel_low_rad - r.theta0, s.travel_high_rad - r.theta0

        # What the actuator delivers of a command u: eta u + f_a. f_a is the additive fault less the
        # identified part's voltage beyond the model's (its resistance and motor constant), which the
        # estimate no longer carries once identified (ecu/DESIGN.md, "Robust fault diagnosis").
        if self.compensate_faults:
            identified = self.identification
            part_v = (
                identified.resistance_error_ohm * inputs.motor_current_a
                + identified.constant_error * self._back_emf * self.estimate[1]
            )
            eta, f_a = self.effectiveness, self.additive_fault_v - part_v
        else:
            eta, f_a = 1.0, 0.0
        d_c = self.friction.compensation
        # The nominal input the reference model may ask for: what the clamp lets through, and a little
        # more (the overdrive), so that in a full slew it never falls behind the plate and makes the
        # tracking term hold the plate below the clamp for the model's small errors.
        over = s.reference_overdrive_v
        low_v, high_v = f_a - eta * limit_v + d_c - over, f_a + eta * limit_v + d_c + over
        u_r, mu_ref = self._reference_voltage(z_t, v_t, a_t, low_v, high_v)

        xr, xh = self.reference, self.estimate
        mu = model.memberships(y, xh[1])
        self.last_memberships = tuple(mu)  # measured through XCP (ecu.xcp)
        # The preload's real contact, beyond what the T-S model has of it, over the plate's path
        # from the measured angle in this period (the paper's variant keeps the paper's model).
        travel = xh[1] * self.period_s
        correction = 0.0 if self.observer == "paper" else model.preload_correction_v(y, travel)
        u_n = u_r - d_c + correction
        for weight, g in zip(mu, r.g, strict=True):
            u_n += weight * (g[0] * (xr[0] - xh[0]) + g[1] * (xr[1] - xh[1]))
        command = min(max((u_n - f_a) / eta, -limit_v), limit_v)
        applied = command if inputs.applied_duty_pct is None else inputs.applied_duty_pct / 100.0 * supply

        if self.observer == "paper":
            self._paper_observer(mu, y, applied, low, high, inputs.motor_current_a)
            detected = self.detector.update(abs(self.residual_v))
            self.faults.detected_as_additive(detected)
        else:
            self._cascade(mu, y, inputs.motor_current_a, applied, low, high, correction)
            self.friction.update(
                z_t, v_t, self.reference, self.estimate, self.disturbance_v, self.backlash.crossing
            )
            detected = self.detector.update(
                abs(self.fault_estimate_v), self.threshold_v, self.steady_threshold_v
            )
            self.faults.update(detected, u_n, self.fault_estimate_v)
        self._advance_reference(mu_ref, u_r, low, high)
        return ControlOutputs(
            duty_pct=command / supply * 100.0,
            estimated_angle_rad=xh[0] + r.theta0,
            estimated_speed_rad_s=xh[1],
            estimated_fault_v=self.fault_estimate_v,
            actuator_fault_detected=detected,
            actuator_fault_kind=self.fault_kind,
            estimated_additive_fault_v=self.additive_fault_v,
            estimated_effectiveness=self.effectiveness,
            estimated_disturbance_v=self.disturbance_v,
            fault_residual_v=self.residual_v,
            detection_threshold_v=self.threshold_v,
            identified_resistance_ohm=self._resistance_ohm + self.identification.resistance_error_ohm,
            identified_motor_constant=self._back_emf * (1.0 + self.identification.constant_error),
        )

    def _cascade(
        self,
        mu: tuple[float, ...],
        y: float,
        current_a: float,
        applied: float,
        low: float,
        high: float,
        correction_v: float,
    ) -> None:
        """Both observers of the cascade, one period on; ``correction_v`` is the preload's contact
        beyond the model (``TSModel.preload_correction_v``), a known input of the mechanics."""
        r = self._r
        z1, z2 = self.estimate
        d, i_hat, f = self.disturbance_v, self.current_a, self.additive_fault_v
        identified = self.identification
        # The identified part (ecu/DESIGN.md, "Robust fault diagnosis"): the resistance's error as
        # a known input of the armature, the motor constant in its back-EMF and torque.
        resistive_v = identified.resistance_error_ohm * current_a
        constant = 1.0 + identified.constant_error
        emf = self._back_emf * constant
        # The mechanics see the current's mean over the period: from the measured current towards
        # its steady value under the applied voltage (the armature's exact solution).
        steady = (self.effectiveness * applied + f - emf * z2 - resistive_v) / self._resistance_ohm
        mean_current = steady + (current_a - steady) * self._current_average
        # The contact's extra torque, in the current that would make it (volts / R).
        driving_current = constant * mean_current - correction_v / self._resistance_ohm
        innovation = y - z1
        n1 = n2 = n3 = 0.0
        for weight, a, b, gain in zip(mu, r.ma, r.mb, r.ml, strict=True):
            n1 += weight * (a[0] * z1 + a[1] * z2 + a[2] * d + b[0] * driving_current + gain[0] * innovation)
            n2 += weight * (a[3] * z1 + a[4] * z2 + a[5] * d + b[1] * driving_current + gain[1] * innovation)
            n3 += weight * (a[6] * z1 + a[7] * z2 + a[8] * d + b[2] * driving_current + gain[2] * innovation)
        ea, eb, el = r.ea, r.eb, r.el
        current_innovation = current_a - i_hat
        # The armature's model of the actuator includes its identified effectiveness: f is then what
        # is left, the additive part.
        speed = z2 + self._speed_share * (n2 - z2)
        drive = self.effectiveness * applied - emf * speed - resistive_v
        next_current = ea[0] * i_hat + ea[1] * f + eb[0] * drive + el[0] * current_innovation
        next_fault = ea[2] * i_hat + ea[3] * f + eb[1] * drive + el[1] * current_innovation
        pressed = stop_pressed(y, n1, low, high, self.settings.stop_zone_rad)
        if pressed:
            # The model has no stops: pressed against one, the plate stands still whatever the
            # voltage, and the observer would learn the stop's reaction as a disturbance or a fault
            # (and the compensation would press harder still). Hold both estimates and keep the
            # state on the stop with no speed into it.
            n1, n2 = held_on_stop(pressed, n1, n2, low, high, 0.0)
            n3, next_fault = d, f
        self.estimate = [n1, n2]
        self.disturbance_v = n3
        self.current_a, self.additive_fault_v = next_current, next_fault
        # The fault as the terminal voltage error it makes now.
        self.fault_estimate_v = next_fault + (self.effectiveness - 1.0) * applied
        unidentified_v = self._update_threshold(current_a)
        if not (pressed or self.detector.detected) and unidentified_v < self.settings.identification_clean_v:
            # The estimate made now sees the error of the period that has just ended.
            previous_current, previous_speed, _ = self._last_period
            identified.update(next_fault, previous_current, self._back_emf * previous_speed)
        self._last_period = (current_a, speed, self._speed_error(z2, current_a))
        # What the detector watches: the estimate beyond what the part's tolerances explain.
        self.residual_v = abs(self.fault_estimate_v) - self.threshold_v

    def _speed_error(self, z2: float, current_a: float) -> float:
        """A bound of the error of the speed estimate ``z2`` the back-EMF is computed from: the
        inertia's tolerance times the speed's recent change, and while the motor may be crossing
        the gear's backlash, its speed beyond the plate's (``_backlash_speed``)."""
        robust = self._robust
        error = robust.inertia_share * abs(z2 - self._slow_speed)
        self._slow_speed += robust.speed_weight * (z2 - self._slow_speed)
        return error + self.backlash.speed(current_a)

    def _update_threshold(self, current_a: float) -> float:
        """Advance the adaptive threshold by the error bound of the period that has just ended,
        ``kappa |i_k - i_k-1| + dR |i_k-1| + dKv |w| + Kv_max |w - w_hat|`` (``RobustDiagnosis``);
        return the part of it that no identification removes."""
        robust, identified = self._robust, self.identification
        # The motor current reversed: the motor crosses the gear's backlash (its flank changes).
        self.backlash.on_current(current_a)
        previous_current, previous_speed, speed_error = self._last_period
        unidentified = (
            robust.inductive_ohm * abs(current_a - previous_current) + robust.motor_constant_max * speed_error
        )
        resistance = (
            robust.identified_resistance_ohm if identified.resistance_identified else robust.resistance_ohm
        )
        constant = (
            robust.identified_motor_constant if identified.constant_identified else robust.motor_constant
        )
        steady = resistance * abs(previous_current) + constant * abs(previous_speed)
        self.steady_threshold_v = self.steady_threshold.update(steady)
        self.threshold_v = self.threshold.update(unidentified) + self.steady_threshold_v
        return unidentified

    def _paper_observer(
        self, mu: tuple[float, ...], y: float, applied: float, low: float, high: float, current_a: float
    ) -> None:
        """The paper's T-S PI observer (eq. 30): state and fault from the angle alone."""
        r = self._r
        xh = self.estimate
        innovation = y - xh[0]
        next1, next2 = self._blend(mu, xh, applied + self.fault_estimate_v)
        fault_rate = 0.0
        for weight, k, gain in zip(mu, r.k, r.l, strict=True):
            next1 += weight * k[0] * innovation
            next2 += weight * k[1] * innovation
            fault_rate += weight * gain * innovation
        pressed = stop_pressed(y, next1, low, high, self.settings.stop_zone_rad)
        if pressed:
            next1, next2 = held_on_stop(pressed, next1, next2, low, high, 0.0)
        else:
            self.fault_estimate_v += fault_rate
        self.estimate = [next1, next2]
        self.additive_fault_v = self.fault_estimate_v
        self._update_residual(current_a, applied, xh[1])

    def _update_residual(self, current_a: float, applied_v: float, speed_rad_s: float) -> None:
        """The paper variant's detector: the terminal fault voltage over the last period from the
        current (``ecu.laws.fault_detection``), low-passed."""
        if self._previous is not None:
            previous_current, previous_voltage, previous_speed = self._previous
            residual = (
                self._resistance_ohm * (current_a - self._decay * previous_current) / (1.0 - self._decay)
                - previous_voltage
                + self._back_emf * previous_speed
            )
            self.residual_v += self._residual_weight * (residual - self.residual_v)
        self._previous = (current_a, applied_v, speed_rad_s)
