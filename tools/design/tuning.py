"""From a throttle's data sheet to the ECU's calibration values: the one bridge plant -> ECU.

``throttle_model`` copies a plant profile's published parameters into the ECU's own model of its
throttle (``ecu.model.throttle``), as a calibration engineer types in a data sheet; from then on
the ECU's side is derived from that model only. The rules here (safety thresholds, the PID's
pole placement, the FFTC's settings) are design choices, each with its reason.
"""

from __future__ import annotations

from etv_hil.dbc import travel_rad
from etv_hil.ecu.calibration import FftcSettings, PidCalibration, SafetyCalibration
from etv_hil.ecu.model.throttle import ThrottleModel
from etv_hil.plant_emulator.profiles import ThrottleParameters

TARGET_MARGIN_RAD = 0.03
"""Targets are kept 0.03 rad (1.7 deg) off the stops, as production ECUs keep clear of them."""
DUTY_LIMIT_PCT = 90.0
"""rusEFI's +-90 % duty clamp."""


def throttle_model(parameters: ThrottleParameters) -> ThrottleModel:
    """The ECU's model of a throttle from its published data (the nominal part)."""
    p = parameters
    return ThrottleModel(
        inertia_kg_m2=p.inertia_kg_m2,
        viscous_damping_nm_s_per_rad=p.viscous_damping_nm_s_per_rad,
        torque_constant_nm_per_a=p.torque_constant_nm_per_a,
        back_emf_v_s_per_rad=p.back_emf_v_s_per_rad,
        resistance_ohm=p.resistance_ohm,
        inductance_h=p.inductance_h,
        spring_rate_nm_per_rad=p.spring_rate_nm_per_rad,
        limp_home_preload_nm=p.limp_home_preload_nm,
        coulomb_friction_nm=p.coulomb_friction_nm,
        limp_home_angle_rad=p.limp_home_angle_rad,
        min_angle_rad=p.min_angle_rad,
        max_angle_rad=p.max_angle_rad,
        supply_voltage_v=p.supply_voltage_v,
        friction_smoothing_s_per_rad=p.friction_smoothing_s_per_rad,
        spring_smoothing_per_rad=p.spring_smoothing_per_rad,
    )


def safety_calibration(model: ThrottleModel) -> SafetyCalibration:
    """Target clamp inside the DBC's travel, and rusEFI's / OEM practice for the checks."""
    low = TARGET_MARGIN_RAD
    high = travel_rad() - TARGET_MARGIN_RAD
    return SafetyCalibration(
        limp_home_angle_rad=min(max(model.limp_home_angle_rad, low), high),
        target_min_rad=low,
        target_max_rad=high,
        duty_limit_pct=DUTY_LIMIT_PCT,
        tps_disagree_fraction=0.05,
        tps_disagree_debounce_s=0.02,
        tps_range_margin_fraction=0.05,
        jam_fraction=0.10,
        jam_time_s=1.0,
        max_current_a=1.25 * model.supply_voltage_v / model.resistance_ohm,
        off_current_a=0.5,
        current_debounce_s=0.01,
        e2e_error_limit=3,
    )


def pid_calibration(
    model: ThrottleModel, duty_limit_pct: float, bandwidth_rad_s: float = 120.0, damping_ratio: float = 1.0
) -> PidCalibration:
    """Pole placement on the linear part of eq. (10): ``J th'' = -(B + Kt Kv / R) th' - Ks th + Kt/R u``.

    The PD part places the closed-loop poles at ``bandwidth_rad_s`` with ``damping_ratio``; the
    integral is an eighth of the bandwidth, slow enough not to disturb them, fast enough to take
    out the Coulomb friction in well under a second.
    """
    m = model
    gain = m.input_gain_rad_s2_per_v
    damping = (
        m.viscous_damping_nm_s_per_rad
        + m.torque_constant_nm_per_a * m.back_emf_v_s_per_rad / m.resistance_ohm
    ) / m.inertia_kg_m2
    stiffness = m.spring_rate_nm_per_rad / m.inertia_kg_m2
    kp = max(bandwidth_rad_s**2 - stiffness, 0.0) / gain
    kd = max(2 * damping_ratio * bandwidth_rad_s - damping, 0.0) / gain
    return PidCalibration(
        kp_v_per_rad=kp,
        ki_v_per_rad_s=kp * bandwidth_rad_s / 8,
        kd_v_s_per_rad=kd,
        derivative_filter_s=0.003,
        integrator_limit_v=0.25 * m.supply_voltage_v,
        integral_zone_rad=0.05,
        spring_rate_nm_per_rad=m.spring_rate_nm_per_rad,
        limp_home_preload_nm=m.limp_home_preload_nm,
        limp_home_angle_rad=m.limp_home_angle_rad,
        volts_per_nm=m.resistance_ohm / m.torque_constant_nm_per_a,
        duty_limit_pct=duty_limit_pct,
    )


def fftc_settings(safety: SafetyCalibration) -> FftcSettings:
    """The FFTC's settings beyond its gains; the reasons are in ``FftcSettings``' field notes."""
    return FftcSettings(
        reference_voltage_share=0.9,
        # Half of what the limited reference voltage gives the DV-E5 (121.6 rad/s^2 per volt); the
        # other half is left to the spring, the preload and the model's errors.
        braking_rad_s2=600.0,
        braking_band_rad_s=1.0,
        detect_on_v=0.6,
        detect_on_s=0.002,
        detect_off_v=0.3,
        detect_off_s=0.05,
        residual_filter_s=0.005,
        # The stops lie the target margin beyond the clamp.
        travel_low_rad=safety.target_min_rad - TARGET_MARGIN_RAD,
        travel_high_rad=safety.target_max_rad + TARGET_MARGIN_RAD,
        stop_zone_rad=0.005,
    )
