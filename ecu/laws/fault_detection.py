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
    """On after ``on_steps`` samples above ``on``, off after ``off_steps`` below ``off``.

    The values may be floats or fixed-point integers, as long as the thresholds are in the same unit.
    """

    on: float
    off: float
    on_steps: int
    off_steps: int
    detected: bool = False
    _count: int = 0

    def update(self, magnitude: float) -> bool:
        if not self.detected:
            self._count = self._count + 1 if magnitude > self.on else 0
            if self._count >= self.on_steps:
                self.detected, self._count = True, 0
        else:
            self._count = self._count + 1 if magnitude < self.off else 0
            if self._count >= self.off_steps:
                self.detected, self._count = False, 0
        return self.detected

    def reset(self) -> None:
        self.detected, self._count = False, 0
