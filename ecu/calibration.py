"""The ECU's calibration: one versioned file with everything the firmware knows about its throttle.

A production ECU is flashed with a calibration data set for the part it will drive; it never sees
the part itself. This file is that data set, and the only source of every number the ECU uses
about the throttle:

* ``throttle``: the ECU's model of the throttle body (``ecu.model.throttle``), from which the
  T-S model, the fault residual's ``R``, ``L`` and ``Kv`` and the design were derived;
* ``safety``: the limp-home angle, the target clamp, the duty clamp and the thresholds of the
  named safety checks (``ecu.application``);
* ``tolerances``: the spread of healthy parts the fault diagnosis is designed for;
* one section per law section registered in ``LAW_SECTIONS`` (a law's descriptor registers its
  own, ``ecu.laws.registry``), each read and checked by its ``LawSection.load``. Built in:
  ``pid``, the PID baseline's gains, and ``fftc``, the FFTC's settings, its T-S rules at the
  control period and its certified gains, with the Lyapunov matrices that certify them (shared by
  the FFTC, the PDC baseline and the paper's variant).

``etv-hil design`` writes it (the one bridge from a plant profile to an ECU calibration);
``load_calibration`` reads it and refuses a file whose format, hash, model or certificate does not
check: the hash must match the content, the T-S rules must be the T-S model of the file's own
``throttle`` section at its period, and every LMI of the design is rebuilt from the stored numbers
(``ecu.model.lmi``) and must hold, with every vertex loop stable. Calibrations for the physical
plant profiles at 1 ms and 2 ms ship in ``calibration_files/``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from etv_hil.dbc import load_database
from etv_hil.ecu.files import read_input
from etv_hil.ecu.model import lmi
from etv_hil.ecu.model.throttle import ThrottleModel
from etv_hil.ecu.model.ts_model import (
    C_ELECTRICAL,
    C_MECHANICAL,
    TSModel,
    discrete_rules,
    electrical_model,
    linear_model,
    mechanical_rules,
)

FORMAT = "etv-hil/ecu-calibration"
VERSION = 5
SHIPPED_DIR = Path(__file__).with_name("calibration_files")
BOUND_TOLERANCE = 1e-6
"""Non-strict LMIs (ellipsoid, input bound) are active at the optimum; they may read -1e-9 or so."""
MODEL_TOLERANCE = 1e-9


class CalibrationError(ValueError):
    """A calibration the ECU must not run; the message names the file and the failed check."""


def calibration_file_name(profile: str, period_s: float) -> str:
    """How calibrations are named, shipped or designed: ``ecu-<profile>-<period>ms.json``."""
    return f"ecu-{profile}-{period_s * 1e3:g}ms.json"


def shipped_calibration(profile: str, period_s: float) -> Path | None:
    """The calibration shipped for a profile and period, if there is one."""
    path = SHIPPED_DIR / calibration_file_name(profile, period_s)
    return path if path.is_file() else None


@dataclass(frozen=True)
class SafetyCalibration:
    """Targets, clamps and the thresholds of the named safety checks (``ecu.application``)."""

    limp_home_angle_rad: float
    """Target held without a valid setpoint, and where the spring parks the plate."""
    target_min_rad: float
    target_max_rad: float
    duty_limit_pct: float
    """H-bridge duty clamp, as rusEFI's +-90 %."""
    tps_disagree_fraction: float
    """TPS1/TPS2 plausibility: largest allowed difference, as a fraction of travel."""
    tps_disagree_debounce_s: float
    tps_range_margin_fraction: float
    """A TPS reading beyond its closed/open counts by more than this share of its span is out of range."""
    jam_fraction: float
    jam_time_s: float
    """Jam: |target - angle| above this share of travel for longer than this (rusEFI; 0 s gives
    false trips)."""
    max_current_a: float
    """Above what the bridge can drive (1.25 x supply / R) the current reading is implausible ..."""
    off_current_a: float
    """... and so is any current above this while the bridge is off."""
    current_debounce_s: float
    e2e_error_limit: int
    """Consecutive E2E failures of the position frame that latch ``E2EFault``."""

    def clamp_target(self, target_rad: float) -> float:
        return min(max(target_rad, self.target_min_rad), self.target_max_rad)


@dataclass(frozen=True)
class PidCalibration:
    """The PID baseline's gains and feed-forward (``ecu.laws.pid``)."""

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


