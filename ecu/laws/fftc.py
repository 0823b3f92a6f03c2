"""The Fuzzy Fault Tolerant Controller (paper section 3) in discrete time, float reference version.

One ``step`` per control period, in the shifted state ``x = [theta - theta0, theta_dot]`` of the
T-S model (``ecu.model.ts_model``) and with the certified gains of the ECU's calibration
(``ecu.calibration``, section ``fftc``):

1. Nominal reference model (eq. 25 with the PDC law): ``u_r = u_ss(target) - sum_j mu_j(x_r) F_j
   (x_r - x_target)``, where ``u_ss`` is the voltage that holds the smoothed model (13) at the
   target. ``u_r`` is clamped to a share of the supply (``reference_voltage_share``), so the
   reference model only asks for what the motor can do with headroom left for the fault
   compensation and the tracking term; its angle is kept inside the travel, like the plate.
   A large step saturates that clamp, outside the ellipsoid where the PDC is certified; there the
   reference model follows a time-optimal slew: full voltage, then full braking from the braking
   curve ``v^2 = 2 a |e|`` on, until the linear law takes over near the target.
2. FTC law (eq. 29): ``u_f = u_r - S f_hat + sum_j mu_j G_j (x_r - x_hat)``, clamped to the duty
   limit. (The printed eq. 29 puts ``u`` inside the bracket of ``G_j``; eq. 32-33 derive with it
   outside, which is what is implemented.)
3. T-S PI observer (eq. 30) in discrete time: ``x_hat+ = sum_i mu_i (Ad_i x_hat + Bd_i (u + f_hat)
   + K_i (y - C x_hat))``, ``f_hat+ = f_hat + sum_i mu_i L_i (y - C x_hat)``. It is driven by the
   voltage actually applied after the clamp, which is its anti-windup: the estimate never
   integrates a command the bridge did not deliver.
4. Memberships (eq. 26) from the measured angle and the estimated speed for the observer and the
   FTC law, from the reference model's own state for the reference model.
5. Fault detector: the motor-current residual of ``ecu.laws.fault_detection`` (the terminal fault
   voltage, blind to friction), low-passed, above ``detect_on_v`` for ``detect_on_s`` sets the
   fault flag, below ``detect_off_v`` for ``detect_off_s`` clears it.

The 2x2 algebra is written out in scalars: this runs every millisecond.
"""

from __future__ import annotations

import math

from etv_hil.ecu.calibration import EcuCalibration, FftcCalibration
from etv_hil.ecu.laws.fault_detection import HysteresisDetector
from etv_hil.ecu.laws.interface import ControlInputs, ControlOutputs


class _Rules:
    """The calibration's numbers as flat Python floats for the per-step arithmetic."""

    def __init__(self, calibration: FftcCalibration) -> None:
        self.a = [tuple(float(v) for v in a.ravel()) for a in calibration.a]
        self.b = [(float(b[0, 0]), float(b[1, 0])) for b in calibration.b]
        self.f = [(float(g[0, 0]), float(g[0, 1])) for g in calibration.controller_gains]
        self.g = [(float(g[0, 0]), float(g[0, 1])) for g in calibration.tracking_gains]
        self.k = [(float(k[0, 0]), float(k[1, 0])) for k in calibration.observer_state_gains]
        self.l = [float(fault[0, 0]) for fault in calibration.observer_fault_gains]
        self.s = list(calibration.fault_compensation)
        self.theta0 = calibration.model.theta0_rad


