"""The compiled plant period of in-process runs with ``--arith c``: the emulator's control period in C.

``CompiledEmulator`` takes the place of ``ThrottleEmulator`` in the plant node: the same faults
(``FaultManager``, scheduled and commanded), the same readings and ground truth, from C
(``c/etv_plant.c``) that mirrors the H-bridge, the mechanics with their sub-steps, the sensors with
Python's own noise generator (MT19937 and ``gauss``, its state handed over) and the faults' effects,
operation by operation. The Python emulator stays the reference: the C is built with
``-ffp-contract=off`` and ``-fno-builtin`` (no FMA, no fused or inlined libm calls), and a test
compares the runs' files byte for byte.

The library is built into the user cache as the firmware is (``ecu.firmware.native.cached_library``).
The C knows the fault kinds of ``plant_emulator.faults`` by their effects; a plant with a kind it
does not know (a kind registered by a user) runs on the Python emulator (``compiled_emulator``).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from etv_hil.dbc import load_database
from etv_hil.dbc.c_tables import CompiledMessage, com_sources
from etv_hil.dbc.com import Com
from etv_hil.ecu.firmware.generate import sources_hash
from etv_hil.ecu.firmware.native import LibraryBuild, cache_dir, cached_library
from etv_hil.plant_emulator import faults as plant_faults
from etv_hil.plant_emulator.emulator import GroundTruth, ThrottleEmulator
from etv_hil.plant_emulator.faults import ActiveFaults, PlantFault
from etv_hil.plant_emulator.sensors import SensorReadings

PLANT_SOURCE = "etv_plant.c"
FIELDS_HEADER = "etv_plant_fields.h"
BUILD = LibraryBuild(
    name="libetv_plant.so",
    extra_flags=("-ffp-contract=off", "-fno-builtin", "-lm"),
    what="the compiled plant period",
)

# (field, its value from the Python emulator): the C's parameter vector, in order.
Emulator = ThrottleEmulator
PARAMETERS: tuple[tuple[str, Callable[[Emulator], float]], ...] = (
    ("period_s", lambda e: e.period_s),
    ("substeps", lambda e: float(e.substeps)),
    ("smooth", lambda e: float(e.body.friction == "smooth")),
    ("backlash", lambda e: float(e.body._has_backlash)),
    ("plate_inertia", lambda e: e.body._plate_inertia),
    ("motor_inertia", lambda e: e.body._motor_inertia),
    ("viscous_damping_nm_s_per_rad", lambda e: e.parameters.viscous_damping_nm_s_per_rad),
    ("torque_constant_nm_per_a", lambda e: e.parameters.torque_constant_nm_per_a),
    ("back_emf_v_s_per_rad", lambda e: e.parameters.back_emf_v_s_per_rad),
    ("resistance_ohm", lambda e: e.parameters.resistance_ohm),
    ("inductance_h", lambda e: e.parameters.inductance_h),
    ("spring_rate_nm_per_rad", lambda e: e.parameters.spring_rate_nm_per_rad),
    ("limp_home_preload_nm", lambda e: e.parameters.limp_home_preload_nm),
    ("coulomb_friction_nm", lambda e: e.parameters.coulomb_friction_nm),
    ("breakaway_static_nm", lambda e: e.parameters.breakaway_static_nm),
    ("limp_home_angle_rad", lambda e: e.parameters.limp_home_angle_rad),
    ("min_angle_rad", lambda e: e.parameters.min_angle_rad),
    ("max_angle_rad", lambda e: e.parameters.max_angle_rad),
    ("supply_voltage_v", lambda e: e.parameters.supply_voltage_v),
    ("friction_smoothing_s_per_rad", lambda e: e.parameters.friction_smoothing_s_per_rad),
    ("spring_smoothing_per_rad", lambda e: e.parameters.spring_smoothing_per_rad),
    ("limp_home_transition_rad", lambda e: e.parameters.limp_home_transition_rad),
    ("backlash_rad", lambda e: e.parameters.backlash_rad),
    ("gear_contact_stiffness_nm_per_rad", lambda e: e.parameters.gear_contact_stiffness_nm_per_rad),
    ("gear_contact_damping_nm_s_per_rad", lambda e: e.parameters.gear_contact_damping_nm_s_per_rad),
    ("bridge_supply_v", lambda e: e.bridge.supply_voltage_v),
    ("duty_resolution_pct", lambda e: e.bridge.duty_resolution_pct),
    ("duty_limit_pct", lambda e: e.bridge.duty_limit_pct),
    ("tps_noise_counts", lambda e: e.sensors.tps_noise_counts),
    ("current_noise_a", lambda e: e.sensors.current_noise_a),
    ("tps1_counts_at_closed", lambda e: float(e.sensors.tps1.counts_at_closed)),
    ("tps1_counts_per_rad", lambda e: e.sensors.tps1.counts_per_rad),
    ("tps1_max_counts", lambda e: float(e.sensors.tps1.adc_max_counts)),
    ("tps2_counts_at_closed", lambda e: float(e.sensors.tps2.counts_at_closed)),
    ("tps2_counts_per_rad", lambda e: e.sensors.tps2.counts_per_rad),
    ("tps2_max_counts", lambda e: float(e.sensors.tps2.adc_max_counts)),
)
FAULT_FIELDS = (
    "voltage_on",
    "voltage_value",
    "effectiveness_on",
    "effectiveness_value",
    "plate_held",
    "tps1_offset_on",
    "tps1_offset_counts",
    "tps1_open",
    "tps2_offset_on",
    "tps2_offset_counts",
    "tps2_open",
)
"""The C's fault vector: what the faults active in a period do, layer by layer."""
SAMPLE_FIELDS = ("angle_rad", "speed_rad_s", "current_a", "motor_current_a", "tps1_counts", "tps2_counts")
"""What ``etv_plant_sample`` writes: the truth, then the readings."""
TPS_STRIDE = 3
"""Fields from one TPS's to the next in the parameter and the fault vectors."""

