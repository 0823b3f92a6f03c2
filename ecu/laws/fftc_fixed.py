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
voltages, fault (V)            Q24     +-128 V / 6e-8 V
memberships                    Q30     [0, 1] / 1e-9
ADC counts                     Q0      raw 12-bit TPS readings, the inputs
duty                           Q0      0.01 % steps, the DBC's raw DutyCycle, the output
=============================  ======  ==============================================

The nonlinear functions (the two membership partitions of eq. 17-18 and the holding voltage) are
lookup tables with linear interpolation on non-uniform axes, dense where the functions bend, as
an ECU's calibration curves are. The rule matrices are blended entry by entry with the weights
(``sum_i mu_i M_i``), each entry in the format its largest vertex value needs.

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
from etv_hil.ecu.calibration import EcuCalibration, FftcCalibration, certificate_checks
from etv_hil.ecu.laws.fault_detection import HysteresisDetector
from etv_hil.ecu.laws.fixed_point import (
    Coefficient,
    coefficient,
    mac,
    product,
    saturate32,
    shift_round,
    to_fixed,
    to_float,
)
from etv_hil.ecu.laws.interface import ControlInputs, ControlOutputs
from etv_hil.ecu.model.ts_model import rule_weights

Z = 24
W = 20
V = 24
MU = 30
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


def _round_divide(numerator: int, denominator: int) -> int:
    """Integer division rounded to nearest, halves away from zero."""
    quotient, remainder = divmod(abs(numerator), abs(denominator))
    if 2 * remainder >= abs(denominator):
        quotient += 1
    return quotient if (numerator >= 0) == (denominator > 0) else -quotient


