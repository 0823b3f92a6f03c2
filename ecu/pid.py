"""Production-style baseline: PID with spring feed-forward, anti-windup and a duty clamp.

It follows rusEFI's electronic throttle controller: an open-loop part from the target (the return
spring and limp-home preload the motor must hold, rusEFI's bias table), plus a closed-loop PID on the
position error, the sum clamped to the duty limit. The derivative acts on the measured angle
through a first-order filter, so a target step does not kick the output; the integrator only
integrates near the target (an integral zone) and while the output is not saturated in the
direction the error pushes (conditional integration), and is bounded: it is there to take out
friction and spring errors at rest, and must not wind up during a slew or its braking phase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.control import ControlInputs, ControlOutputs
from plant_emulator.profiles import ThrottleParameters


@dataclass(frozen=True)
class PidCalibration:
    kp_v_per_rad: float
    ki_v_per_rad_s: float
    kd_v_s_per_rad: float
    derivative_filter_s: float
    integrator_limit_v: float
    integral_zone_rad: float
    """The integrator only runs within this distance of the target (production ETC practice)."""
    spring_rate_nm_per_rad: float
    limp_home_preload_nm: float
    limp_home_angle_rad: float
    volts_per_nm: float
    """Motor voltage per newton metre of static torque, R / Kt."""
    duty_limit_pct: float

    @classmethod
    def for_throttle(
        cls,
        parameters: ThrottleParameters,
        duty_limit_pct: float,
        bandwidth_rad_s: float = 120.0,
        damping_ratio: float = 1.0,
    ) -> PidCalibration:
        """Pole placement on the linear part of eq. (10): ``J th'' = -(B + Kt Kv / R) th' - Ks th + Kt/R u``.

        The PD part places the closed-loop poles at ``bandwidth_rad_s`` with ``damping_ratio``; the
        integral is an eighth of the bandwidth, slow enough not to disturb them, fast enough to take
        out the Coulomb friction in well under a second.
        """
        p = parameters
        gain = p.input_gain_rad_s2_per_v
        damping = (
            p.viscous_damping_nm_s_per_rad
            + p.torque_constant_nm_per_a * p.back_emf_v_s_per_rad / p.resistance_ohm
        ) / p.inertia_kg_m2
        stiffness = p.spring_rate_nm_per_rad / p.inertia_kg_m2
        kp = max(bandwidth_rad_s**2 - stiffness, 0.0) / gain
        kd = max(2 * damping_ratio * bandwidth_rad_s - damping, 0.0) / gain
        return cls(
            kp_v_per_rad=kp,
            ki_v_per_rad_s=kp * bandwidth_rad_s / 8,
            kd_v_s_per_rad=kd,
            derivative_filter_s=0.003,
            integrator_limit_v=0.25 * p.supply_voltage_v,
            integral_zone_rad=0.05,
            spring_rate_nm_per_rad=p.spring_rate_nm_per_rad,
            limp_home_preload_nm=p.limp_home_preload_nm,
            limp_home_angle_rad=p.limp_home_angle_rad,
            volts_per_nm=p.resistance_ohm / p.torque_constant_nm_per_a,
            duty_limit_pct=duty_limit_pct,
        )


class PidController:
    """The PID law; ``step`` is one control period of ``period_s``."""

    controller_type = "PID"

    def __init__(self, calibration: PidCalibration, period_s: float) -> None:
        self.calibration = calibration
        self.period_s = period_s
        self._filter_weight = period_s / (calibration.derivative_filter_s + period_s)
        self.reset(0.0)

    def reset(self, angle_rad: float) -> None:
        self._integral_v = 0.0
        self._previous_angle_rad = angle_rad
        self._speed_rad_s = 0.0

    def feedforward_v(self, target_rad: float) -> float:
        """Voltage that holds the plate at the target against the return spring, eq. (6)."""
        c = self.calibration
        offset = target_rad - c.limp_home_angle_rad
        torque = c.spring_rate_nm_per_rad * offset + c.limp_home_preload_nm * math.copysign(1.0, offset)
        return torque * c.volts_per_nm

    def step(self, inputs: ControlInputs) -> ControlOutputs:
        c = self.calibration
        raw_speed = (inputs.angle_rad - self._previous_angle_rad) / self.period_s
        self._previous_angle_rad = inputs.angle_rad
        self._speed_rad_s += self._filter_weight * (raw_speed - self._speed_rad_s)

        error = inputs.target_rad - inputs.angle_rad
        supply = max(inputs.supply_voltage_v, 1.0)
        limit_v = c.duty_limit_pct / 100 * supply
        without_integral = (
            self.feedforward_v(inputs.target_rad)
            + c.kp_v_per_rad * error
            - c.kd_v_s_per_rad * self._speed_rad_s
        )
        candidate = self._integral_v + c.ki_v_per_rad_s * error * self.period_s
        candidate = min(max(candidate, -c.integrator_limit_v), c.integrator_limit_v)
        saturated_high = without_integral + candidate > limit_v
        saturated_low = without_integral + candidate < -limit_v
        in_zone = abs(error) <= c.integral_zone_rad
        if in_zone and not ((saturated_high and error > 0) or (saturated_low and error < 0)):
            self._integral_v = candidate
        voltage = min(max(without_integral + self._integral_v, -limit_v), limit_v)
        return ControlOutputs(
            duty_pct=voltage / supply * 100,
            estimated_angle_rad=inputs.angle_rad,
            estimated_speed_rad_s=self._speed_rad_s,
        )
