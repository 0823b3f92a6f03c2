"""The FFTC in integer arithmetic, as the firmware of a 32-bit ECU would run it.

The same control law as ``ecu.laws.fftc`` (see there for the equations), computed with the primitives of
``ecu.laws.fixed_point``: every state and signal is a 32-bit integer in a fixed Q format chosen by range
analysis, every constant has its own format (``coefficient``), products are exact in 64 bits and
rounded to nearest once, every store saturates. Formats of the signals:

=============================  ======  ==============================================
quantity                       Q       range / resolution
=============================  ======  ==============================================
angles ``z1`` (rad)            Q24     +-128 rad / 6e-8 rad
speeds ``z2`` (rad/s)          Q20     +-2048 rad/s / 1e-6 rad/s
accelerations (rad/s^2)        Q16     +-32768 rad/s^2 / 1.5e-5 rad/s^2
voltages, faults (V)           Q24     +-128 V / 6e-8 V
currents (A)                   Q24     +-128 A / 6e-8 A
memberships, effectiveness     Q30     [0, 2) / 1e-9
identified resistance error    Q24     +-128 ohm / 6e-8 ohm
identification contractions   Q24     [0, 128)
fit moments (V^2)              Q20     +-2048 V^2 / 1e-6 V^2
ADC counts                     Q0      raw 12-bit TPS readings, the inputs
duty                           Q0      0.01 % steps, the DBC's raw DutyCycle, the output
=============================  ======  ==============================================

The nonlinear functions (the two membership partitions of eq. 17-18, the holding voltage and the
voltage to move at a speed) are lookup tables with linear interpolation on non-uniform axes, dense
where the functions bend, as an ECU's calibration curves are. The rule matrices are blended entry
by entry with the weights (``sum_i mu_i M_i``), each entry in the format its largest vertex value
needs. Square roots are integer (``math.isqrt``), divisions round to nearest.

``quantized_calibration`` gives the gains as the integers represent them; ``recertify`` rebuilds
the design's LMIs with them and the design's Lyapunov matrices.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from etv_hil.dbc import PositionSensorCharacteristic
from etv_hil.ecu.calibration import (
    EcuCalibration,
    FftcCalibration,
    FftcSettings,
    ObserverGains,
    certificate_checks,
)
from etv_hil.ecu.laws import fftc_logic as logic
from etv_hil.ecu.laws.fault_detection import OFFSET_REGRESSOR, HysteresisDetector, Identified
from etv_hil.ecu.laws.fftc import OBSERVERS, RobustDiagnosis, controller_type
from etv_hil.ecu.laws.fftc_logic import ACC, M2, MU, I, R, V, W, X, Z
from etv_hil.ecu.laws.fixed_point import (
    Coefficient,
    coefficient,
    divide,
    mac,
    product,
    saturate32,
    shift_round,
    to_fixed,
    to_float,
)
from etv_hil.ecu.laws.interface import ControlInputs, ControlOutputs
from etv_hil.ecu.model.ts_model import rule_weights

CURVE_POINTS = 513
"""Axis points of each calibration curve: 129 left 0.9 % duty between fixed and float on the paper
run (interpolation error of the sharp membership peaks), 513 leave 0.3 % (measured, 25 s run)."""
TARGET_LSB_RAD = 1e-4
"""The DBC's resolution of TargetAngle: the target arrives as an integer of this step."""
SUPPLY_LSB_V = 0.01
CURRENT_LSB_A = 0.002
"""The DBC's MotorCurrent resolution."""
DUTY_LSB_PCT = 0.01


class Curve:
    """A calibration curve: values on increasing axis points, linear in between, flat outside."""

    def __init__(self, axis: np.ndarray, values: np.ndarray, in_frac: int, out_frac: int) -> None:
        self.axis = [to_fixed(float(x), in_frac) for x in axis]
        self.values = [to_fixed(float(v), out_frac) for v in values]
        self.inverse_widths = [
            coefficient(1.0 / to_float(b - a, in_frac))
            for a, b in zip(self.axis, self.axis[1:], strict=False)
        ]
        self.in_frac, self.out_frac = in_frac, out_frac

    def __call__(self, x: int) -> int:
        if x <= self.axis[0]:
            return self.values[0]
        if x >= self.axis[-1]:
            return self.values[-1]
        k = bisect.bisect_right(self.axis, x) - 1
        width = self.inverse_widths[k]
        fraction = product(x - self.axis[k], self.in_frac, width.raw, width.frac, MU)
        return self.values[k] + product(
            self.values[k + 1] - self.values[k], self.out_frac, fraction, MU, self.out_frac
        )


def _tabulate(function: Callable[[float], float], axis: np.ndarray, in_frac: int, out_frac: int) -> Curve:
    return Curve(axis, np.array([function(float(x)) for x in axis]), in_frac, out_frac)


def _dense_near_zero(limit: float, points: int, symmetric: bool) -> np.ndarray:
    """Axis points on ``[0, limit]`` (or ``[-limit, limit]``), spaced by sinh: dense near zero."""
    half = np.sinh(np.linspace(0.0, 5.0, points)) / np.sinh(5.0) * limit
    return np.concatenate([-half[:0:-1], half]) if symmetric else half


