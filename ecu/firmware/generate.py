"""C sources of the fixed-point control task, from the constants of the Python fixed-point law.

The algorithm is C written once (``c/etv_fftc.c``, mirroring ``ecu.laws.fftc_fixed`` function by
function); what depends on the calibration is generated here from a ``FixedPointFftcController``
built on it, so the C and the Python run on the very same integers: the Q formats
(``etv_fftc_config.h``) and every constant with its format (``etv_fftc_calibration.c``). The
variants (FFTC, PDC, the paper's observer) share the table and are chosen at reset.

``STATE_FIELDS`` names the state both sides expose, in one order, for the back-to-back test.
"""

from __future__ import annotations

import hashlib
import inspect
import re
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from etv_hil.dbc import position_sensor_characteristics
from etv_hil.ecu.calibration import CalibrationError, EcuCalibration
from etv_hil.ecu.files import write_output
from etv_hil.ecu.laws import fftc_fixed
from etv_hil.ecu.laws.fftc import (
    FAULT_KINDS,  # the C's etv_fault_kind, in this order
    FFTC_VARIANTS,
)
from etv_hil.ecu.laws.fftc_fixed import FixedPointFftcController
from etv_hil.ecu.laws.fixed_point import INT32_MAX, INT32_MIN, Coefficient, mac

TEMPLATE_FILES = ("etv_fftc.h", "etv_fftc.c")
HOST_FILE = "etv_fftc_host.c"
HARNESS_FILE = "etv_fftc_harness.c"
"""A standalone runner of vectors from a file (the sanitizer test); not part of the library."""
FIRMWARE_FILES = (*TEMPLATE_FILES, "etv_fftc_config.h", "etv_fftc_calibration.c")
"""What goes into an MCU build; ``etv_fftc_host.c`` adds the batch entry of the tests and the HIL."""

Law = FixedPointFftcController