MT_WORDS = 624


def _defines(prefix: str, names: tuple[str, ...]) -> list[str]:
    return [f"#define ETV_{prefix}_{name.upper()} {index}" for index, name in enumerate(names)]


def fields_header() -> str:
    """The indices of the C's vectors, from the tuples above (one order for both sides)."""
    lines = [
        "/* Generated by etv_hil.tools.runs.compiled from its field tuples; do not edit. */",
        "#ifndef ETV_PLANT_FIELDS_H",
        "#define ETV_PLANT_FIELDS_H",
        *_defines("P", tuple(name for name, _ in PARAMETERS)),
        f"#define ETV_PLANT_PARAMETERS {len(PARAMETERS)}",
        f"#define ETV_P_TPS_STRIDE {TPS_STRIDE}",
        *_defines("F", FAULT_FIELDS),
        f"#define ETV_F_TPS_STRIDE {TPS_STRIDE}",
        *_defines("S", SAMPLE_FIELDS),
        "#endif",
        "",
    ]
    return "\n".join(lines)


def plant_sources() -> dict[str, str]:
    source = resources.files("etv_hil.tools.runs").joinpath("c", PLANT_SOURCE).read_text()
    return {PLANT_SOURCE: source, FIELDS_HEADER: fields_header()}


_BUILT: dict[tuple[Path, str], Path] = {}
"""The libraries this process found or built, by the cache folder and their sources' hash: a
campaign's worker checks its cache once, not at every run."""


def _library(sources: dict[str, str], build: LibraryBuild) -> Path:
    key = (cache_dir(), sources_hash(sources))
    if key not in _BUILT:
        _BUILT[key] = cached_library(sources, build)
    return _BUILT[key]


def plant_library() -> Path:
    """The compiled plant period, from the user cache (built at first use)."""
    return _library(plant_sources(), BUILD)


class _Library:
    """The ctypes view of the plant library."""

    def __init__(self, path: Path) -> None:
        lib = ctypes.CDLL(str(path))
        lib.etv_plant_size.restype = ctypes.c_size_t
        lib.etv_plant_parameters.restype = ctypes.c_size_t
        if lib.etv_plant_parameters() != len(PARAMETERS):
            raise RuntimeError(f"{path}: the library's parameters do not match this etv-hil")
        self.size = lib.etv_plant_size()
        self.init = lib.etv_plant_init
        self.init.restype = None
        self.init.argtypes = (
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_void_p,
            ctypes.c_int32,
            ctypes.c_int32,
            ctypes.c_double,
        )
        self.random_state = lib.etv_plant_random_state
        self.random_state.restype = None
        # The per-period calls without argtypes: their arguments are ctypes objects already.
        self.sample = lib["etv_plant_sample"]
        self.sample.restype = None
        self.advance = lib["etv_plant_advance"]
        self.advance.restype = None