@dataclass(frozen=True)
class FftcSettings:
    """The FFTC's calibration values beyond its gains (``ecu.laws.fftc``; ecu/DESIGN.md)."""

    braking_share: float
    """Share of the reduced model's deceleration at standstill (at the braking voltage the reference
    model has left, spring and friction included) its braking curve counts on; above 1 it counts on
    part of the back-EMF's help, which grows with the speed."""
    braking_delay_periods: float
    """Dead time the braking curve allows for beyond the current's lag ``L/R``, in control periods."""
    reference_overdrive_v: float
    """How much more than the clamp lets through the reference model may ask for in a slew."""
    velocity_loop: float
    """The reference model's slew follows its braking curve with a velocity loop of gain
    ``velocity_loop / (b Ts)`` (the share of the speed error corrected in one period)."""
    handover_level: float
    """The PDC takes the reference model over inside ``x^T X^-1 x <= level^2``, a level set of its
    certified invariant ellipsoid (invariant too, so the handover cannot chatter)."""
    step_speed_rad_s: float
    """A setpoint that moves faster than this from one frame to the next is a step (no speed
    feed-forward); slower, the target's own motion is followed."""
    prediction_frames: float
    """How many setpoint cycles the target's motion is extrapolated at most without a new frame."""
    hold_deadband_rad: float
    """At rest within this of the target the stiction band is left centred (no friction
    compensation); beyond it the ECU breaks the plate away."""
    rest_speed_rad_s: float
    """Below this estimated speed the plate is taken to be at rest."""
    breakaway_debounce_s: float
    """The plate must stay beyond the deadband this long before the ECU breaks it away."""
    breakaway_ramp_v_s: float
    """Beyond the Coulomb voltage, the break-away voltage grows at this rate while the plate sticks."""
    breakaway_limit: float
    """... up to this multiple of the Coulomb voltage."""
    detect_on_v: float
    """What the fault estimate must exceed beyond the adaptive threshold (the part's tolerances) to
    count: the current sensor's noise in the estimate."""
    detect_on_s: float
    detect_off_v: float
    detect_off_s: float
    identification_time_s: float
    """Time constant of the resistance and motor-constant identification (at unit normalised
    excitation) until each is identified: far slower than a fault's onset, which the detector sees
    in a few ms ..."""
    identification_tracking_time_s: float
    """... and after, while it follows the part's drift (its winding warming)."""
    identification_clean_v: float
    """The identification learns only while the error bound's unidentifiable part (inductance,
    speed error, backlash) is below this."""
    identified_resistance_ohm: float
    """Once identified, the resistance is taken to be known within this ..."""
    identified_motor_constant: float
    """... and the motor constant within this share."""
    crossing_compensation_filter_s: float
    """While the motor may be crossing the gear's backlash, the disturbance compensation follows
    the mechanics' estimate through a low-pass of this time constant, not at once."""
    speed_error_filter_s: float
    """The speed estimate's error in a transient is taken as the inertia's tolerance times the
    speed's change over this (the mechanics observer's time constant)."""
    residual_filter_s: float
    """Low-pass of the one-step current residual of the paper variant's detector: 2 ms let the stop
    impacts through as false detections on the paper's run, 5 ms do not (measured)."""
    effectiveness_settle_s: float
    """After a detection, the fit waits this long for the loop to absorb the fault's onset."""
    effectiveness_window_s: float
    """Memory of the fit that tells a loss of effectiveness from an additive fault."""
    effectiveness_excitation_v: float
    """The command must have varied by this (its standard deviation over the window) before the
    fit may say which kind of fault it is."""
    effectiveness_threshold: float
    """A fitted loss of effectiveness beyond this share is one ..."""
    effectiveness_explained: float
    """... if the fit explains at least this share of the residual's variance (``corr^2``)."""
    travel_low_rad: float
    travel_high_rad: float
    """The stops as the ECU's stop handling knows them."""
    stop_zone_rad: float
    """Within this of a mechanical stop the plate may be pressed against it."""


@dataclass(frozen=True)
class ToleranceCalibration:
    """The spread of healthy parts the fault diagnosis is designed for: a part within these ranges
    must not be reported faulty (ecu/DESIGN.md, "Robust fault diagnosis"). The armature's ranges
    (``R``, ``L``, the motor constant ``Kt = Kv``) and the largest backlash set the detector's
    adaptive threshold and bound the identification; the inertia's sets the allowance for the
    speed estimate's error in a transient. Friction, damping, spring and preload never enter the
    armature's equation (the mechanics' disturbance estimate takes them); their ranges state what
    the design was validated over."""

    resistance_min_ohm: float
    resistance_max_ohm: float
    inductance_min_h: float
    inductance_max_h: float
    motor_constant_min: float
    """Torque constant in N m/A, equal to the back-EMF constant in V s/rad (SI)."""
    motor_constant_max: float
    inertia_min_kg_m2: float
    inertia_max_kg_m2: float
    damping_min_nm_s_per_rad: float
    damping_max_nm_s_per_rad: float
    coulomb_friction_min_nm: float
    coulomb_friction_max_nm: float
    spring_rate_min_nm_per_rad: float
    spring_rate_max_nm_per_rad: float
    preload_min_nm: float
    preload_max_nm: float
    backlash_max_rad: float
    """Total gear backlash referred to the plate."""
    motor_inertia_min_kg_m2: float
    """The least inertia on the motor's side of the backlash (referred to the plate): how fast the
    motor may cross the gap."""