# (C field, the Python law's value, what it is): the calibration table.
TABLE: tuple[tuple[str, Callable[[Law], object], str], ...] = (
    ("tps_closed_counts", lambda law: [closed for closed, _ in law._tps], "TPS1/2 counts when closed"),
    ("tps_rad_per_count_half", lambda law: [k for _, k in law._tps], "0.5 / counts_per_rad of TPS1/2"),
    ("target_lsb_rad", lambda law: law._target_lsb, "the DBC's TargetAngle step"),
    ("supply_lsb_v", lambda law: law._supply_lsb, "the DBC's SupplyVoltage step"),
    ("current_lsb_a", lambda law: law._current_lsb, "the DBC's MotorCurrent step"),
    ("duty_limit", lambda law: law._duty_limit, "the duty clamp, a fraction of the supply"),
    ("duty_steps_per_unit", lambda law: round(100 / fftc_fixed.DUTY_LSB_PCT), "raw duty of 100 %"),
    ("theta0_rad", lambda law: law.theta0, "the model's rest angle, Q(ETV_Z)"),
    ("target_min_rad", lambda law: law.target_min, "Q(ETV_Z), relative to theta0"),
    ("target_max_rad", lambda law: law.target_max, "Q(ETV_Z), relative to theta0"),
    ("travel_low_rad", lambda law: law.low, "Q(ETV_Z), relative to theta0"),
    ("travel_high_rad", lambda law: law.high, "Q(ETV_Z), relative to theta0"),
    ("stop_zone_rad", lambda law: law.stop_zone, "Q(ETV_Z)"),
    ("detect_on_v", lambda law: law.detector.on, "Q(ETV_V)"),
    ("detect_off_v", lambda law: law.detector.off, "Q(ETV_V)"),
    ("detect_on_periods", lambda law: law.detector.on_steps, "periods"),
    ("detect_off_periods", lambda law: law.detector.off_steps, "periods"),
    ("current_now", lambda law: law._current_now, "R / (1 - a) per current count"),
    ("current_before", lambda law: law._current_before, "-R a / (1 - a) per current count"),
    ("back_emf_v_s_per_rad", lambda law: law._back_emf, "Kv"),
    ("speed_share", lambda law: law._speed_share, "where in the period the back-EMF speed is taken"),
    ("residual_weight", lambda law: law._residual_weight, "the residual's low-pass weight"),
    ("conductance_s", lambda law: law._conductance, "1 / R"),
    ("current_average", lambda law: law._current_average, "(1 - a) L / (R Ts)"),
    ("coulomb_v", lambda law: law.friction.coulomb, "Coulomb friction as a voltage, Q(ETV_V)"),
    ("input_gain", lambda law: law._input_gain, "the model's input gain"),
    ("inverse_gain", lambda law: law._inverse_gain, "1 / input gain"),
    ("braking_share", lambda law: law._braking_share, "share of the braking voltage the slew plans with"),
    ("delay_s", lambda law: law._delay, "L / R + the braking delay"),
    ("velocity_gain", lambda law: law._velocity_gain, "the slew's velocity loop"),
    ("friction_rad_s2", lambda law: law._friction, "the model's friction, Q(ETV_ACC)"),
    ("overdrive_v", lambda law: law._overdrive, "Q(ETV_V)"),
    ("x_inverse", lambda law: law._x_inverse, "X^-1 of the handover ellipsoid: [0][0], [0][1], [1][1]"),
    ("handover_level", lambda law: law._handover, "Q(ETV_MU)"),
    ("hold_deadband_rad", lambda law: law.friction.deadband, "Q(ETV_Z)"),
    ("rest_speed_rad_s", lambda law: law.friction.rest_speed, "Q(ETV_W)"),
    ("breakaway_ramp_v", lambda law: law.friction.ramp, "per period, Q(ETV_V)"),
    ("push_limit_v", lambda law: law.friction.push_limit, "Q(ETV_V)"),
    ("breakaway_debounce_periods", lambda law: law.friction.debounce, "periods"),
    ("fit_settle_periods", lambda law: law.faults.settle, "periods"),
    ("excitation_v2", lambda law: law.faults.excitation, "Q(ETV_M2)"),
    ("effectiveness_threshold", lambda law: law.faults.threshold, "Q(ETV_MU)"),
    ("min_effectiveness", lambda law: law.faults.min_effectiveness, "Q(ETV_MU)"),
    ("explained_share", lambda law: law.faults.explained, "corr^2 that makes a loss of effectiveness"),
    ("unexplained_share", lambda law: law.faults.unexplained, "corr^2 below which the fault is additive"),
    ("fit_weight", lambda law: law.fit.weight, "Ts / window of the running means"),
    ("per_period_hz", lambda law: law.numbers.per_period, "1 / Ts"),
    ("period_s", lambda law: law.numbers.period, "Ts"),
    ("step_speed_rad_s", lambda law: law.target.step_speed, "a faster target is a step, Q(ETV_W)"),
    ("prediction_periods", lambda law: law.target.max_steps, "periods the target is extrapolated"),
    ("contact_width_rad", lambda law: law._contact_width, "Q(ETV_Z)"),
    ("contact_half_width_rad", lambda law: law._contact_half_width, "Q(ETV_Z)"),
    ("small_travel_rad", lambda law: law._small_travel, "Q(ETV_Z)"),
    ("contact_curvature", lambda law: law._contact_curvature, "1 / (2 w)"),
    ("preload_v", lambda law: law._preload_v, "the preload as a voltage"),
    ("upper_weight_angle", lambda law: law.upper_weight_angle, "partition of eq. 17, |z1| to mu"),
    ("upper_weight_speed", lambda law: law.upper_weight_speed, "partition of eq. 18, |z2| to mu"),
    ("holding_voltage", lambda law: law.holding_voltage, "voltage that holds the plate at z"),
    ("smoothed_preload", lambda law: law.smoothed_preload, "the T-S model's smooth preload share"),
    ("motion_voltage", lambda law: law.motion_voltage, "voltage to move at a speed"),
    ("a", lambda law: law.a, "Ad_i of the reduced model (eq. 25)"),
    ("b", lambda law: law.b, "Bd_i"),
    ("f", lambda law: law.f, "controller gains F_i"),
    ("g", lambda law: law.g, "tracking gains G_i"),
    ("k", lambda law: law.k, "the paper observer's state gains (eq. 30)"),
    ("l", lambda law: law.l, "the paper observer's fault gain (eq. 30)"),
    ("ma", lambda law: law.ma, "cascade observer: mechanical A_i"),
    ("mb", lambda law: law.mb, "mechanical B_i"),
    ("ml", lambda law: law.ml, "mechanical gains"),
    ("ea", lambda law: law.ea, "electrical A"),
    ("eb", lambda law: law.eb, "electrical B"),
    ("el", lambda law: law.el, "electrical gains"),
    ("inductive_ohm", lambda law: law._inductive, "kappa of the error bound"),
    ("resistance_tolerance_ohm", lambda law: law._resistance_tolerance, "|R' - R| before identification"),
    ("identified_resistance_ohm", lambda law: law._identified_resistance, "... and after"),
    ("constant_tolerance", lambda law: law._constant_tolerance, "|Kv' - Kv| before identification"),
    ("identified_constant", lambda law: law._identified_constant, "... and after"),
    ("constant_max", lambda law: law._constant_max, "the largest motor constant"),
    ("inertia_share", lambda law: law._inertia_share, "the inertia's largest relative error"),
    ("speed_weight", lambda law: law._speed_weight, "the slow speed's low-pass weight"),
    ("backlash_rad", lambda law: law.backlash.backlash, "Q(ETV_Z)"),
    ("backlash_acceleration", lambda law: law.backlash.acceleration_gain, "Kt_max / J_motor_min"),
    (
        "crossing_weight",
        lambda law: law.friction.crossing_weight,
        "the compensation's low-pass while crossing",
    ),
    ("backlash_travel_rad", lambda law: law.backlash.travel_limit, "the crossing is over beyond, Q(ETV_Z)"),
    ("reversal_current_a", lambda law: law.backlash.reversal_current, "Q(ETV_I)"),
    ("clean_v", lambda law: law._clean, "Q(ETV_V)"),
    ("identification_step", lambda law: law.identification.step, "Ts / identification time"),
    ("tracking_share", lambda law: law.identification.tracking_share, "tracking step / step"),
    ("offset_share", lambda law: law.identification.offset_share, "the offset's regressor squared"),
    ("offset_weight_squared", lambda law: law.identification.weight_squared, "Q(ETV_M2)"),
    ("resistance_error_min", lambda law: law.identification.resistance_range[0], "Q(ETV_R)"),
    ("resistance_error_max", lambda law: law.identification.resistance_range[1], "Q(ETV_R)"),
    ("constant_error_min", lambda law: law.identification.constant_range[0], "Q(ETV_MU)"),
    ("constant_error_max", lambda law: law.identification.constant_range[1], "Q(ETV_MU)"),
    ("offset_limit_v", lambda law: law.identification.offset_limit, "Q(ETV_V)"),
    ("current_amount", lambda law: law.identification.current_amount, "Q(ETV_X)"),
    ("speed_amount", lambda law: law.identification.speed_amount, "Q(ETV_X)"),
)