@dataclass(frozen=True)
class _RuleEntry:
    """One matrix entry over the four rules, in the format its largest value needs."""

    raws: tuple[int, ...]
    frac: int

    @classmethod
    def of(cls, values: list[float]) -> _RuleEntry:
        fmt = coefficient(max(abs(v) for v in values)).frac if any(values) else 0
        return cls(tuple(to_fixed(v, fmt) for v in values), fmt)

    def blend(self, mu: tuple[int, ...]) -> Coefficient:
        """``sum_i mu_i M_i`` in this entry's format: four exact products, one rounding (the same
        as ``mac`` at Q30, written out because it runs twenty times a step)."""
        r = self.raws
        total = mu[0] * r[0] + mu[1] * r[1] + mu[2] * r[2] + mu[3] * r[3]
        return Coefficient(saturate32(shift_round(total, MU)), self.frac)

    def values(self) -> list[float]:
        return [to_float(r, self.frac) for r in self.raws]


def _entries(matrices: list[np.ndarray]) -> list[_RuleEntry]:
    flat = [np.asarray(m, dtype=float).ravel() for m in matrices]
    return [_RuleEntry.of([float(f[index]) for f in flat]) for index in range(flat[0].size)]


def _q30_product(a: int, b: int) -> int:
    return product(a, MU, b, MU, MU)


def _sign(value: int) -> int:
    return 1 if value > 0 else -1 if value < 0 else 0


def _matrix(entries: list[_RuleEntry], mu: tuple[int, ...]) -> list[Coefficient]:
    return [entry.blend(mu) for entry in entries]


class _Fit:
    """``ecu.laws.fftc.EffectivenessFit`` in integers: running means in Q24 (V) and Q20 (V^2)."""

    def __init__(self, period_s: float, window_s: float) -> None:
        self.weight = coefficient(period_s / window_s)
        self.reset()

    def reset(self) -> None:
        self.mean_u = self.mean_f = self.mean_uu = self.mean_uf = self.mean_ff = 0
        self.started = False

    def update(self, u: int, f: int) -> None:
        uu, uf, ff = product(u, V, u, V, M2), product(u, V, f, V, M2), product(f, V, f, V, M2)
        if not self.started:
            self.mean_u, self.mean_f, self.mean_uu, self.mean_uf, self.mean_ff = u, f, uu, uf, ff
            self.started = True
            return
        w = self.weight

        def towards(mean: int, sample: int, frac: int) -> int:
            return saturate32(mean + product(sample - mean, frac, w.raw, w.frac, frac))

        self.mean_u = towards(self.mean_u, u, V)
        self.mean_f = towards(self.mean_f, f, V)
        self.mean_uu = towards(self.mean_uu, uu, M2)
        self.mean_uf = towards(self.mean_uf, uf, M2)
        self.mean_ff = towards(self.mean_ff, ff, M2)

    def variance(self) -> int:
        return max(self.mean_uu - product(self.mean_u, V, self.mean_u, V, M2), 0)

    def covariance(self) -> int:
        return self.mean_uf - product(self.mean_u, V, self.mean_f, V, M2)

    def slope(self) -> int:
        """cov / var in Q30 (the variance is checked non-zero by the caller)."""
        return saturate32(divide(self.covariance() << MU, self.variance()))

    def explains(self, share: Coefficient) -> bool:
        """``corr(f, u)^2 >= share``, without dividing: ``cov^2 >= share var var_f``."""
        residual = max(self.mean_ff - product(self.mean_f, V, self.mean_f, V, M2), 1)
        covariance = self.covariance()
        bound = shift_round(self.variance() * residual * share.raw, share.frac)
        return covariance * covariance >= bound


class _Threshold:
    """``ecu.laws.fault_detection.ThresholdFilter`` in integers: currents Q24 (A), the fault Q24 (V)."""

    def __init__(self, a: list[Coefficient], gains: list[Coefficient]) -> None:
        self.a, self.gains = a, gains
        self.reset()

    def reset(self) -> None:
        self.current = self.current_estimate = self.fault_estimate = 0

    def update(self, bound: int) -> int:
        a, (l0, l1) = self.a, self.gains
        self.current = mac([(self.current, I, a[0].raw, a[0].frac), (bound, V, a[1].raw, a[1].frac)], I)
        innovation = saturate32(self.current - self.current_estimate)
        ih, fh = self.current_estimate, self.fault_estimate
        self.current_estimate = mac(
            [(ih, I, a[0].raw, a[0].frac), (fh, V, a[1].raw, a[1].frac), (innovation, I, l0.raw, l0.frac)], I
        )
        self.fault_estimate = mac(
            [(ih, I, a[2].raw, a[2].frac), (fh, V, a[3].raw, a[3].frac), (innovation, I, l1.raw, l1.frac)], V
        )
        return self.fault_estimate