class FixedPointFftcController:
    """The FFTC control law in integers, behind the control-task interface of ``ecu.laws.interface``."""

    def __init__(
        self,
        calibration: EcuCalibration,
        tps1: PositionSensorCharacteristic,
        tps2: PositionSensorCharacteristic,
        compensate_faults: bool = True,
    ) -> None:
        """``compensate_faults=False`` gives the PDC baseline (see ``ecu.laws.fftc``)."""
        self.calibration = calibration
        fftc = calibration.fftc
        self.settings = fftc.settings
        self.compensate_faults = compensate_faults
        self.controller_type = "FFTCFixed" if compensate_faults else "PDC"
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
        self._reference_share = coefficient(s.reference_voltage_share)
        self._braking = coefficient(2.0 * s.braking_rad_s2)
        self._braking_band = coefficient(1.0 / s.braking_band_rad_s)
        self.low = to_fixed(s.travel_low_rad - model.theta0_rad, Z)
        self.high = to_fixed(s.travel_high_rad - model.theta0_rad, Z)
        self.stop_zone = to_fixed(s.stop_zone_rad, Z)
        self.detector = HysteresisDetector(
            to_fixed(s.detect_on_v, V),
            to_fixed(s.detect_off_v, V),
            max(1, round(s.detect_on_s / self.period_s)),
            max(1, round(s.detect_off_s / self.period_s)),
        )
        resistance = throttle.resistance_ohm
        decay = math.exp(-resistance * self.period_s / throttle.inductance_h)
        # r = R (i+ - a i) / (1 - a) - u + Kv w, with the currents as raw DBC counts.
        self._current_now = coefficient(resistance / (1 - decay) * CURRENT_LSB_A)
        self._current_before = coefficient(-resistance * decay / (1 - decay) * CURRENT_LSB_A)
        self._back_emf = coefficient(throttle.back_emf_v_s_per_rad)
        self._residual_weight = coefficient(self.period_s / (s.residual_filter_s + self.period_s))

        span = max(abs(s.travel_low_rad - model.theta0_rad), abs(s.travel_high_rad - model.theta0_rad))
        # The T-S model's own functions (ecu.model.ts_model), tabulated as calibration curves.
        axis1 = _dense_near_zero(span, CURVE_POINTS, symmetric=False)
        axis2 = _dense_near_zero(model.speed_limit_rad_s, CURVE_POINTS, symmetric=False)
        axis_target = _dense_near_zero(span, CURVE_POINTS, symmetric=True)
        self.upper_weight_angle = _tabulate(model.angle_partition, axis1, Z, MU)
        self.upper_weight_speed = _tabulate(model.speed_partition, axis2, W, MU)
        self.holding_voltage = _tabulate(model.holding_voltage_v, axis_target, Z, V)

        self.a = _entries(fftc.a)
        self.b = _entries(fftc.b)
        self.f = _entries(fftc.controller_gains)
        self.g = _entries(fftc.tracking_gains)
        self.k = _entries(fftc.observer_state_gains)
        self.l = _entries(fftc.observer_fault_gains)
        self.s = _entries([np.array([value]) for value in fftc.fault_compensation])
        self.reset(model.theta0_rad)

    # --- state -----------------------------------------------------------------------------------

    def reset(self, angle_rad: float) -> None:
        z = to_fixed(angle_rad, Z) - self.theta0
        self.reference = [z, 0]
        self.estimate = [z, 0]
        self.fault = 0
        self.detector.reset()
        self.residual = 0
        self._previous: tuple[int, int, int] | None = None

    def memberships(self, z1: int, z2: int) -> tuple[int, int, int, int]:
        """``mu_1 .. mu_4`` in Q30 from the two interpolated partitions (eq. 17-18, 26)."""
        e1 = self.upper_weight_angle(abs(z1))
        e2 = self.upper_weight_speed(abs(z2))
        return rule_weights(e1, e2, 1 << MU, _q30_product)

    def _advance(self, mu: tuple[int, ...], x: list[int], u: int) -> tuple[int, int]:
        """``sum_i mu_i (Ad_i x + Bd_i u)`` with the blended rule matrices."""
        a = [entry.blend(mu) for entry in self.a]
        b = [entry.blend(mu) for entry in self.b]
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

    def step_raw(
        self, tps1_counts: int, tps2_counts: int, current_raw: int, target_raw: int, supply_raw: int
    ) -> int:
        """One control period on raw inputs: TPS counts, and the DBC's raw current, target and supply.

        Returns the raw duty (0.01 % steps)."""
        supply = max(product(supply_raw, 0, self._supply_lsb.raw, self._supply_lsb.frac, V), 1 << V)
        limit = product(supply, V, self._duty_limit.raw, self._duty_limit.frac, V)
        z_target = product(target_raw, 0, self._target_lsb.raw, self._target_lsb.frac, Z) - self.theta0
        y = self.measured_angle(tps1_counts, tps2_counts) - self.theta0
        xr, xh = self.reference, self.estimate

        mu_ref = self.memberships(xr[0], xr[1])
        f = [entry.blend(mu_ref) for entry in self.f]
        u_r = self.holding_voltage(z_target) - mac(
            [(xr[0] - z_target, Z, f[0].raw, f[0].frac), (xr[1], W, f[1].raw, f[1].frac)], V
        )
        reference_limit = product(limit, V, self._reference_share.raw, self._reference_share.frac, V)
        u_r = min(max(u_r, -reference_limit), reference_limit)
        error = z_target - xr[0]
        if xr[1] * error > 0:
            # The braking curve |v| = sqrt(2 a |e|) of ecu.fftc: 2 a |e| in Q40, its integer root in Q20.
            braking = self._braking
            curve = math.isqrt(max(shift_round(braking.raw * abs(error), braking.frac + Z - 2 * W), 0))
            excess = abs(xr[1]) - curve
            if excess > 0:
                band = self._braking_band
                share = min(product(excess, W, band.raw, band.frac, MU), 1 << MU)
                brake = -reference_limit if xr[1] > 0 else reference_limit
                u_r = saturate32(u_r + product(brake - u_r, V, share, MU, V))

        mu = self.memberships(y, xh[1])
        g = [entry.blend(mu) for entry in self.g]
        s = self.s[0].blend(mu)
        compensation = self.fault if self.compensate_faults else 0
        u_f = saturate32(
            u_r
            + mac(
                [
                    (xr[0] - xh[0], Z, g[0].raw, g[0].frac),
                    (xr[1] - xh[1], W, g[1].raw, g[1].frac),
                    (-compensation, V, s.raw, s.frac),
                ],
                V,
            )
        )
        applied = min(max(u_f, -limit), limit)

        innovation = y - xh[0]
        k = [entry.blend(mu) for entry in self.k]
        gain = self.l[0].blend(mu)
        next1, next2 = self._advance(mu, xh, saturate32(applied + self.fault))
        next1 = saturate32(next1 + product(innovation, Z, k[0].raw, k[0].frac, Z))
        next2 = saturate32(next2 + product(innovation, Z, k[1].raw, k[1].frac, W))
        pressed_low = y <= self.low + self.stop_zone and next1 < self.low
        pressed_high = y >= self.high - self.stop_zone and next1 > self.high
        if pressed_low or pressed_high:
            next1, next2 = (self.low, max(next2, 0)) if pressed_low else (self.high, min(next2, 0))
        else:
            self.fault = saturate32(self.fault + product(innovation, Z, gain.raw, gain.frac, V))
        self.estimate = [next1, next2]

        ref1, ref2 = self._advance(mu_ref, xr, u_r)
        if ref1 <= self.low or ref1 >= self.high:
            ref1, ref2 = min(max(ref1, self.low), self.high), 0
        self.reference = [ref1, ref2]
        self._update_residual(current_raw, applied, xh[1])
        self.detector.update(abs(self.residual))
        return _round_divide(applied * round(100 / DUTY_LSB_PCT), supply)

    def _update_residual(self, current_raw: int, applied: int, speed: int) -> None:
        """The terminal fault voltage over the last period (``ecu.laws.fault_detection``), low-passed."""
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

    @property
    def fault_detected(self) -> bool:
        return self.detector.detected

    def step(self, inputs: ControlInputs) -> ControlOutputs:
        xh = self.estimate
        duty_raw = self.step_raw(
            inputs.tps1_counts,
            inputs.tps2_counts,
            round(inputs.motor_current_a / CURRENT_LSB_A),
            round(inputs.target_rad / TARGET_LSB_RAD),
            round(inputs.supply_voltage_v / SUPPLY_LSB_V),
        )
        return ControlOutputs(
            duty_pct=duty_raw * DUTY_LSB_PCT,
            estimated_angle_rad=to_float(xh[0] + self.theta0, Z),
            estimated_speed_rad_s=to_float(xh[1], W),
            estimated_fault_v=to_float(self.fault, V),
            actuator_fault_detected=self.fault_detected,
        )

    # --- the gains as the integers hold them -----------------------------------------------------

    def quantized_calibration(self) -> FftcCalibration:
        def matrices(entries: list[_RuleEntry], shape: tuple[int, int]) -> list[np.ndarray]:
            columns = [entry.values() for entry in entries]
            return [
                np.array([column[i] for column in columns]).reshape(shape) for i in range(len(columns[0]))
            ]

        c = self.calibration.fftc
        return replace(
            c,
            a=matrices(self.a, (2, 2)),
            b=matrices(self.b, (2, 1)),
            controller_gains=matrices(self.f, (1, 2)),
            tracking_gains=matrices(self.g, (1, 2)),
            observer_state_gains=matrices(self.k, (2, 1)),
            observer_fault_gains=matrices(self.l, (1, 1)),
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
            q.document,
            self.calibration.supply_voltage_v,
        )