def _previous(law: Law, index: int) -> int:
    return law._previous[index] if law._previous is not None else 0


# (C expression on the state, the Python law's value): the state, in the order both expose it.
STATE_FIELDS: tuple[tuple[str, Callable[[Law], int]], ...] = (
    ("compensate", lambda law: int(law.compensate_faults)),
    ("paper_observer", lambda law: int(law.observer == "paper")),
    ("reference[0]", lambda law: law.reference[0]),
    ("reference[1]", lambda law: law.reference[1]),
    ("estimate[0]", lambda law: law.estimate[0]),
    ("estimate[1]", lambda law: law.estimate[1]),
    ("fault", lambda law: law.fault),
    ("additive", lambda law: law.additive),
    ("disturbance", lambda law: law.disturbance),
    ("current", lambda law: law.current),
    ("compensation", lambda law: law.friction.compensation),
    ("effectiveness", lambda law: law.effectiveness),
    ("fault_kind", lambda law: FAULT_KINDS.index(law.fault_kind)),
    ("residual", lambda law: law.residual),
    ("detected", lambda law: int(law.detector.detected)),
    ("detector_count", lambda law: law.detector._count),
    ("stuck_periods", lambda law: law.friction.stuck_periods),
    ("breaking_away", lambda law: int(law.friction.breaking_away)),
    ("since_detection", lambda law: law.faults.since_detection),
    ("has_previous", lambda law: int(law._previous is not None)),
    ("previous_current", lambda law: _previous(law, 0)),
    ("previous_voltage", lambda law: _previous(law, 1)),
    ("previous_speed", lambda law: _previous(law, 2)),
    ("has_setpoint", lambda law: int(law.target.setpoint is not None)),
    ("setpoint", lambda law: law.target.setpoint or 0),
    ("target_speed", lambda law: law.target.speed),
    ("target_acceleration", lambda law: law.target.acceleration),
    ("since_frame", lambda law: law.target.since),
    ("last_rate", lambda law: law.target.last_rate),
    ("fit_started", lambda law: int(law.fit.started)),
    ("mean_u", lambda law: law.fit.mean_u),
    ("mean_f", lambda law: law.fit.mean_f),
    ("mean_uu", lambda law: law.fit.mean_uu),
    ("mean_uf", lambda law: law.fit.mean_uf),
    ("mean_ff", lambda law: law.fit.mean_ff),
    ("threshold_v", lambda law: law.threshold_v),
    ("steady_threshold_v", lambda law: law.steady_threshold_v),
    ("steady_current", lambda law: law.steady_threshold.current),
    ("steady_current_estimate", lambda law: law.steady_threshold.current_estimate),
    ("steady_fault", lambda law: law.steady_threshold.fault_estimate),
    ("threshold_current", lambda law: law.threshold.current),
    ("threshold_current_estimate", lambda law: law.threshold.current_estimate),
    ("threshold_fault", lambda law: law.threshold.fault_estimate),
    ("offset", lambda law: law.identification.offset),
    ("resistance_error", lambda law: law.identification.resistance_error),
    ("constant_error", lambda law: law.identification.constant_error),
    ("excitation_current", lambda law: law.identification.excitation_current),
    ("excitation_speed", lambda law: law.identification.excitation_speed),
    ("slow_speed", lambda law: law._slow_speed),
    ("current_sign", lambda law: law.backlash.current_sign),
    ("crossing", lambda law: int(law.backlash.crossing)),
    ("excess_speed", lambda law: law.backlash.excess_speed),
    ("excess_travel", lambda law: law.backlash.excess_travel),
    ("last_current", lambda law: law._last_period[0]),
    ("last_speed", lambda law: law._last_period[1]),
    ("last_speed_error", lambda law: law._last_period[2]),
)
OUTPUT_FIELDS = (
    "duty_raw",
    "estimated_angle_rad",
    "estimated_speed_rad_s",
    "fault_v",
    "additive_v",
    "disturbance_v",
    "residual_v",
    "effectiveness",
    "fault_detected",
    "fault_kind",
    "threshold_v",
    "resistance_error",
    "constant_error",
)
INPUT_FIELDS = (
    "tps1_counts",
    "tps2_counts",
    "current_raw",
    "target_raw",
    "supply_raw",
    "target_fresh",
    "has_applied_duty",
    "applied_duty_raw",
)