TOLERANCE_RANGES = (
    ("resistance_min_ohm", "resistance_max_ohm", "resistance_ohm"),
    ("inductance_min_h", "inductance_max_h", "inductance_h"),
    ("motor_constant_min", "motor_constant_max", "back_emf_v_s_per_rad"),
    ("inertia_min_kg_m2", "inertia_max_kg_m2", "inertia_kg_m2"),
    ("damping_min_nm_s_per_rad", "damping_max_nm_s_per_rad", "viscous_damping_nm_s_per_rad"),
    ("coulomb_friction_min_nm", "coulomb_friction_max_nm", "coulomb_friction_nm"),
    ("spring_rate_min_nm_per_rad", "spring_rate_max_nm_per_rad", "spring_rate_nm_per_rad"),
    ("preload_min_nm", "preload_max_nm", "limp_home_preload_nm"),
)
"""Each range of ``ToleranceCalibration`` and the ``throttle`` field it must contain."""


def _check_tolerances(tolerances: ToleranceCalibration, throttle: ThrottleModel, source: str) -> None:
    for low_field, high_field, nominal_field in TOLERANCE_RANGES:
        low, high = getattr(tolerances, low_field), getattr(tolerances, high_field)
        nominal = getattr(throttle, nominal_field)
        _require(
            0 <= low <= nominal <= high,
            source,
            f"tolerances.{low_field}, {high_field}: expected 0 <= {low:g} <= the throttle's "
            f"{nominal_field} {nominal:g} <= {high:g}",
        )
    _require(
        tolerances.resistance_min_ohm > 0 and tolerances.inductance_min_h > 0,
        source,
        "tolerances: the resistance and inductance ranges must stay above 0",
    )
    _require(
        0 < tolerances.motor_inertia_min_kg_m2 <= tolerances.inertia_min_kg_m2,
        source,
        "tolerances.motor_inertia_min_kg_m2: expected above 0 and at most inertia_min_kg_m2, got "
        f"{tolerances.motor_inertia_min_kg_m2:g}",
    )
    _require(
        0 <= tolerances.backlash_max_rad < 0.2,
        source,
        f"tolerances.backlash_max_rad: expected 0 to 0.2 rad, got {tolerances.backlash_max_rad:g}",
    )


@dataclass(frozen=True)
class ObserverGains:
    """One observer of the cascade: its rule matrices (checked against the throttle model), input
    matrices and gains."""

    a: list[np.ndarray]
    b: list[np.ndarray]
    gains: list[np.ndarray]


@dataclass(frozen=True)
class FftcCalibration:
    """The FFTC's certified design: T-S rules at the period and the gains of eq. (25), (29), (30)."""

    settings: FftcSettings
    model: TSModel
    a: list[np.ndarray]
    b: list[np.ndarray]
    controller_gains: list[np.ndarray]
    tracking_gains: list[np.ndarray]
    fault_compensation: list[float]
    observer_state_gains: list[np.ndarray]
    observer_fault_gains: list[np.ndarray]
    """The paper's angle-only PI observer (eq. 30): state and fault gains."""
    mechanical: ObserverGains
    electrical: ObserverGains
    """The current-based cascade (ecu/DESIGN.md, "The fault observer")."""
    document: dict
    """The ``fftc`` section as stored, with its Lyapunov matrices (for re-certification)."""


@dataclass(frozen=True)
class EcuCalibration:
    source: str
    designed_for: str
    """The plant profile whose data sheet the design started from (a label; nothing looks it up)."""
    period_s: float
    throttle: ThrottleModel
    safety: SafetyCalibration
    tolerances: ToleranceCalibration
    sha256: str
    supply_voltage_v: float
    sections: Mapping[str, object]
    """Each registered law section (``LAW_SECTIONS``) as its loader returned it, by its key."""

    @property
    def pid(self) -> PidCalibration:
        return self.sections["pid"]  # type: ignore[return-value]

    @property
    def fftc(self) -> FftcCalibration:
        return self.sections["fftc"]  # type: ignore[return-value]


@dataclass(frozen=True)
class SectionContext:
    """What a law section's checks may rely on: the file's sections shared by every law."""

    source: str
    throttle: ThrottleModel
    safety: SafetyCalibration
    tolerances: ToleranceCalibration
    period_s: float