class FftcController:
    """The FFTC control law behind the ECU's control-task interface (``ecu.laws.interface``)."""

    def __init__(self, calibration: EcuCalibration, compensate_faults: bool = True) -> None:
        """``compensate_faults=False`` gives the PDC baseline: the same reference model, observer and
        tracking term, without the fault compensation ``-S f_hat`` of eq. (29)."""
        self.calibration = calibration
        self.settings = calibration.fftc.settings
        self.compensate_faults = compensate_faults
        self.controller_type = "FFTCFloat" if compensate_faults else "PDC"
        self.period_s = calibration.period_s
        self.model = calibration.fftc.model
        throttle = calibration.throttle
        self._resistance_ohm = throttle.resistance_ohm
        self._back_emf = throttle.back_emf_v_s_per_rad
        self._duty_limit_pct = calibration.safety.duty_limit_pct
        self._r = _Rules(calibration.fftc)
        s = self.settings
        self.detector = HysteresisDetector(
            s.detect_on_v,
            s.detect_off_v,
            max(1, round(s.detect_on_s / self.period_s)),
            max(1, round(s.detect_off_s / self.period_s)),
        )
        self._decay = math.exp(-throttle.resistance_ohm * self.period_s / throttle.inductance_h)
        self._residual_weight = self.period_s / (s.residual_filter_s + self.period_s)
        self.reset(self._r.theta0)

    def reset(self, angle_rad: float) -> None:
        z = angle_rad - self._r.theta0
        self.reference = [z, 0.0]
        self.estimate = [z, 0.0]
        self.fault_estimate_v = 0.0
        self.detector.reset()
        self.residual_v = 0.0
        self._previous: tuple[float, float, float] | None = None
        """Current, applied voltage and estimated speed of the previous period."""
        self.last_reference_voltage_v = 0.0

    def _blend(self, mu: tuple[float, ...], x: list[float], u: float) -> tuple[float, float]:
        """``sum_i mu_i (Ad_i x + Bd_i u)``."""
        next1 = next2 = 0.0
        for weight, a, b in zip(mu, self._r.a, self._r.b, strict=True):
            next1 += weight * (a[0] * x[0] + a[1] * x[1] + b[0] * u)
            next2 += weight * (a[2] * x[0] + a[3] * x[1] + b[1] * u)
        return next1, next2

    def step(self, inputs: ControlInputs) -> ControlOutputs:
        r = self._r
        settings = self.settings
        supply = max(inputs.supply_voltage_v, 1.0)
        limit_v = self._duty_limit_pct / 100.0 * supply
        z_target = inputs.target_rad - r.theta0
        y = inputs.angle_rad - r.theta0
        xr, xh = self.reference, self.estimate

        mu_ref = self.model.memberships(xr[0], xr[1])
        u_r = self.model.holding_voltage_v(z_target)
        for weight, f in zip(mu_ref, r.f, strict=True):
            u_r -= weight * (f[0] * (xr[0] - z_target) + f[1] * xr[1])
        reference_limit = settings.reference_voltage_share * limit_v
        u_r = min(max(u_r, -reference_limit), reference_limit)
        error = z_target - xr[0]
        if xr[1] * error > 0:
            # Past the braking curve v^2 = 2 a |e| of a time-optimal slew, brake (fully once a band
            # beyond it), so that the reference model, and the plate that follows it, stop at the
            # target and not in the stop 0.03 rad behind it. The band keeps the switch from chattering.
            excess = (
                abs(xr[1]) - math.sqrt(2.0 * settings.braking_rad_s2 * abs(error))
            ) / settings.braking_band_rad_s
            if excess > 0:
                brake = -math.copysign(reference_limit, xr[1])
                share = min(excess, 1.0)
                u_r = share * brake + (1.0 - share) * u_r

        mu = self.model.memberships(y, xh[1])
        u_f = u_r
        compensation = self.fault_estimate_v if self.compensate_faults else 0.0
        for weight, g, s in zip(mu, r.g, r.s, strict=True):
            u_f += weight * (g[0] * (xr[0] - xh[0]) + g[1] * (xr[1] - xh[1]) - s * compensation)
        applied = min(max(u_f, -limit_v), limit_v)

        innovation = y - xh[0]
        next1, next2 = self._blend(mu, xh, applied + self.fault_estimate_v)
        fault_rate = 0.0
        for weight, k, gain in zip(mu, r.k, r.l, strict=True):
            next1 += weight * k[0] * innovation
            next2 += weight * k[1] * innovation
            fault_rate += weight * gain * innovation
        low, high = settings.travel_low_rad - r.theta0, settings.travel_high_rad - r.theta0
        pressed_low = y <= low + settings.stop_zone_rad and next1 < low
        pressed_high = y >= high - settings.stop_zone_rad and next1 > high
        if pressed_low or pressed_high:
            # The model has no stops: pressed against one, the plate stands still whatever the
            # voltage, and the observer would learn the stop's reaction as an actuator fault (and
            # the compensation would press harder still). While the model drives into the stop,
            # hold the fault estimate and keep the state on the stop with no speed into it.
            next1, next2 = (low, max(next2, 0.0)) if pressed_low else (high, min(next2, 0.0))
        else:
            self.fault_estimate_v += fault_rate
        self.estimate = [next1, next2]

        ref1, ref2 = self._blend(mu_ref, xr, u_r)
        if ref1 <= low or ref1 >= high:
            ref1, ref2 = min(max(ref1, low), high), 0.0
        self.reference = [ref1, ref2]
        self.last_reference_voltage_v = u_r
        self._update_residual(inputs.motor_current_a, applied, xh[1])
        return ControlOutputs(
            duty_pct=applied / supply * 100.0,
            estimated_angle_rad=xh[0] + r.theta0,
            estimated_speed_rad_s=xh[1],
            estimated_fault_v=self.fault_estimate_v,
            actuator_fault_detected=self.detector.update(abs(self.residual_v)),
        )

    def _update_residual(self, current_a: float, applied_v: float, speed_rad_s: float) -> None:
        """The terminal fault voltage over the last period (``ecu.laws.fault_detection``), low-passed."""
        if self._previous is not None:
            previous_current, previous_voltage, previous_speed = self._previous
            residual = (
                self._resistance_ohm * (current_a - self._decay * previous_current) / (1.0 - self._decay)
                - previous_voltage
                + self._back_emf * previous_speed
            )
            self.residual_v += self._residual_weight * (residual - self.residual_v)
        self._previous = (current_a, applied_v, speed_rad_s)

    @property
    def fault_detected(self) -> bool:
        return self.detector.detected