class FirmwareRangeError(CalibrationError):
    """The calibration leaves a range the C's 64-bit intermediates were checked for."""


def reference_law(calibration: EcuCalibration, controller: str = "fftc") -> Law:
    """The Python fixed-point law the C is generated from and checked against: ``controller``
    names one of ``FFTC_VARIANTS``, the laws the C implements."""
    variant = FFTC_VARIANTS[controller]
    tps1, tps2 = position_sensor_characteristics()
    return FixedPointFftcController(
        calibration, tps1, tps2, compensate_faults=variant.compensate_faults, observer=variant.observer
    )


def _int(value: int) -> str:
    if not INT32_MIN <= value <= INT32_MAX:
        raise FirmwareRangeError(f"constant {value} does not fit 32 bits")
    # -2147483648 is not a C int literal (2147483648 is a long): write it as a difference
    return "(-2147483647 - 1)" if value == INT32_MIN else str(value)


def _q(c: Coefficient) -> str:
    return f"{{{_int(c.raw)}, {c.frac}}}"


def _array(values: list[str], per_line: int = 8) -> str:
    rows = [", ".join(values[i : i + per_line]) for i in range(0, len(values), per_line)]
    return "{\n    " + ",\n    ".join(rows) + "\n}"


def _value(name: str, value: object, arrays: list[str]) -> str:
    """The initializer of one table field; curves add their arrays to ``arrays``."""
    if isinstance(value, bool):
        raise TypeError(name)
    if isinstance(value, int):
        return _int(value)
    if isinstance(value, Coefficient):
        return _q(value)
    if isinstance(value, fftc_fixed.Curve):
        n = len(value.axis)
        arrays.append(f"static const int32_t {name}_axis[{n}] = {_array([_int(x) for x in value.axis])};")
        arrays.append(f"static const int32_t {name}_values[{n}] = {_array([_int(v) for v in value.values])};")
        widths = [_q(w) for w in value.inverse_widths]
        arrays.append(f"static const etv_q {name}_inverse_widths[{n - 1}] = {_array(widths, 4)};")
        return (
            f"{{{name}_axis, {name}_values, {name}_inverse_widths, {n}, {value.in_frac}, {value.out_frac}}}"
        )
    if isinstance(value, list | tuple) and value and isinstance(value[0], fftc_fixed._RuleEntry):
        return "{" + ", ".join(f"{{{{{', '.join(map(_int, e.raws))}}}, {e.frac}}}" for e in value) + "}"
    if isinstance(value, list | tuple):
        return "{" + ", ".join(_value(name, v, arrays) for v in value) + "}"
    raise TypeError(f"{name}: no C form for {type(value).__name__}")


