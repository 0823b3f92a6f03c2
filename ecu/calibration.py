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

    @classmethod
    def for_throttle(cls, parameters: ThrottleParameters, travel_rad: float) -> EcuCalibration:
        low = TARGET_MARGIN_RAD
        high = travel_rad - TARGET_MARGIN_RAD
        return cls(
            limp_home_angle_rad=min(max(parameters.limp_home_angle_rad, low), high),
            target_min_rad=low,
            target_max_rad=high,
        )

    def clamp_target(self, target_rad: float) -> float:
        return min(max(target_rad, self.target_min_rad), self.target_max_rad)
