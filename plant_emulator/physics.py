"""Throttle body mechanics and motor electrics: the paper's third-order model, eq. (8), made physical.

Beyond eq. (8) the emulator models what a real throttle body does at its limits:

* Coulomb friction either as a stiction (Karnopp) model, the default: the plate sticks while the
  applied torque stays within the break-away friction; or ``smooth``: the paper's eq. (12)
  ``sgn(x) ~ (2/pi) arctan(varpi x)`` applied to both sign terms, the assumption of its T-S model;
* the limp-home preload ``D sgn(th - th0)`` as a stiff contact of finite width in the stiction model
  (a real preloaded spring pair), as the arctan form in the smooth model;
* inelastic hard stops at the closed and wide-open ends of travel;
* optional gear backlash: a two-inertia model with a dead-zone gear contact;
* an open H-bridge: no current can be driven; a current still flowing freewheels through the body
  diodes against the supply and dies out.

Integration is fixed step and deterministic: ``advance`` splits each control period into sub-steps,
updates the current with the exact solution of ``L i' = u - Kv w - R i`` over the sub-step, then the
speeds and angles with semi-implicit Euler. ``smooth_derivatives`` is the continuous right-hand side
of the smooth model for checking the integrator against ``scipy.integrate.solve_ivp``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from etv_hil.plant_emulator.profiles import ThrottleParameters

FrictionModel = Literal["stiction", "smooth"]
FRICTION_MODELS: tuple[str, ...] = ("stiction", "smooth")
_TWO_OVER_PI = 2.0 / math.pi


@dataclass
class ThrottleState:
    angle_rad: float
    speed_rad_s: float
    current_a: float = 0.0
    motor_angle_rad: float = 0.0
    """Motor side angle referred to the plate; equals the plate angle without backlash."""
    motor_speed_rad_s: float = 0.0


class ThrottleBody:
    """The throttle body plant: advance it by a control period with a motor terminal voltage."""

    def __init__(
        self,
        parameters: ThrottleParameters,
        friction: FrictionModel = "stiction",
        initial_angle_rad: float | None = None,
    ) -> None:
        if friction not in FRICTION_MODELS:
            raise ValueError(f"friction model must be one of {FRICTION_MODELS}, got {friction!r}")
        self.parameters = parameters
        self.friction: FrictionModel = friction
        angle = parameters.limp_home_angle_rad if initial_angle_rad is None else initial_angle_rad
        angle = min(max(angle, parameters.min_angle_rad), parameters.max_angle_rad)
        self.state = ThrottleState(angle, 0.0, 0.0, angle, 0.0)
        self.plate_stuck = False
        """Fault: the plate is mechanically jammed where it is."""
        self._has_backlash = parameters.backlash_rad > 0
        share = parameters.motor_inertia_share if self._has_backlash else 0.0
        self._motor_inertia = parameters.inertia_kg_m2 * share
        self._plate_inertia = parameters.inertia_kg_m2 * (1.0 - share)

    # --- torques shared by the integrator and the continuous model ------------------------------

    def spring_torque_nm(self, angle_rad: float) -> float:
        """Return spring plus limp-home preload, eq. (6), with the model's form of the sign term."""
        p = self.parameters
        offset = angle_rad - p.limp_home_angle_rad
        if self.friction == "smooth":
            preload = _TWO_OVER_PI * math.atan(p.spring_smoothing_per_rad * offset)
        else:
            preload = min(max(offset / p.limp_home_transition_rad, -1.0), 1.0)
        return -p.spring_rate_nm_per_rad * offset - p.limp_home_preload_nm * preload

    def smooth_friction_torque_nm(self, speed_rad_s: float) -> float:
        """Coulomb friction with the paper's eq. (12) smoothing."""
        p = self.parameters
        return -p.coulomb_friction_nm * _TWO_OVER_PI * math.atan(p.friction_smoothing_s_per_rad * speed_rad_s)

    def smooth_derivatives(self, state: list[float], voltage_v: float) -> list[float]:
        """Right-hand side of eq. (8) with eq. (12) smoothing, state ``[angle, speed, current]``."""
        p = self.parameters
        angle, speed, current = state
        torque = (
            p.torque_constant_nm_per_a * current
            + self.spring_torque_nm(angle)
            - p.viscous_damping_nm_s_per_rad * speed
            + self.smooth_friction_torque_nm(speed)
        )
        current_rate = (
            voltage_v - p.back_emf_v_s_per_rad * speed - p.resistance_ohm * current
        ) / p.inductance_h
        return [speed, torque / p.inertia_kg_m2, current_rate]

    # --- integration -----------------------------------------------------------------------------

    def advance(self, terminal_voltage_v: float | None, duration_s: float, substeps: int) -> ThrottleState:
        """Integrate over ``duration_s`` in ``substeps`` fixed steps; ``None`` means bridge open."""
        h = duration_s / substeps
        p = self.parameters
        decay = math.exp(-h * p.resistance_ohm / p.inductance_h)
        for _ in range(substeps):
            self._update_current(terminal_voltage_v, h, decay)
            if self._has_backlash:
                self._step_two_inertia(h)
            else:
                self._step_single_inertia(h)
        return self.state

    def _update_current(self, terminal_voltage_v: float | None, h: float, decay: float) -> None:
        p = self.parameters
        s = self.state
        back_emf = p.back_emf_v_s_per_rad * s.motor_speed_rad_s
        if terminal_voltage_v is not None:
            steady = (terminal_voltage_v - back_emf) / p.resistance_ohm
            s.current_a = steady + (s.current_a - steady) * decay
            return
        if s.current_a == 0.0:
            return
        # Open bridge: the body diodes clamp the terminals to -sgn(i) x supply until i reaches 0.
        clamp = -math.copysign(p.supply_voltage_v, s.current_a)
        steady = (clamp - back_emf) / p.resistance_ohm
        updated = steady + (s.current_a - steady) * decay
        s.current_a = 0.0 if updated * s.current_a <= 0.0 else updated

    def _plate_acceleration(self, applied_nm: float, speed: float, inertia: float) -> tuple[float, bool]:
        """Plate acceleration under applied torque, and whether the plate stays stuck (stiction)."""
        p = self.parameters
        if self.friction == "smooth":
            friction = self.smooth_friction_torque_nm(speed)
            return (applied_nm - p.viscous_damping_nm_s_per_rad * speed + friction) / inertia, False
        if speed == 0.0:
            if abs(applied_nm) <= p.breakaway_static_nm:
                return 0.0, True
            return (applied_nm - math.copysign(p.coulomb_friction_nm, applied_nm)) / inertia, False
        friction = math.copysign(p.coulomb_friction_nm, speed)
        return (applied_nm - p.viscous_damping_nm_s_per_rad * speed - friction) / inertia, False

    def _integrate_plate(self, applied_nm: float, h: float, inertia: float) -> None:
        s = self.state
        if self.plate_stuck:
            s.speed_rad_s = 0.0
            return
        speed = s.speed_rad_s
        acceleration, stuck = self._plate_acceleration(applied_nm, speed, inertia)
        if stuck:
            return
        new_speed = speed + h * acceleration
        if self.friction == "stiction" and speed != 0.0 and new_speed * speed < 0.0:
            # Friction alone cannot reverse the motion within a step: the plate stops here.
            new_speed = 0.0
        new_angle = s.angle_rad + h * new_speed
        p = self.parameters
        if new_angle <= p.min_angle_rad:
            new_angle = p.min_angle_rad
            new_speed = max(new_speed, 0.0)
        elif new_angle >= p.max_angle_rad:
            new_angle = p.max_angle_rad
            new_speed = min(new_speed, 0.0)
        s.angle_rad = new_angle
        s.speed_rad_s = new_speed

    def _step_single_inertia(self, h: float) -> None:
        s = self.state
        applied = self.parameters.torque_constant_nm_per_a * s.current_a + self.spring_torque_nm(s.angle_rad)
        self._integrate_plate(applied, h, self._plate_inertia)
        s.motor_angle_rad = s.angle_rad
        s.motor_speed_rad_s = s.speed_rad_s

    def _gear_contact_torque_nm(self) -> float:
        """Torque through the gear mesh: zero inside the backlash gap, a stiff damped contact outside."""
        p = self.parameters
        s = self.state
        half_gap = p.backlash_rad / 2
        twist = s.motor_angle_rad - s.angle_rad
        if abs(twist) <= half_gap:
            return 0.0
        penetration = twist - math.copysign(half_gap, twist)
        torque = p.gear_contact_stiffness_nm_per_rad * penetration + p.gear_contact_damping_nm_s_per_rad * (
            s.motor_speed_rad_s - s.speed_rad_s
        )
        # A contact can push, never pull.
        return torque if torque * penetration > 0 else 0.0

    def _step_two_inertia(self, h: float) -> None:
        p = self.parameters
        s = self.state
        contact = self._gear_contact_torque_nm()
        motor_acceleration = (p.torque_constant_nm_per_a * s.current_a - contact) / self._motor_inertia
        s.motor_speed_rad_s += h * motor_acceleration
        s.motor_angle_rad += h * s.motor_speed_rad_s
        self._integrate_plate(contact + self.spring_torque_nm(s.angle_rad), h, self._plate_inertia)