class _Identification(Identified):
    """``ecu.laws.fault_detection.ArmatureIdentification`` in integers: the resistance error and
    the offset in Q24 (ohm, V), the motor constant's relative error in Q30, the excitations in Q24
    (A^2 s, V^2 s), the normalisation in Q20 (``M2``)."""

    def __init__(self, robust: RobustDiagnosis, s: FftcSettings, period_s: float) -> None:
        self.step = coefficient(period_s / s.identification_time_s)
        tracking = s.identification_time_s / s.identification_tracking_time_s
        self.tracking_share = coefficient(tracking)
        """tracking_step / step: the identified parameters follow the part this much slower."""
        self.weight_squared = to_fixed(OFFSET_REGRESSOR**2, M2)
        self.offset_share = coefficient(OFFSET_REGRESSOR**2)
        self.resistance_range = tuple(to_fixed(v, R) for v in robust.resistance_range_ohm)
        self.constant_range = tuple(to_fixed(v, MU) for v in robust.constant_range)
        self.offset_limit = to_fixed(s.detect_off_v, V)
        self.current_amount = to_fixed(robust.resistance_amount, X)
        self.speed_amount = to_fixed(robust.constant_amount, X)
        self.reset()

    def reset(self) -> None:
        self.offset = self.resistance_error = self.constant_error = 0
        self.excitation_current = self.excitation_speed = 0

    def update(self, fault: int, current: int, emf: int) -> None:
        error = saturate32(fault - self.offset)
        current_squared = product(current, I, current, I, M2)
        emf_squared = product(emf, V, emf, V, M2)
        norm = max(self.weight_squared + current_squared + emf_squared, 1)
        step = self.step
        gain = saturate32(divide(product(error, V, step.raw, step.frac, V) << M2, norm))
        tracking = self.tracking_share
        slow = product(gain, V, tracking.raw, tracking.frac, V)
        resistance_gain = slow if self.resistance_identified else gain
        constant_gain = slow if self.constant_identified else gain
        low, high = self.resistance_range
        self.resistance_error = min(
            max(self.resistance_error - product(resistance_gain, V, current, I, R), low), high
        )
        low, high = self.constant_range
        self.constant_error = min(max(self.constant_error - product(constant_gain, V, emf, V, MU), low), high)
        share, limit = self.offset_share, self.offset_limit
        self.offset = min(
            max(self.offset + product(resistance_gain, V, share.raw, share.frac, V), -limit), limit
        )
        # the contraction of each error: step i^2 / norm, step (Kv w)^2 / norm (Q24)
        self.excitation_current = min(
            self.excitation_current + product(divide(current_squared << X, norm), X, step.raw, step.frac, X),
            self.current_amount,
        )
        self.excitation_speed = min(
            self.excitation_speed + product(divide(emf_squared << X, norm), X, step.raw, step.frac, X),
            self.speed_amount,
        )