def _check_ranges(law: Law) -> None:
    """The bounds the C's 64-bit intermediates rely on (etv_fftc.c says where)."""
    span = max(abs(law.target_max - law.low), abs(law.high - law.target_min), abs(law.high - law.low))
    if span >= 1 << 29:
        raise FirmwareRangeError("the travel exceeds 32 rad: the slew's radicand would leave 64 bits")
    if law._friction <= 0 or law._delay.raw <= 0:
        raise FirmwareRangeError("the slew needs a positive friction and delay")
    if len(law.a[0].raws) != 4:
        raise FirmwareRangeError("the C is written for the four rules of eq. 26")


def config_header(law: Law) -> str:
    mac_frac = inspect.signature(mac).parameters["accumulator_frac"].default
    formats = {
        "ETV_Z": (fftc_fixed.Z, "angles (rad)"),
        "ETV_W": (fftc_fixed.W, "speeds (rad/s)"),
        "ETV_ACC": (fftc_fixed.ACC, "accelerations (rad/s^2)"),
        "ETV_V": (fftc_fixed.V, "voltages and faults (V)"),
        "ETV_I": (fftc_fixed.I, "currents (A)"),
        "ETV_MU": (fftc_fixed.MU, "memberships, effectiveness, shares"),
        "ETV_M2": (fftc_fixed.M2, "fit moments (V^2)"),
        "ETV_R": (fftc_fixed.R, "identified resistance error (ohm)"),
        "ETV_X": (fftc_fixed.X, "identification contractions"),
        "ETV_MAC_FRAC": (mac_frac, "the 64-bit accumulator of a multiply-accumulate"),
        "ETV_FFTC_RULES": (len(law.a[0].raws), "fuzzy rules (eq. 26)"),
    }
    lines = [
        "/* Q formats of etv_hil.ecu.laws.fftc_fixed: a signal in Q(n) is the integer value * 2^n. */",
        "/* Generated by etv-hil firmware; do not edit. */",
        "#ifndef ETV_FFTC_CONFIG_H",
        "#define ETV_FFTC_CONFIG_H",
        "",
        *(f"#define {name} {value} /* {what} */" for name, (value, what) in formats.items()),
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def calibration_source(law: Law) -> str:
    """The calibration table. Only numbers this module formats itself and names of ``TABLE`` go
    in: no text of the calibration file (its name, ``designed_for``), which could close a comment
    or start a preprocessor line and become code (issue 21)."""
    _check_ranges(law)
    arrays: list[str] = []
    fields = []
    for name, get, what in TABLE:
        value = get(law)
        # a constant's real value beside its integers, for the reader of the table
        real = f" = {value.value:.9g}" if isinstance(value, Coefficient) else ""
        fields.append(f"    .{name} = {_value(name, value, arrays)}, /* {what}{real} */")
    return "\n".join(
        [
            "/* A calibration as etv_hil.ecu.laws.fftc_fixed quantises it (its name: README.md). */",
            "/* Generated by etv-hil firmware; do not edit. Each etv_q is {raw, frac}: raw * 2^-frac. */",
            '#include "etv_fftc.h"',
            "",
            *arrays,
            "",
            "const etv_fftc_calibration etv_fftc_calibration_table = {",
            *fields,
            "};",
            "",
        ]
    )


def host_source() -> str:
    """The batch entry and the state vector the tests and the virtual ECU call through ctypes."""
    state = "\n".join(f"    out[{i}] = s->{expr};" for i, (expr, _) in enumerate(STATE_FIELDS))
    outputs = "\n".join(f"        o[{i}] = out.{name};" for i, name in enumerate(OUTPUT_FIELDS))
    inputs = "\n".join(f"        in.{name} = v[{i}];" for i, name in enumerate(INPUT_FIELDS))
    template = resources.files("etv_hil.ecu.firmware").joinpath("c", HOST_FILE).read_text()
    return (
        template.replace("@STATE_FIELDS@", str(len(STATE_FIELDS)))
        .replace("@OUTPUT_FIELDS@", str(len(OUTPUT_FIELDS)))
        .replace("@INPUT_FIELDS@", str(len(INPUT_FIELDS)))
        .replace("@STATE@", state)
        .replace("@OUTPUTS@", outputs)
        .replace("@INPUTS@", inputs)
    )


def _plain(text: str) -> str:
    """Text of a calibration as the README may show it: letters, digits and ``._-`` only."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", text)[:80]


def _calibration_name(calibration: EcuCalibration) -> str:
    """The calibration's name for the README (never for the C: ``calibration_source``)."""
    name, designed_for = _plain(Path(calibration.source).name), _plain(calibration.designed_for)
    return f"{name} (sha256 {calibration.sha256[:16]}, for {designed_for})"


def firmware_sources(calibration: EcuCalibration) -> dict[str, str]:
    """File name to text of the control task for ``calibration`` (the firmware's files and the host
    entry)."""
    law = reference_law(calibration)
    template = resources.files("etv_hil.ecu.firmware").joinpath("c")
    sources = {file: template.joinpath(file).read_text() for file in TEMPLATE_FILES}
    sources["etv_fftc_config.h"] = config_header(law)
    try:
        sources["etv_fftc_calibration.c"] = calibration_source(law)
    except FirmwareRangeError as exc:
        raise FirmwareRangeError(f"{calibration.source}: {exc}") from None
    sources[HOST_FILE] = host_source()
    return sources


def sources_hash(sources: dict[str, str]) -> str:
    digest = hashlib.sha256()
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode() + b"\0")
    return digest.hexdigest()