@dataclass(frozen=True)
class LawSection:
    """A law's section of the calibration file: its key, and how it is read and checked.

    ``load`` gets the section as stored (any JSON value: it must refuse what it does not expect,
    with a ``CalibrationError`` naming the file and key, e.g. through ``flat_section``) and returns
    it as the law's dataclass. Laws of one family may share a section (the FFTC, the PDC and the
    paper variant read ``fftc``)."""

    key: str
    load: Callable[[object, SectionContext], object]


LAW_SECTIONS: dict[str, LawSection] = {}
"""The law sections every calibration holds, in file order; ``register_section`` adds one (the
law registry does, for a law's descriptor). The built-in ones are registered below."""
CORE_KEYS = frozenset(
    {"format", "version", "sha256", "generator", "designed_for", "period_s"}
    | {"throttle", "safety", "tolerances"}
)


def register_section(section: LawSection) -> None:
    """Make ``section`` a part of every calibration; the same section again changes nothing."""
    known = LAW_SECTIONS.get(section.key)
    if section.key in CORE_KEYS or (known is not None and known != section):
        raise ValueError(f"calibration section {section.key!r} is taken")
    LAW_SECTIONS[section.key] = section


def unregister_section(key: str) -> None:
    LAW_SECTIONS.pop(key, None)


def top_keys() -> frozenset[str]:
    """Every key a calibration document may hold now."""
    return CORE_KEYS | frozenset(LAW_SECTIONS)


NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
"""``designed_for``: a profile's name, never free text (it is shown in reports and READMEs)."""
CHECK_TIME_MAX_S = 10.0
"""A debounce or jam time above this switches its safety check off in practice."""
PID_GAIN_SCALES = (0.5, 1.0, 1.25)
"""The PID's stability margin: its loop on the calibration's own throttle model must stay stable
with all three gains scaled by each of these (a gain margin of 2 dB up and 6 dB down)."""


def _dbc_range(signal: str) -> tuple[float, float]:
    """The physical range the DBC gives a signal (the one contract between the nodes)."""
    for message in load_database().messages:
        for candidate in message.signals:
            if candidate.name == signal:
                return float(candidate.minimum), float(candidate.maximum)
    raise KeyError(signal)


def _positive(source: str, where: str, value: float, upper: float = math.inf) -> None:
    _require(0 < value <= upper, source, f"{where}: expected above 0 and at most {upper:g}, got {value:g}")


def _check_throttle(throttle: ThrottleModel, source: str) -> None:
    """The physics the model can describe: positive parameters, an ordered travel, a supply the
    DBC can carry."""
    for name in (
        "inertia_kg_m2",
        "torque_constant_nm_per_a",
        "back_emf_v_s_per_rad",
        "resistance_ohm",
        "inductance_h",
        "friction_smoothing_s_per_rad",
        "spring_smoothing_per_rad",
        "limp_home_contact_rad",
    ):
        _positive(source, f"throttle.{name}", getattr(throttle, name))
    for name in (
        "viscous_damping_nm_s_per_rad",
        "spring_rate_nm_per_rad",
        "limp_home_preload_nm",
        "coulomb_friction_nm",
    ):
        value = getattr(throttle, name)
        _require(value >= 0, source, f"throttle.{name}: expected at least 0, got {value:g}")
    _require(
        throttle.min_angle_rad < throttle.max_angle_rad,
        source,
        f"throttle.min_angle_rad: expected below max_angle_rad, got {throttle.min_angle_rad:g} >= "
        f"{throttle.max_angle_rad:g}",
    )
    _positive(source, "throttle.supply_voltage_v", throttle.supply_voltage_v, _dbc_range("SupplyVoltage")[1])


def _check_safety(safety: SafetyCalibration, throttle: ThrottleModel, source: str) -> None:
    """Safety values within the DBC's ranges and the throttle's travel."""
    low, high = _dbc_range("TargetAngle")
    low, high = max(low, throttle.min_angle_rad), min(high, throttle.max_angle_rad)
    _require(
        low <= safety.target_min_rad < safety.target_max_rad <= high,
        source,
        f"safety.target_min_rad, target_max_rad: expected {low:g} <= min < max <= {high:g} (the DBC's "
        f"TargetAngle within the travel), got {safety.target_min_rad:g}, {safety.target_max_rad:g}",
    )
    _require(
        safety.target_min_rad <= safety.limp_home_angle_rad <= safety.target_max_rad,
        source,
        f"safety.limp_home_angle_rad: expected within the target range, got {safety.limp_home_angle_rad:g}",
    )
    _positive(source, "safety.duty_limit_pct", safety.duty_limit_pct, _dbc_range("DutyCycle")[1])
    for name in ("tps_disagree_fraction", "tps_range_margin_fraction", "jam_fraction"):
        value = getattr(safety, name)
        _require(0 < value < 1, source, f"safety.{name}: expected a fraction between 0 and 1, got {value:g}")
    for name in ("tps_disagree_debounce_s", "jam_time_s", "current_debounce_s"):
        _positive(source, f"safety.{name}", getattr(safety, name), CHECK_TIME_MAX_S)
    current_max = _dbc_range("MotorCurrent")[1]
    _require(
        0 < safety.off_current_a < safety.max_current_a <= current_max,
        source,
        f"safety.off_current_a, max_current_a: expected 0 < off < max <= {current_max:g} A (the DBC's "
        f"MotorCurrent), got {safety.off_current_a:g}, {safety.max_current_a:g}",
    )
    _require(
        1 <= safety.e2e_error_limit <= 100,
        source,
        f"safety.e2e_error_limit: expected 1 to 100 frames, got {safety.e2e_error_limit}",
    )