class FixedPointFftcController(logic.FftcParts):
    """The FFTC control law in integers, behind the control-task interface of ``ecu.laws.interface``."""

    def __init__(
        self,
        calibration: EcuCalibration,
        tps1: PositionSensorCharacteristic,
        tps2: PositionSensorCharacteristic,
        compensate_faults: bool = True,
        observer: str = "cascade",
    ) -> None:
        """``compensate_faults=False`` gives the PDC baseline, ``observer="paper"`` the paper's
        angle-only observer (see ``ecu.laws.fftc``)."""
        if observer not in OBSERVERS:
            raise ValueError(f"unknown observer {observer!r}; expected one of {', '.join(OBSERVERS)}")
        self.calibration = calibration
        fftc = calibration.fftc
        self.settings = fftc.settings
        self.compensate_faults = compensate_faults
        self.observer = observer
        self.controller_type = controller_type(compensate_faults, observer, "fixed")
        self.period_s = calibration.period_s
        model = fftc.model
        throttle = calibration.throttle
        s = self.settings
        self.theta0 = to_fixed(model.theta0_rad, Z)
        # The measured angle is the mean of both sensors: 0.5 (c1 - closed1) / slope1 + the same for TPS2.
        self._tps = [(t.counts_at_closed, coefficient(0.5 / t.counts_per_rad)) for t in (tps1, tps2)]
        self._target_lsb = coefficient(TARGET_LSB_RAD)
        self._supply_lsb = coefficient(SUPPLY_LSB_V)
        self._duty_limit = coefficient(calibration.safety.duty_limit_pct / 100.0)
        self.target_min = to_fixed(calibration.safety.target_min_rad - model.theta0_rad, Z)
        self.target_max = to_fixed(calibration.safety.target_max_rad - model.theta0_rad, Z)
        self.low = to_fixed(s.travel_low_rad - model.theta0_rad, Z)
        self.high = to_fixed(s.travel_high_rad - model.theta0_rad, Z)
        self.stop_zone = to_fixed(s.stop_zone_rad, Z)
        k = logic.LawConstants.of(calibration)
        self.detector = HysteresisDetector(
            to_fixed(s.detect_on_v, V), to_fixed(s.detect_off_v, V), k.detect_on_periods, k.detect_off_periods
        )
        resistance, decay = throttle.resistance_ohm, k.decay
        # r = R (i+ - a i) / (1 - a) - u + Kv w, with the currents as raw DBC counts (paper variant).
        self._current_now = coefficient(resistance / (1 - decay) * CURRENT_LSB_A)
        self._current_before = coefficient(-resistance * decay / (1 - decay) * CURRENT_LSB_A)
        self._current_lsb = coefficient(CURRENT_LSB_A)
        self._back_emf = coefficient(throttle.back_emf_v_s_per_rad)
        self._speed_share = coefficient(k.speed_share)
        self._residual_weight = coefficient(k.residual_weight)
        self._conductance = coefficient(1.0 / resistance)
        self._current_average = coefficient(k.current_average)

        # The reference model's slew (see FftcController._reference_voltage)
        self._input_gain = coefficient(model.input_gain)
        self._inverse_gain = coefficient(1.0 / model.input_gain)
        self._friction = to_fixed(model.friction, ACC)
        self._braking_share = coefficient(s.braking_share)
        self._delay = coefficient(k.delay_s)
        self._velocity_gain = coefficient(k.velocity_gain)
        self._overdrive = to_fixed(s.reference_overdrive_v, V)
        self._x_inverse = [coefficient(value) for value in k.x_inverse]
        self._handover = to_fixed(s.handover_level**2, MU)

        # Friction handling and the fit
        self.numbers = numbers = logic.FixedNumbers(self.period_s)
        self.target = logic.TargetPredictor.of(numbers, k, s)
        self.fit = _Fit(self.period_s, s.effectiveness_window_s)
        self.faults = logic.FaultClassifier(numbers, self.fit, k, s)
        self.friction = logic.FrictionCompensation(numbers, k, s)

        span = max(abs(s.travel_low_rad - model.theta0_rad), abs(s.travel_high_rad - model.theta0_rad))
        # The T-S model's own functions (ecu.model.ts_model), tabulated as calibration curves.
        axis1 = _dense_near_zero(span, CURVE_POINTS, symmetric=False)
        axis2 = _dense_near_zero(model.speed_limit_rad_s, CURVE_POINTS, symmetric=False)
        axis_target = _dense_near_zero(span, CURVE_POINTS, symmetric=True)
        axis_speed = _dense_near_zero(model.speed_limit_rad_s, CURVE_POINTS, symmetric=True)
        self.upper_weight_angle = _tabulate(model.angle_partition, axis1, Z, MU)
        self.upper_weight_speed = _tabulate(model.speed_partition, axis2, W, MU)
        self.holding_voltage = _tabulate(model.holding_voltage_v, axis_target, Z, V)
        # The preload's real contact (TSModel.preload_contact_share / preload_correction_v).
        w = model.preload_contact_rad
        self.smoothed_preload = _tabulate(
            lambda z: 2.0 / math.pi * math.atan(model.varpi_angle * z), axis_target, Z, MU
        )
        self._contact_width = to_fixed(w, Z)
        self._contact_half_width = to_fixed(w / 2.0, Z)
        self._contact_curvature = coefficient(1.0 / (2.0 * w))
        self._small_travel = to_fixed(1e-3 * w, Z)
        self._preload_v = coefficient(model.preload_voltage_v)
        self._period = numbers.period
        self.motion_voltage = _tabulate(lambda v: model.motion_voltage_v(v, 0.0), axis_speed, W, V)

        self.a = _entries(fftc.a)
        self.b = _entries(fftc.b)
        self.f = _entries(fftc.controller_gains)
        self.g = _entries(fftc.tracking_gains)
        self.k = _entries(fftc.observer_state_gains)
        self.l = _entries(fftc.observer_fault_gains)
        self.s = _entries([np.array([value]) for value in fftc.fault_compensation])
        mechanical: ObserverGains = fftc.mechanical
        self.ma = _entries(mechanical.a)
        self.mb = _entries(mechanical.b)
        self.ml = _entries(mechanical.gains)
        electrical: ObserverGains = fftc.electrical
        self.ea = [coefficient(float(v)) for v in electrical.a[0].ravel()]
        self.eb = [coefficient(float(v)) for v in electrical.b[0].ravel()]
        self.el = [coefficient(float(v)) for v in electrical.gains[0].ravel()]

        # Robust diagnosis (FftcController._update_threshold, RobustDiagnosis)
        robust = RobustDiagnosis.of(calibration)
        self.threshold = _Threshold(self.ea, self.el)
        self.steady_threshold = _Threshold(self.ea, self.el)
        self.identification = _Identification(robust, s, self.period_s)
        self._inductive = coefficient(robust.inductive_ohm)
        self._resistance_tolerance = coefficient(robust.resistance_ohm)
        self._identified_resistance = coefficient(robust.identified_resistance_ohm)
        self._constant_tolerance = coefficient(robust.motor_constant)
        self._identified_constant = coefficient(robust.identified_motor_constant)
        self._constant_max = coefficient(robust.motor_constant_max)
        self._inertia_share = coefficient(robust.inertia_share)
        self._speed_weight = coefficient(robust.speed_weight)
        self.backlash = logic.BacklashCrossing(numbers, robust)
        self._clean = to_fixed(s.identification_clean_v, V)
        self.reset(model.theta0_rad)

    # --- state -----------------------------------------------------------------------------------

    ZEROED = (
        "fault",
        "additive",
        "disturbance",
        "current",
        "residual",
        "threshold_v",
        "steady_threshold_v",
        "_slow_speed",
    )
    """The state a reset zeroes beside the parts' (``FftcParts.reset_state``); ``fault`` is the fault
    estimate as the terminal error it makes now (V, Q24), ``_last_period`` the measured current
    (Q24), back-EMF speed (Q20) and speed error bound (Q20) of the last period."""

    def reset(self, angle_rad: float) -> None:
        self.reset_state(to_fixed(angle_rad, Z) - self.theta0, 0)

    def memberships(self, z1: int, z2: int) -> tuple[int, int, int, int]:
        """``mu_1 .. mu_4`` in Q30 from the two interpolated partitions (eq. 17-18, 26)."""
        e1 = self.upper_weight_angle(abs(z1))
        e2 = self.upper_weight_speed(abs(z2))
        return rule_weights(e1, e2, 1 << MU, _q30_product)

    def _advance(self, mu: tuple[int, ...], x: list[int], u: int) -> tuple[int, int]:
        """``sum_i mu_i (Ad_i x + Bd_i u)`` with the blended rule matrices of the reduced model."""
        a = _matrix(self.a, mu)
        b = _matrix(self.b, mu)
        next1 = mac(
            [(x[0], Z, a[0].raw, a[0].frac), (x[1], W, a[1].raw, a[1].frac), (u, V, b[0].raw, b[0].frac)], Z
        )
        next2 = mac(
            [(x[0], Z, a[2].raw, a[2].frac), (x[1], W, a[3].raw, a[3].frac), (u, V, b[1].raw, b[1].frac)], W
        )
        return next1, next2

    # --- the control step ------------------------------------------------------------------------

    def measured_angle(self, tps1_counts: int, tps2_counts: int) -> int:
        """Plate angle (Q24, rad) from the two raw TPS readings."""
        (closed1, k1), (closed2, k2) = self._tps
        return mac(
            [(tps1_counts - closed1, 0, k1.raw, k1.frac), (tps2_counts - closed2, 0, k2.raw, k2.frac)], Z
        )

    def _reference_voltage(
        self, z_t: int, v_t: int, a_t: int, low_v: int, high_v: int
    ) -> tuple[int, tuple[int, ...]]:
        xr = self.reference
        mu = self.memberships(xr[0], xr[1])
        inverse_gain = self._inverse_gain
        feed_forward = saturate32(
            self.holding_voltage(z_t)
            + self.motion_voltage(v_t)
            + product(a_t, ACC, inverse_gain.raw, inverse_gain.frac, V)
        )
        d1, d2 = xr[0] - z_t, xr[1] - v_t
        x0, x1, x2 = self._x_inverse
        # x^T X^-1 x in Q30: (x0 d1 + 2 x1 d2) d1 + x2 d2 d2
        first = mac([(d1, Z, x0.raw, x0.frac), (d2, W, 2 * x1.raw, x1.frac)], Z)
        second = product(d2, W, x2.raw, x2.frac, W)
        level = mac([(first, Z, d1, Z), (second, W, d2, W)], MU, accumulator_frac=MU)
        if level <= self._handover:
            f = _matrix(self.f, mu)
            u_r = feed_forward - mac([(d1, Z, f[0].raw, f[0].frac), (d2, W, f[1].raw, f[1].frac)], V)
        else:
            error = z_t - xr[0]
            sign = 1 if error > 0 else -1
            braking_v = -low_v if sign > 0 else high_v
            share, gain = self._braking_share, self._input_gain
            held = saturate32(braking_v + sign * self.holding_voltage(z_t))
            deceleration = product(
                saturate32(product(held, V, gain.raw, gain.frac, ACC) + self._friction),
                ACC,
                share.raw,
                share.frac,
                ACC,
            )
            deceleration = max(deceleration, self._friction)
            delay = self._delay
            lead = product(deceleration, ACC, delay.raw, delay.frac, W)
            # root = sqrt(lead^2 + 2 a |e|) in Q20: the radicand in Q40
            radicand = lead * lead + shift_round(2 * deceleration * abs(error), ACC + Z - 2 * W)
            root = max(math.isqrt(max(radicand, 0)), 1)
            curve = root - lead
            acceleration = -sign * divide(deceleration * curve, root)
            velocity = self._velocity_gain
            u_r = saturate32(
                feed_forward
                + product(acceleration, ACC, inverse_gain.raw, inverse_gain.frac, V)
                + product(saturate32(v_t + sign * curve - xr[1]), W, velocity.raw, velocity.frac, V)
            )
        return min(max(u_r, low_v), high_v), mu

    def step_raw(
        self,
        tps1_counts: int,
        tps2_counts: int,
        current_raw: int,
        target_raw: int,
        supply_raw: int,
        target_fresh: bool = False,
        applied_duty_raw: int | None = None,
    ) -> int:
        """One control period on raw inputs: TPS counts, and the DBC's raw current, target and
        supply, and whether the setpoint frame is new (``applied_duty_raw``: replay only, see
        ``ControlInputs``). Returns the raw duty (0.01 % steps)."""
        supply = max(product(supply_raw, 0, self._supply_lsb.raw, self._supply_lsb.frac, V), 1 << V)
        limit = product(supply, V, self._duty_limit.raw, self._duty_limit.frac, V)
        setpoint = product(target_raw, 0, self._target_lsb.raw, self._target_lsb.frac, Z) - self.theta0
        z_t, v_t, a_t = self.target.update(setpoint, target_fresh)
        z_t = min(max(z_t, self.target_min), self.target_max)
        y = self.measured_angle(tps1_counts, tps2_counts) - self.theta0

        lsb = self._current_lsb
        current = product(current_raw, 0, lsb.raw, lsb.frac, I)
        if self.compensate_faults:
            # less the identified part's voltage beyond the model's (FftcController.step)
            identified, emf = self.identification, self._back_emf
            back_emf = product(self.estimate[1], W, emf.raw, emf.frac, V)
            part = product(identified.resistance_error, R, current, I, V) + product(
                identified.constant_error, MU, back_emf, V, V
            )
            eta, f_a = self.effectiveness, saturate32(self.additive - part)
        else:
            eta, f_a = 1 << MU, 0
        d_c = self.friction.compensation
        reach = product(eta, MU, limit, V, V)
        low_v = saturate32(f_a - reach + d_c - self._overdrive)
        high_v = saturate32(f_a + reach + d_c + self._overdrive)
        u_r, mu_ref = self._reference_voltage(z_t, v_t, a_t, low_v, high_v)

        xr, xh = self.reference, self.estimate
        mu = self.memberships(y, xh[1])
        self.last_memberships = tuple(m / (1 << MU) for m in mu)  # measured through XCP (ecu.xcp)
        g = _matrix(self.g, mu)
        if self.observer == "paper":
            correction = 0
        else:
            travel = product(xh[1], W, self._period.raw, self._period.frac, Z)
            share = self._contact_share(y, travel) - self.smoothed_preload(y)
            correction = product(share, MU, self._preload_v.raw, self._preload_v.frac, V)
        u_n = saturate32(
            u_r
            - d_c
            + correction
            + mac([(xr[0] - xh[0], Z, g[0].raw, g[0].frac), (xr[1] - xh[1], W, g[1].raw, g[1].frac)], V)
        )
        command = min(max(saturate32(divide((u_n - f_a) << MU, eta)), -limit), limit)
        duty = divide(command * round(100 / DUTY_LSB_PCT), supply)
        applied = command
        if applied_duty_raw is not None:
            applied = divide(applied_duty_raw * supply, round(100 / DUTY_LSB_PCT))

        if self.observer == "paper":
            self._paper_observer(mu, y, applied, current_raw)
            detected = self.detector.update(abs(self.residual))
            self.faults.detected_as_additive(detected)
        else:
            self._cascade(mu, y, current, applied, correction)
            self.friction.update(
                z_t, v_t, self.reference, self.estimate, self.disturbance, self.backlash.crossing
            )
            detected = self.detector.update(abs(self.fault), self.threshold_v, self.steady_threshold_v)
            self.faults.update(detected, u_n, self.fault)

        ref1, ref2 = self._advance(mu_ref, xr, u_r)
        if ref1 <= self.low or ref1 >= self.high:
            ref1, ref2 = min(max(ref1, self.low), self.high), 0
        self.reference = [ref1, ref2]
        return duty

    def _contact_area(self, z: int) -> int:
        """``integral_0^z clip(s / w) ds`` in Q(Z)."""
        if abs(z) <= self._contact_width:
            c = self._contact_curvature
            return product(product(z, Z, z, Z, Z), Z, c.raw, c.frac, Z)
        return abs(z) - self._contact_half_width

    def _contact_share(self, z: int, travel: int) -> int:
        """``clip(z / w)``, or its mean over ``[z, z + travel]``, in Q(MU)."""
        if abs(travel) < self._small_travel:
            return min(max(divide(z << MU, self._contact_width), -(1 << MU)), 1 << MU)
        return divide((self._contact_area(z + travel) - self._contact_area(z)) << MU, travel)

    def _cascade(self, mu: tuple[int, ...], y: int, current: int, applied: int, correction: int) -> None:
        """Both observers one period on, from the measured ``current`` (A, Q24)."""
        z1, z2 = self.estimate
        d, i_hat, f = self.disturbance, self.current, self.additive
        emf = self._back_emf
        identified = self.identification
        resistive = product(identified.resistance_error, R, current, I, V)
        constant = (1 << MU) + identified.constant_error
        back_emf = product(constant, MU, product(z2, W, emf.raw, emf.frac, V), V, V)
        driven = saturate32(product(self.effectiveness, MU, applied, V, V) - back_emf - resistive)
        conductance, average = self._conductance, self._current_average
        steady = product(saturate32(driven + f), V, conductance.raw, conductance.frac, I)
        mean_current = saturate32(steady + product(current - steady, I, average.raw, average.frac, I))
        contact = product(correction, V, conductance.raw, conductance.frac, I)
        driving_current = saturate32(product(constant, MU, mean_current, I, I) - contact)
        innovation = y - z1
        a, b, gain = _matrix(self.ma, mu), _matrix(self.mb, mu), _matrix(self.ml, mu)
        rows = []
        for row, out in ((0, Z), (1, W), (2, V)):
            rows.append(
                mac(
                    [
                        (z1, Z, a[3 * row].raw, a[3 * row].frac),
                        (z2, W, a[3 * row + 1].raw, a[3 * row + 1].frac),
                        (d, V, a[3 * row + 2].raw, a[3 * row + 2].frac),
                        (driving_current, I, b[row].raw, b[row].frac),
                        (innovation, Z, gain[row].raw, gain[row].frac),
                    ],
                    out,
                )
            )
        n1, n2, n3 = rows
        ea, eb, el = self.ea, self.eb, self.el
        current_innovation = current - i_hat
        # The back-EMF at the speed a share of the way through the period (FftcController._cascade).
        share = self._speed_share
        speed = saturate32(z2 + product(n2 - z2, W, share.raw, share.frac, W))
        back_emf = product(constant, MU, product(speed, W, emf.raw, emf.frac, V), V, V)
        driven = saturate32(product(self.effectiveness, MU, applied, V, V) - back_emf - resistive)
        next_current = mac(
            [
                (i_hat, I, ea[0].raw, ea[0].frac),
                (f, V, ea[1].raw, ea[1].frac),
                (driven, V, eb[0].raw, eb[0].frac),
                (current_innovation, I, el[0].raw, el[0].frac),
            ],
            I,
        )
        next_fault = mac(
            [
                (i_hat, I, ea[2].raw, ea[2].frac),
                (f, V, ea[3].raw, ea[3].frac),
                (driven, V, eb[1].raw, eb[1].frac),
                (current_innovation, I, el[1].raw, el[1].frac),
            ],
            V,
        )
        pressed = logic.stop_pressed(y, n1, self.low, self.high, self.stop_zone)
        if pressed:
            n1, n2 = logic.held_on_stop(pressed, n1, n2, self.low, self.high, 0)
            n3, next_fault = d, f
        self.estimate = [n1, n2]
        self.disturbance = n3
        self.current, self.additive = next_current, next_fault
        loss = product(self.effectiveness - (1 << MU), MU, applied, V, V)
        self.fault = saturate32(next_fault + loss)
        unidentified = self._update_threshold(current)
        if not (pressed or self.detector.detected) and unidentified < self._clean:
            previous_current, previous_speed, _ = self._last_period
            identified.update(next_fault, previous_current, product(previous_speed, W, emf.raw, emf.frac, V))
        self._last_period = (current, speed, self._speed_error(z2, current))
        self.residual = saturate32(abs(self.fault) - self.threshold_v)

    def _speed_error(self, z2: int, current: int) -> int:
        """``FftcController._speed_error`` in Q20."""
        share, weight = self._inertia_share, self._speed_weight
        error = product(abs(z2 - self._slow_speed), W, share.raw, share.frac, W)
        self._slow_speed = saturate32(
            self._slow_speed + product(z2 - self._slow_speed, W, weight.raw, weight.frac, W)
        )
        return saturate32(error + self.backlash.speed(current))

    def _update_threshold(self, current: int) -> int:
        """``FftcController._update_threshold`` in integers (V, Q24)."""
        self.backlash.on_current(current)
        previous_current, previous_speed, speed_error = self._last_period
        inductive, constant_max = self._inductive, self._constant_max
        unidentified = mac(
            [
                (abs(current - previous_current), I, inductive.raw, inductive.frac),
                (speed_error, W, constant_max.raw, constant_max.frac),
            ],
            V,
        )
        identified = self.identification
        resistance = (
            self._identified_resistance if identified.resistance_identified else self._resistance_tolerance
        )
        constant = self._identified_constant if identified.constant_identified else self._constant_tolerance
        steady = mac(
            [
                (abs(previous_current), I, resistance.raw, resistance.frac),
                (abs(previous_speed), W, constant.raw, constant.frac),
            ],
            V,
        )
        self.steady_threshold_v = self.steady_threshold.update(steady)
        self.threshold_v = saturate32(self.threshold.update(unidentified) + self.steady_threshold_v)
        return unidentified

    def _paper_observer(self, mu: tuple[int, ...], y: int, applied: int, current_raw: int) -> None:
        xh = self.estimate
        innovation = y - xh[0]
        k = _matrix(self.k, mu)
        gain = self.l[0].blend(mu)
        next1, next2 = self._advance(mu, xh, saturate32(applied + self.fault))
        next1 = saturate32(next1 + product(innovation, Z, k[0].raw, k[0].frac, Z))
        next2 = saturate32(next2 + product(innovation, Z, k[1].raw, k[1].frac, W))
        pressed = logic.stop_pressed(y, next1, self.low, self.high, self.stop_zone)
        if pressed:
            next1, next2 = logic.held_on_stop(pressed, next1, next2, self.low, self.high, 0)
        else:
            self.fault = saturate32(self.fault + product(innovation, Z, gain.raw, gain.frac, V))
        self.estimate = [next1, next2]
        self.additive = self.fault
        self._update_residual(current_raw, applied, xh[1])

    def _update_residual(self, current_raw: int, applied: int, speed: int) -> None:
        """The paper variant's detector (``ecu.laws.fftc``), low-passed."""
        if self._previous is not None:
            previous_current, previous_voltage, previous_speed = self._previous
            now, before, emf = self._current_now, self._current_before, self._back_emf
            residual = saturate32(
                mac(
                    [
                        (current_raw, 0, now.raw, now.frac),
                        (previous_current, 0, before.raw, before.frac),
                        (previous_speed, W, emf.raw, emf.frac),
                    ],
                    V,
                )
                - previous_voltage
            )
            weight = self._residual_weight
            self.residual = saturate32(
                self.residual + product(residual - self.residual, V, weight.raw, weight.frac, V)
            )
        self._previous = (current_raw, applied, speed)

    def step(self, inputs: ControlInputs) -> ControlOutputs:
        xh = self.estimate
        duty_raw = self.step_raw(*raw_inputs(inputs))
        return control_outputs(
            duty_raw=duty_raw,
            angle_raw=xh[0] + self.theta0,
            speed_raw=xh[1],
            fault_raw=self.fault,
            additive_raw=self.additive,
            disturbance_raw=self.disturbance,
            residual_raw=self.residual,
            effectiveness_raw=self.effectiveness,
            detected=self.fault_detected,
            kind=self.fault_kind,
            threshold_raw=self.threshold_v,
            **self.identified(self.identification.resistance_error, self.identification.constant_error),
        )

    def identified(self, resistance_error_raw: int, constant_error_raw: int) -> dict[str, float]:
        """The identified resistance and motor constant from the law's integers."""
        throttle = self.calibration.throttle
        return {
            "identified_resistance_ohm": throttle.resistance_ohm + to_float(resistance_error_raw, R),
            "identified_motor_constant": throttle.back_emf_v_s_per_rad
            * (1.0 + to_float(constant_error_raw, MU)),
        }

    # --- the gains as the integers hold them -----------------------------------------------------

    def quantized_calibration(self) -> FftcCalibration:
        def matrices(entries: list[_RuleEntry], shape: tuple[int, int]) -> list[np.ndarray]:
            columns = [entry.values() for entry in entries]
            return [
                np.array([column[i] for column in columns]).reshape(shape) for i in range(len(columns[0]))
            ]

        c = self.calibration.fftc
        electrical = ObserverGains(
            [np.array([e.value for e in self.ea]).reshape(2, 2)],
            [np.array([e.value for e in self.eb]).reshape(2, 1)],
            [np.array([e.value for e in self.el]).reshape(2, 1)],
        )
        return replace(
            c,
            a=matrices(self.a, (2, 2)),
            b=matrices(self.b, (2, 1)),
            controller_gains=matrices(self.f, (1, 2)),
            tracking_gains=matrices(self.g, (1, 2)),
            observer_state_gains=matrices(self.k, (2, 1)),
            observer_fault_gains=matrices(self.l, (1, 1)),
            mechanical=ObserverGains(
                matrices(self.ma, (3, 3)), matrices(self.mb, (3, 1)), matrices(self.ml, (3, 1))
            ),
            electrical=electrical,
        )

    def recertify(self) -> dict[str, float]:
        """The design's LMIs rebuilt with the quantised gains and rule matrices and the design's own
        Lyapunov matrices: smallest eigenvalues (> 0 certifies) and largest vertex spectral radii."""
        q = self.quantized_calibration()
        return certificate_checks(
            q.a,
            q.b,
            q.controller_gains,
            q.tracking_gains,
            q.observer_state_gains,
            q.observer_fault_gains,
            q.mechanical,
            q.electrical,
            q.document,
            self.calibration.supply_voltage_v,
        )


