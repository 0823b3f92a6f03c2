"""H-bridge motor driver: PWM duty and supply voltage in, motor terminal voltage out."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class HBridge:
    """An H-bridge driven by a signed duty cycle.

    ``voltage = (1 - effectiveness_loss) * quantised(duty) / 100 * supply + additive_fault``;
    a disabled bridge leaves the motor terminals open (``None``), whatever the fault.
    """

    supply_voltage_v: float = 12.0
    duty_resolution_pct: float = 0.1
    """Smallest duty step the PWM timer can produce (0.1 % = a 1000-count period)."""
    duty_limit_pct: float = 100.0

    def terminal_voltage_v(
        self,
        duty_pct: float,
        enabled: bool,
        additive_fault_v: float = 0.0,
        effectiveness_loss: float = 0.0,
    ) -> float | None:
        if not enabled:
            return None
        duty = min(max(duty_pct, -self.duty_limit_pct), self.duty_limit_pct)
        duty = round(duty / self.duty_resolution_pct) * self.duty_resolution_pct
        return (1.0 - effectiveness_loss) * duty / 100.0 * self.supply_voltage_v + additive_fault_v
