"""The control-task interface every throttle control law implements.

A control law is pure: it gets the conditioned measurements of one control period and returns the
command of that period. It reads no bus and no clock; time is its fixed ``period_s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class ControlInputs:
    target_rad: float
    """Target plate angle after the ECU's clamp."""
    angle_rad: float
    """Plate angle from the two position sensors."""
    tps1_counts: int
    tps2_counts: int
    motor_current_a: float
    supply_voltage_v: float
    target_fresh: bool = False
    """A new setpoint frame arrived this period; between frames the target is held."""
    applied_duty_pct: float | None = None
    """Replay only: the duty the bridge received this period in a recording. The observers then
    model that command instead of the law's own, so that two laws replayed on one recording see
    the same actuator (the measured current came from that command); None in operation."""


@dataclass(frozen=True)
class ControlOutputs:
    duty_pct: float
    """Signed H-bridge duty, within the law's duty clamp."""
    estimated_angle_rad: float
    estimated_speed_rad_s: float
    estimated_fault_v: float = 0.0
    """Estimated actuator fault as the terminal voltage error it makes now (its additive
    equivalent); 0 for laws without a fault estimate."""
    actuator_fault_detected: bool = False
    actuator_fault_kind: str = "None"
    """The DBC's ``ActuatorFaultKind``: None, Additive, Effectiveness or Undetermined."""
    estimated_additive_fault_v: float = 0.0
    """The part of the fault that does not scale with the command."""
    estimated_effectiveness: float = 1.0
    """Terminal voltage per commanded voltage, 1 when healthy."""
    estimated_disturbance_v: float = 0.0
    """Mechanical disturbance (friction, spring and preload errors) as the voltage that cancels it."""
    fault_residual_v: float = 0.0
    """The detector's residual: for the FFTC's cascade, ``|f_hat|`` beyond the adaptive threshold."""
    detection_threshold_v: float = 0.0
    """The adaptive threshold: the part of ``|f_hat|`` the part's tolerances can explain now."""
    identified_resistance_ohm: float = 0.0
    """The winding resistance as identified (0 for laws that do not identify it)."""
    identified_motor_constant: float = 0.0
    """The motor constant as identified, V s/rad (0 for laws that do not identify it)."""


class ControlLaw(Protocol):
    controller_type: str
    """The law's name in the DBC's ``ControllerType`` value table."""
    period_s: float

    def reset(self, angle_rad: float) -> None:
        """Forget all state; start again from a plate at rest at ``angle_rad``."""
        ...

    def step(self, inputs: ControlInputs) -> ControlOutputs: ...
