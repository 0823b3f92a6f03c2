"""ECU calibration of the throttle control task (what a calibration engineer sets per throttle)."""

from __future__ import annotations

from dataclasses import dataclass

from plant_emulator.profiles import ThrottleParameters

TARGET_MARGIN_RAD = 0.03
"""Targets are kept 0.03 rad (1.7 deg) off the stops, as production ECUs keep clear of them."""


@dataclass(frozen=True)
class EcuCalibration:
    limp_home_angle_rad: float
    """Target held without a valid setpoint, and where the spring parks the plate."""
    target_min_rad: float
    target_max_rad: float
    duty_limit_pct: float = 90.0
    """H-bridge duty clamp, as rusEFI's +-90 %."""
    tps_disagree_fraction: float = 0.05
    """TPS1/TPS2 plausibility: largest allowed difference, as a fraction of travel."""
    tps_disagree_debounce_s: float = 0.02
    tps_range_margin_fraction: float = 0.05
    """A TPS reading beyond its closed/open counts by more than this share of its span is out of range."""
    jam_fraction: float = 0.10
    jam_time_s: float = 1.0
    """Jam: |target - angle| above 10 % of travel for longer than 1 s (rusEFI; 0 s gives false trips)."""
    max_current_a: float = 10.0
    """Above what the bridge can drive (1.25 x supply / R) the current reading is implausible ..."""
    off_current_a: float = 0.5
    """... and so is any current above this while the bridge is off."""
    current_debounce_s: float = 0.01
    e2e_error_limit: int = 3
    """Consecutive E2E failures of the position frame that latch ``E2EFault``."""

    @classmethod
    def for_throttle(cls, parameters: ThrottleParameters, travel_rad: float) -> EcuCalibration:
        low = TARGET_MARGIN_RAD
        high = travel_rad - TARGET_MARGIN_RAD
        return cls(
            limp_home_angle_rad=min(max(parameters.limp_home_angle_rad, low), high),
            target_min_rad=low,
            target_max_rad=high,
            max_current_a=1.25 * parameters.supply_voltage_v / parameters.resistance_ohm,
        )

    def clamp_target(self, target_rad: float) -> float:
        return min(max(target_rad, self.target_min_rad), self.target_max_rad)