def pid_spectral_radius(
    plant: tuple[np.ndarray, np.ndarray], pid: PidCalibration, period_s: float, scale: float
) -> float:
    """Largest eigenvalue modulus of the PID's loop (``ecu.laws.pid``, its gains scaled by
    ``scale``) on ``plant``, the linear part of the calibration's throttle model at ``period_s``
    (``ts_model.linear_model``): the plate, its speed and the current, with the PID's previous
    angle, filtered speed and integrator. The feed-forward and the clamps are left out."""
    a_d, b_d = plant
    weight = period_s / (pid.derivative_filter_s + period_s)
    # states: angle, speed, current, previous angle, filtered speed, integrator (target 0)
    speed = np.array([weight / period_s, 0, 0, -weight / period_s, 1 - weight, 0])
    integral = np.array([-scale * pid.ki_v_per_rad_s * period_s, 0, 0, 0, 0, 1])
    voltage = -scale * pid.kp_v_per_rad * np.eye(6)[0] - scale * pid.kd_v_s_per_rad * speed + integral
    loop = np.zeros((6, 6))
    loop[:3, :3] = a_d
    loop[:3, :] += b_d @ voltage[None, :]
    loop[3, 0] = 1.0
    loop[4, :], loop[5, :] = speed, integral
    return float(max(abs(np.linalg.eigvals(loop))))


def _check_pid(
    pid: PidCalibration, safety: SafetyCalibration, throttle: ThrottleModel, period_s: float, source: str
) -> None:
    _positive(source, "pid.duty_limit_pct", pid.duty_limit_pct, safety.duty_limit_pct)
    _positive(source, "pid.kp_v_per_rad", pid.kp_v_per_rad)
    _positive(source, "pid.derivative_filter_s", pid.derivative_filter_s, 1.0)
    _positive(source, "pid.volts_per_nm", pid.volts_per_nm)
    for name in ("ki_v_per_rad_s", "kd_v_s_per_rad", "integral_zone_rad", "spring_rate_nm_per_rad"):
        value = getattr(pid, name)
        _require(value >= 0, source, f"pid.{name}: expected at least 0, got {value:g}")
    _require(
        pid.limp_home_preload_nm >= 0 and 0 <= pid.integrator_limit_v <= throttle.supply_voltage_v,
        source,
        "pid.limp_home_preload_nm, integrator_limit_v: expected at least 0 (the limit at most the supply)",
    )
    # one model for every scale: its discretisation (a matrix exponential) depends on neither gain
    plant = linear_model(throttle, period_s)
    for scale in PID_GAIN_SCALES:
        radius = pid_spectral_radius(plant, pid, period_s, scale)
        _require(
            radius < 1,
            source,
            f"pid: the gains do not keep the throttle model stable with a margin (gains x{scale:g}: "
            f"spectral radius {radius:.4f} >= 1)",
        )


def _check_settings(settings: FftcSettings, throttle: ThrottleModel, source: str) -> None:
    for field in dataclasses.fields(FftcSettings):
        if field.name not in ("travel_low_rad", "travel_high_rad"):
            _positive(source, f"fftc.settings.{field.name}", getattr(settings, field.name))
    for name in ("velocity_loop", "handover_level", "effectiveness_explained", "effectiveness_threshold"):
        _positive(source, f"fftc.settings.{name}", getattr(settings, name), 1.0)
    margin = 1e-6
    _require(
        throttle.min_angle_rad - margin <= settings.travel_low_rad < settings.travel_high_rad
        and settings.travel_high_rad <= throttle.max_angle_rad + margin,
        source,
        f"fftc.settings.travel_low_rad, travel_high_rad: expected an ordered range within the "
        f"throttle's travel, got {settings.travel_low_rad:g}, {settings.travel_high_rad:g}",
    )