README = """# FFTC control task in C: {calibration}

Generated by `etv-hil firmware` from the Python fixed-point law `etv_hil.ecu.laws.fftc_fixed`,
which stays the reference: the virtual ECU runs these very sources with `--arith c`, and the
back-to-back test (`tests/ecu/test_firmware.py`) checks them bit for bit against the Python law.
Period {period_ms:g} ms. Integer arithmetic only: no heap, no floating point, no library beyond
`<stdint.h>`/`<stddef.h>`, one state struct, one step function.

| file | what |
|---|---|
| `etv_fftc.h` | the API: the state, inputs and outputs structs, `etv_fftc_reset`, `etv_fftc_step` |
| `etv_fftc.c` | the control law (each function names the Python method it mirrors) |
| `etv_fftc_config.h` | the Q formats of the signals |
| `etv_fftc_calibration.c` | the calibration, a const table; each constant `{{raw, frac}}` is raw 2^-frac |
| `etv_fftc_host.c` | host only: many periods in one call and the state as a vector (tests, HIL) |

## Build into firmware

    cc -std=c99 -Wall -Wextra -Werror -pedantic -O2 -c etv_fftc.c etv_fftc_calibration.c

e.g. for a Cortex-M4: `arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -O2 -std=c99 -ffreestanding -c ...`.
Link the two objects (the table goes to flash: it is `const`; there is no `.data` or `.bss`);
leave `etv_fftc_host.c` out. Besides `<stdint.h>` and `<stddef.h>` the objects need what a
freestanding GCC build always may: `memset` (the reset zeroes the state) and, on a 32-bit core,
libgcc's 64-bit division (`__aeabi_ldivmod`, `__aeabi_uldivmod`). `etv-hil bench` reports the
Cortex-M4 `.text` and the worst-case stack of `etv_fftc_step` when `arm-none-eabi-gcc` is installed.

## Call it every {period_ms:g} ms

    #include "etv_fftc.h"

    static etv_fftc_state state;

    void control_init(int32_t angle_q{z}) {{   /* the plate's angle at rest, rad * 2^{z} */
        etv_fftc_reset(&state, ETV_FFTC, angle_q{z});   /* or ETV_PDC, ETV_FFTC_PAPER */
    }}

    void control_task(void) {{                 /* the {period_ms:g} ms task */
        etv_fftc_inputs in = {{0}};
        etv_fftc_outputs out;
        in.tps1_counts = adc_tps1();           /* 12-bit counts */
        in.tps2_counts = adc_tps2();
        in.current_raw = motor_current_2mA();  /* the DBC's MotorCurrent: 2 mA steps, signed */
        in.target_raw = target_1e4_rad();      /* the DBC's TargetAngle: 1e-4 rad steps */
        in.supply_raw = supply_10mV();         /* the DBC's SupplyVoltage: 10 mV steps */
        in.target_fresh = new_setpoint_frame();
        etv_fftc_step(&state, &in, &out);
        bridge_duty_0p01pct(out.duty_raw);     /* signed duty, 0.01 % steps */
    }}

The inputs are the DBC's raw signal values and must stay in their ranges (TPS 0..4095, current
-8192..8191, target 0..65535, supply 0..4095): the 64-bit intermediates were checked for them.
`has_applied_duty`/`applied_duty_raw` are for replaying a recording only; leave them 0.

## Formats

| signal | Q |
|---|---|
{formats}
"""


def readme(calibration: EcuCalibration) -> str:
    formats = "\n".join(
        f"| {what} | Q{value} |"
        for what, value in (
            ("angles (rad)", fftc_fixed.Z),
            ("speeds (rad/s)", fftc_fixed.W),
            ("accelerations (rad/s^2)", fftc_fixed.ACC),
            ("voltages, faults (V)", fftc_fixed.V),
            ("currents (A)", fftc_fixed.I),
            ("memberships, effectiveness", fftc_fixed.MU),
            ("fit moments (V^2)", fftc_fixed.M2),
        )
    )
    return README.format(
        calibration=_calibration_name(calibration),
        period_ms=calibration.period_s * 1e3,
        z=fftc_fixed.Z,
        formats=formats,
    )


def write_firmware(calibration: EcuCalibration, folder: Path) -> list[Path]:
    """The sources and their README in ``folder``; the files written."""
    files = {**firmware_sources(calibration), "README.md": readme(calibration)}
    for name, text in files.items():
        write_output(folder / name, text)
    return [folder / name for name in files]