def raw_inputs(inputs: ControlInputs) -> tuple[int, int, int, int, int, bool, int | None]:
    """The arguments of ``step_raw``: the DBC's raw values of one period's inputs."""
    return (
        inputs.tps1_counts,
        inputs.tps2_counts,
        round(inputs.motor_current_a / CURRENT_LSB_A),
        round(inputs.target_rad / TARGET_LSB_RAD),
        round(inputs.supply_voltage_v / SUPPLY_LSB_V),
        inputs.target_fresh,
        None if inputs.applied_duty_pct is None else round(inputs.applied_duty_pct / DUTY_LSB_PCT),
    )


def control_outputs(
    *,
    duty_raw: int,
    angle_raw: int,
    speed_raw: int,
    fault_raw: int,
    additive_raw: int,
    disturbance_raw: int,
    residual_raw: int,
    effectiveness_raw: int,
    detected: bool,
    kind: str,
    threshold_raw: int = 0,
    identified_resistance_ohm: float = 0.0,
    identified_motor_constant: float = 0.0,
) -> ControlOutputs:
    """One period's outputs from the integers of the law (the estimate the period started from, the
    fault estimates it ended with), for the Python law and its generated C alike."""
    return ControlOutputs(
        duty_pct=duty_raw * DUTY_LSB_PCT,
        estimated_angle_rad=to_float(angle_raw, Z),
        estimated_speed_rad_s=to_float(speed_raw, W),
        estimated_fault_v=to_float(fault_raw, V),
        actuator_fault_detected=detected,
        actuator_fault_kind=kind,
        estimated_additive_fault_v=to_float(additive_raw, V),
        estimated_effectiveness=to_float(effectiveness_raw, MU),
        estimated_disturbance_v=to_float(disturbance_raw, V),
        fault_residual_v=to_float(residual_raw, V),
        detection_threshold_v=to_float(threshold_raw, V),
        identified_resistance_ohm=identified_resistance_ohm,
        identified_motor_constant=identified_motor_constant,
    )