_load = functools.cache(_Library)
"""A library is loaded once per process (a campaign's worker runs many runs)."""


def _effects(fault: PlantFault) -> Callable[[list[float], float], None] | None:
    """How a fault kind writes the C's fault vector (its effects, as ``faults.py`` defines them),
    None for a kind the C does not model."""
    index = {name: i for i, name in enumerate(FAULT_FIELDS)}
    kind = type(fault)

    def setter(*pairs: tuple[str, Callable[[float], float]]) -> Callable[[list[float], float], None]:
        def write(vector: list[float], value: float) -> None:
            for name, of in pairs:
                vector[index[name]] = of(value)

        return write

    if kind is plant_faults.ActuatorVoltage:
        return setter(("voltage_on", lambda _v: 1.0), ("voltage_value", float))
    if kind is plant_faults.ActuatorEffectiveness:
        return setter(("effectiveness_on", lambda _v: 1.0), ("effectiveness_value", float))
    if kind is plant_faults.StuckPlate:
        return setter(("plate_held", lambda v: float(fault.holds_plate(v))))
    if kind in (plant_faults.TPS1Offset, plant_faults.TPS2Offset):
        # the value in ADC counts (``CompiledEmulator._vector`` converts it, as the fault does)
        sensor = f"tps{fault.sensor + 1}"  # type: ignore[attr-defined]
        return setter((f"{sensor}_offset_on", lambda _v: 1.0), (f"{sensor}_offset_counts", float))
    if kind in (plant_faults.TPS1Open, plant_faults.TPS2Open):
        return setter((f"tps{fault.sensor + 1}_open", lambda _v: 1.0))  # type: ignore[attr-defined]
    return None


def compiled_emulator(emulator: ThrottleEmulator) -> CompiledEmulator | ThrottleEmulator:
    """The compiled plant period for this emulator, or the emulator itself when the C does not
    model one of the registered fault kinds."""
    if any(_effects(fault) is None for fault in plant_faults.FAULTS.values()):
        return emulator
    return CompiledEmulator(emulator)


class CompiledEmulator:
    """``ThrottleEmulator``'s interface (``sample``, ``advance``, ``faults``, ``step_index``) on
    the compiled plant period, starting where ``emulator`` stands."""

    def __init__(self, emulator: ThrottleEmulator, library: Path | None = None) -> None:
        self.parameters = emulator.parameters
        self.period_s = emulator.period_s
        self.substeps = emulator.substeps
        self.faults = emulator.faults
        self.step_index = emulator.step_index
        self.bridge = emulator.bridge
        self._lib = _load(library or plant_library())
        self._plant = ctypes.create_string_buffer(self._lib.size)
        parameters = (ctypes.c_double * len(PARAMETERS))(*(value(emulator) for _, value in PARAMETERS))
        s = emulator.body.state
        state = (ctypes.c_double * 5)(
            s.angle_rad, s.speed_rad_s, s.current_a, s.motor_angle_rad, s.motor_speed_rad_s
        )
        _version, words, gauss_next = emulator.sensors._random.getstate()
        mt = (ctypes.c_uint32 * MT_WORDS)(*words[:MT_WORDS])
        self._lib.init(
            self._plant,
            parameters,
            state,
            mt,
            words[MT_WORDS],
            gauss_next is not None,
            0.0 if gauss_next is None else gauss_next,
        )
        self._tps = (emulator.sensors.tps1, emulator.sensors.tps2)
        self._out = (ctypes.c_double * len(SAMPLE_FIELDS))()
        self._vectors: dict[tuple[tuple[str, float], ...], ctypes.Array[ctypes.c_double]] = {}
        self._active = self.faults.active_at(0.0)
        self._active_vector = self._vector(self._active)

    @property
    def time_s(self) -> float:
        return self.step_index * self.period_s

    def _vector(self, active: ActiveFaults) -> ctypes.Array[ctypes.c_double]:
        """The C's fault vector of the faults active in a period (one per combination, kept)."""
        key = tuple(active.values.items())
        vector = self._vectors.get(key)
        if vector is None:
            values = [0.0] * len(FAULT_FIELDS)
            for fault, value in active._active():
                if isinstance(fault, plant_faults.TpsOffset):
                    value = self._tps[fault.sensor].counts_from_volts(value)
                write = _effects(fault)
                assert write is not None  # compiled_emulator checked every registered kind
                write(values, value)
            vector = (ctypes.c_double * len(FAULT_FIELDS))(*values)
            self._vectors[key] = vector
        return vector

    def sample(self) -> tuple[SensorReadings, GroundTruth]:
        """What the sensors read now, and the true state, at the start of the current period."""
        active = self.faults.active_at(self.time_s)
        self._active = active
        self._active_vector = vector = self._vector(active)
        out = self._out
        self._lib.sample(self._plant, vector, out)
        angle, speed, current, current_read, tps1, tps2 = out
        readings = SensorReadings(int(tps1), int(tps2), current_read, self.bridge.supply_voltage_v)
        return readings, GroundTruth(angle, speed, current, active)

    def advance(self, duty_pct: float, bridge_enabled: bool) -> None:
        """Apply a duty command for one control period and move to the next period."""
        self._lib.advance(self._plant, self._active_vector, ctypes.c_double(duty_pct), int(bridge_enabled))
        self.step_index += 1