def _check_text(document: dict, source: str) -> str:
    """The text fields: a name from a fixed alphabet and a generator string, no other text."""
    for key in sorted(set(document) - top_keys()):
        raise CalibrationError(f"{source}: {key}: unknown key")
    designed_for = document.get("designed_for")
    _require(
        isinstance(designed_for, str) and NAME.fullmatch(designed_for) is not None,
        source,
        "designed_for: expected a profile name (letters, digits, '._-', at most 64), "
        f"got {designed_for!r:.80}",
    )
    generator = document.get("generator", "")
    _require(
        isinstance(generator, str) and len(generator) <= 200 and generator.isprintable(),
        source,
        f"generator: expected a short line of text, got {generator!r:.80}",
    )
    assert isinstance(designed_for, str)
    return designed_for


def content_hash(document: dict) -> str:
    """SHA-256 of the canonical JSON of everything but the hash itself."""
    content = {key: value for key, value in document.items() if key != "sha256"}
    return hashlib.sha256(json.dumps(content, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _numeric(value: object) -> bool:
    """Only numbers in nested lists (no strings numpy would convert, no booleans)."""
    pending = [value]
    while pending:
        item = pending.pop()
        if isinstance(item, list):
            pending.extend(item)
        elif isinstance(item, bool) or not isinstance(item, int | float) or not abs(item) < 1e300:
            return False
    return True


def _number(value: object) -> float:
    if not _numeric(value) or isinstance(value, list):
        raise ValueError(f"expected a finite number, got {value!r:.40}")
    return float(value)  # type: ignore[arg-type]


def _arrays(values: list) -> list[np.ndarray]:
    if not isinstance(values, list) or not _numeric(values):
        raise ValueError("expected lists of finite numbers")
    return [np.asarray(v, dtype=float) for v in values]


def _require(condition: bool, source: str, message: str) -> None:
    if not condition:
        raise CalibrationError(f"{source}: {message}")


Section = TypeVar("Section")


def flat_section(cls: type[Section], document: object, name: str, source: str) -> Section:
    """A flat section of numbers as its dataclass: every field present, finite, nothing unknown."""
    _require(isinstance(document, dict), source, f"{name}: expected a table")
    assert isinstance(document, dict)
    fields = {field.name: field.type for field in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in sorted(set(document) - set(fields)):
        raise CalibrationError(f"{source}: {name}.{key}: unknown key")
    values: dict[str, Any] = {}
    for key, kind in fields.items():
        _require(key in document, source, f"{name}.{key}: missing")
        value = document[key]
        number = isinstance(value, int | float) and not isinstance(value, bool)
        # abs() < 1e300 also refuses NaN, infinities and integers beyond a float's range
        _require(
            number and abs(value) < 1e300,
            source,
            f"{name}.{key}: expected a finite number, got {value!r:.40}",
        )
        if kind == "int":
            _require(float(value).is_integer(), source, f"{name}.{key}: expected an integer, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        values[key] = value
    return cls(**values)


def section_document(section: object) -> dict[str, object]:
    """The inverse of ``flat_section``: a calibration dataclass as the file stores it."""
    return dataclasses.asdict(section)  # type: ignore[call-overload]


def verify(document: dict, source: str) -> EcuCalibration:
    """Check a calibration document completely; return it as numbers."""
    _require(isinstance(document, dict), source, "not a calibration document")
    _require(
        document.get("format") == FORMAT, source, f"not an {FORMAT} file (format={document.get('format')!r})"
    )
    _require(
        document.get("version") == VERSION, source, f"version {document.get('version')!r}, expected {VERSION}"
    )
    _require(
        document.get("sha256") == content_hash(document), source, "content hash does not match (file changed)"
    )
    designed_for = _check_text(document, source)
    throttle = flat_section(ThrottleModel, document.get("throttle"), "throttle", source)
    _check_throttle(throttle, source)
    safety = flat_section(SafetyCalibration, document.get("safety"), "safety", source)
    _check_safety(safety, throttle, source)
    tolerances = flat_section(ToleranceCalibration, document.get("tolerances"), "tolerances", source)
    _check_tolerances(tolerances, throttle, source)
    period = document.get("period_s")
    _require(
        isinstance(period, int | float) and not isinstance(period, bool) and 1e-5 <= period < 1,
        source,
        f"period_s: expected a period in seconds, got {period!r}",
    )
    context = SectionContext(source, throttle, safety, tolerances, float(period))  # type: ignore[arg-type]
    sections = {key: section.load(document.get(key), context) for key, section in LAW_SECTIONS.items()}
    return EcuCalibration(
        source=source,
        designed_for=designed_for,
        period_s=float(period),  # type: ignore[arg-type]
        throttle=throttle,
        safety=safety,
        tolerances=tolerances,
        sha256=str(document["sha256"]),
        supply_voltage_v=throttle.supply_voltage_v,
        sections=sections,
    )


def _pid_section(document: object, context: SectionContext) -> PidCalibration:
    pid = flat_section(PidCalibration, document, "pid", context.source)
    _check_pid(pid, context.safety, context.throttle, context.period_s, context.source)
    return pid


def _fftc_section(document: object, context: SectionContext) -> FftcCalibration:
    return _fftc(document, context.throttle, context.period_s, context.source)


register_section(LawSection("pid", _pid_section))
register_section(LawSection("fftc", _fftc_section))


def _fftc(section: object, throttle: ThrottleModel, period: float, source: str) -> FftcCalibration:
    _require(isinstance(section, dict), source, "fftc: expected a table")
    assert isinstance(section, dict)
    settings = flat_section(FftcSettings, section.get("settings"), "fftc.settings", source)
    _check_settings(settings, throttle, source)
    try:
        model = TSModel.from_parameters(throttle, _number(section["model"]["speed_limit_rad_s"]))
        rules = section["rules"]
        a, b = _arrays(rules["A"]), _arrays(rules["B"])
        f_gains, g_gains = _arrays(section["controller"]["F"]), _arrays(section["tracking"]["G"])
        k_gains, l_gains = _arrays(section["observer"]["K"]), _arrays(section["observer"]["L"])
        compensation = [float(s) for s in _arrays(section["fault_compensation"]["S"])]
        schedules = {name: section[name]["schedule"] for name in ("controller", "tracking")}
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{source}: fftc: missing or malformed entry {exc}") from None
    for name, schedule in schedules.items():
        allowed = f"expected one of {lmi.SCHEDULES}"
        _require(schedule in lmi.SCHEDULES, source, f"fftc.{name}.schedule: {schedule!r}, {allowed}")
    # The reference model's PDC runs on the model itself: its memberships match by construction.
    _require(schedules["controller"] == "rules", source, "fftc.controller.schedule: expected 'rules'")

    # the rules alone: the blend's error bound (DiscreteTSModel) is the design's, not checked here
    expected = discrete_rules(model, period)
    _require(len(a) == len(expected) == len(b), source, "fftc.rules: expected one A and B per T-S rule")
    for index, (ai, bi) in enumerate(zip(a, b, strict=True)):
        _require(
            np.allclose(ai, expected[index][:, :2], rtol=MODEL_TOLERANCE, atol=0)
            and np.allclose(bi, expected[index][:, 2:], rtol=MODEL_TOLERANCE, atol=0),
            source,
            f"fftc.rules: rule {index + 1} is not the T-S model of this file's throttle at {period} s",
        )

    mechanical = _observer_section(
        section, "mechanical_observer", mechanical_rules(model, throttle, period), source
    )
    electrical_a, electrical_b = electrical_model(throttle, period)
    electrical = _observer_section(section, "electrical_observer", ([electrical_a], [electrical_b]), source)
    try:
        supply = throttle.supply_voltage_v
        checks = certificate_checks(
            a, b, f_gains, g_gains, k_gains, l_gains, mechanical, electrical, section, supply
        )
    except (KeyError, TypeError, ValueError, IndexError, np.linalg.LinAlgError) as exc:
        # a gain or Lyapunov matrix of the wrong shape or kind cannot certify anything
        raise CalibrationError(f"{source}: fftc: a gain or certificate entry is malformed ({exc})") from None
    for name in ("controller", "tracking", "observer", "mechanical", "electrical"):
        smallest = checks[f"{name}_min_eigenvalue"]
        _require(smallest > 0, source, f"fftc.{name} certificate fails: min eigenvalue {smallest:.3g} <= 0")
        _require(
            checks[f"{name}_max_spectral_radius"] < 1, source, f"fftc.{name} has an unstable vertex loop"
        )
    for name in ("controller", "tracking"):
        bound = checks[f"{name}_min_bound_eigenvalue"]
        _require(
            bound >= -BOUND_TOLERANCE, source, f"fftc.{name} input bound fails: min eigenvalue {bound:.3g}"
        )
    return FftcCalibration(
        settings=settings,
        model=model,
        a=a,
        b=b,
        controller_gains=f_gains,
        tracking_gains=g_gains,
        fault_compensation=compensation,
        observer_state_gains=k_gains,
        observer_fault_gains=l_gains,
        mechanical=mechanical,
        electrical=electrical,
        document=section,
    )


def _observer_section(
    section: dict, name: str, expected: tuple[list[np.ndarray], list[np.ndarray]], source: str
) -> ObserverGains:
    """An observer of the cascade: its rules must be those of the file's throttle at its period."""
    try:
        part = section[name]
        a, b, gains = _arrays(part["A"]), _arrays(part["B"]), _arrays(part["L"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{source}: fftc.{name}: missing or malformed entry {exc}") from None
    expected_a, expected_b = expected
    _require(
        len(a) == len(expected_a) == len(b) == len(gains),
        source,
        f"fftc.{name}: expected one rule set per rule",
    )
    for index, (ai, bi, ea, eb) in enumerate(zip(a, b, expected_a, expected_b, strict=True)):
        _require(
            ai.shape == ea.shape
            and bi.shape == eb.shape
            and np.allclose(ai, ea, rtol=MODEL_TOLERANCE, atol=1e-12)
            and np.allclose(bi, eb, rtol=MODEL_TOLERANCE, atol=1e-12),
            source,
            f"fftc.{name}: rule {index + 1} is not the model of this file's throttle",
        )
    return ObserverGains(a, b, gains)


def certificate_checks(
    a: list[np.ndarray],
    b: list[np.ndarray],
    controller_gains: list[np.ndarray],
    tracking_gains: list[np.ndarray],
    observer_state_gains: list[np.ndarray],
    observer_fault_gains: list[np.ndarray],
    mechanical: ObserverGains,
    electrical: ObserverGains,
    section: dict,
    supply_voltage_v: float,
) -> dict[str, float]:
    """The design's LMIs rebuilt from these numbers and the ``fftc`` section's Lyapunov matrices:
    the smallest eigenvalue of each loop's LMIs (> 0 certifies), of its bounds, and its largest
    vertex spectral radius. Used on load and to re-certify quantised gains."""
    result: dict[str, float] = {}
    for name, gains in (("controller", controller_gains), ("tracking", tracking_gains)):
        part = section[name]
        certificate = lmi.state_feedback_certificate(
            a,
            b,
            gains,
            _arrays([part["X"]])[0],
            _number(part["radius"]),
            False,
            supply_voltage_v,
            _arrays(part["region_points"]),
            part["schedule"],
        )
        result[f"{name}_min_eigenvalue"] = certificate.min_eigenvalue
        result[f"{name}_min_bound_eigenvalue"] = certificate.min_bound_eigenvalue
        result[f"{name}_max_spectral_radius"] = max(certificate.vertex_spectral_radii)
    observer = section["observer"]
    gains = [
        np.vstack([k, fault]) for k, fault in zip(observer_state_gains, observer_fault_gains, strict=True)
    ]
    rules = [lmi.augmented(ai, bi) for ai, bi in zip(a, b, strict=True)]
    observers = [
        ("observer", rules, lmi.C_AUGMENTED, gains, observer),
        ("mechanical", mechanical.a, C_MECHANICAL, mechanical.gains, section["mechanical_observer"]),
        ("electrical", electrical.a, C_ELECTRICAL, electrical.gains, section["electrical_observer"]),
    ]
    for name, rule_matrices, c, observer_gains, part in observers:
        observed = lmi.observer_certificate(
            rule_matrices,
            c,
            observer_gains,
            _arrays([part["P"]])[0],
            _number(part["center"]),
            _number(part["radius"]),
        )
        result[f"{name}_min_eigenvalue"] = observed.min_eigenvalue
        result[f"{name}_max_spectral_radius"] = max(observed.vertex_spectral_radii)
    return result


CALIBRATION_LIMIT_BYTES = 1 << 20
"""A calibration is ~12 kB; anything beyond a megabyte is not one."""
DEPTH_LIMIT = 8
"""The deepest nesting of a calibration (``fftc.controller.region_points`` rows)."""


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number a calibration may hold")


def _depth(value: object) -> int:
    """Nesting depth, iteratively (a 100k-deep file must not exhaust the stack here either)."""
    deepest, pending = 0, [(value, 1)]
    while pending:
        item, depth = pending.pop()
        deepest = max(deepest, depth)
        if depth > DEPTH_LIMIT:
            break
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else ()
        pending.extend((child, depth + 1) for child in children)
    return deepest


def load_calibration(path: str | Path) -> EcuCalibration:
    path = Path(path)
    try:
        raw = read_input(path, CALIBRATION_LIMIT_BYTES)
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read calibration: {exc.strerror or exc}") from None
    try:
        document = json.loads(raw, parse_constant=_reject_constant)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not valid JSON: {exc}") from None
    except RecursionError:
        raise CalibrationError(f"{path}: not a calibration: nested too deeply") from None
    except ValueError as exc:  # NaN, Infinity, an integer of more digits than Python converts
        raise CalibrationError(f"{path}: not a calibration: {exc}") from None
    if _depth(document) > DEPTH_LIMIT:
        raise CalibrationError(f"{path}: not a calibration: nested deeper than {DEPTH_LIMIT}")
    if not isinstance(document, dict):
        raise CalibrationError(f"{path}: not a calibration document")
    return verify(document, str(path))