# --- the COM layer ---------------------------------------------------------------------------------

COM_BUILD = LibraryBuild(name="libetv_com.so", what="the compiled COM layer")
COM_REASONS = {1: "crc", 2: "range"}
"""``etv_com_check``'s codes, as ``Com`` names its rejections."""


class _ComLibrary:
    def __init__(self, path: Path) -> None:
        lib = ctypes.CDLL(str(path))
        self.messages = lib.etv_com_messages()
        # The per-frame calls without argtypes: their arguments are ctypes objects already.
        self.check = lib["etv_com_check"]
        self.pack = lib["etv_com_pack"]


_load_com = functools.cache(_ComLibrary)


class _CompiledMessage:
    """One message's checks and packing through the compiled COM layer (``dbc.com``'s
    ``CompiledChecks`` and ``CompiledPacking``)."""

    def __init__(self, lib: _ComLibrary, message: CompiledMessage, length: int) -> None:
        self._lib = lib
        self._index = ctypes.c_int32(message.index)
        self._length = length
        self._names = message.signals
        self._integers = tuple(i for i, integer in enumerate(message.integer) if integer)
        self._buffer = (ctypes.c_uint8 * 8)()
        self._values = (ctypes.c_double * len(message.signals))()
        self._saturated = (ctypes.c_int32 * len(message.signals))()
        # what pack reads from the caller's signals: all but the E2E header, which the C sets
        header = {"CRC", "AliveCounter"} if message.protected else set()
        self._inputs = tuple((i, name) for i, name in enumerate(message.signals) if name not in header)

    def check(self, data: bytes | bytearray) -> tuple[str | None, dict[str, float] | None]:
        self._buffer[: self._length] = data
        code = self._lib.check(self._index, self._buffer, self._values)
        if code:
            return COM_REASONS[code], None
        values: list[float] = self._values[:]
        for i in self._integers:
            values[i] = int(values[i])  # as cantools decodes an integer conversion
        return None, dict(zip(self._names, values, strict=True))

    def pack(self, values: dict[str, float], counter: int) -> tuple[bytes, list[str]]:
        vector = self._values
        for i, name in self._inputs:
            vector[i] = values[name]
        saturated = self._lib.pack(self._index, vector, counter, self._buffer, self._saturated)
        names = [self._names[i] for i, flag in enumerate(self._saturated) if flag] if saturated else []
        return ctypes.string_at(self._buffer, self._length), names


def load_loop_libraries() -> None:
    """The compiled plant period and the COM layer of the project's DBC loaded (built at first
    use), as the first ``--arith c`` run of this process would load them: a campaign's worker
    does it once, before its first run."""
    _load(plant_library())
    _load_com(_library(com_sources(load_database())[0], COM_BUILD))


def compile_com(com: Com) -> Com:
    """Give ``com``'s channels of the messages the C tables hold the compiled checks and packing
    (``dbc.c_tables``); the others keep the Python path. Returns ``com``."""
    sources, compiled = com_sources(com.database)
    path = _library(sources, COM_BUILD)
    lib = _load_com(path)
    if lib.messages != len(compiled):
        raise RuntimeError(f"{path}: the library's messages do not match this etv-hil")
    for name, channel in com.rx.items():
        if name in compiled:
            channel.compiled = _CompiledMessage(lib, compiled[name], channel.message.length)
    for name, channel in com.tx.items():
        if name in compiled:
            channel.compiled = _CompiledMessage(lib, compiled[name], channel.message.length)
    return com
