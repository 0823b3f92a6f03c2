"""Scenario files (TOML): what a run does, checked strictly so a typo is an error, not a default.

Example (the paper's experiment, ``tools/scenarios/paper.toml``)::

    name = "paper"
    duration_s = 25.0
    control_period_s = 0.001
    seed = 1

    [reference]
    kind = "square"          # step | square | sine | ramp | points | csv
    low_rad = 0.0
    high_rad = 1.5708
    frequency_hz = 0.2

    [plant]
    profile = "loh2013"      # loh2013 | griffiths2002 | seed-table2
    friction = "stiction"    # stiction | smooth
    initial_angle_rad = 0.1
    [plant.overrides]        # any ThrottleParameters field
    coulomb_friction_nm = 0.3

    [sensors]
    tps_noise_counts = 1.0
    current_noise_a = 0.01

    [[faults]]
    kind = "actuator_voltage"
    start_s = 1.0
    end_s = 8.0
    value = 1.2

    [controller]
    name = "pid"             # pid | fftc | pdc
    arith = "fixed"          # fftc and pdc: fixed (the ECU's) | float (the reference)

    [metrics]
    settle_window_s = 0.3
"""

from __future__ import annotations

import bisect
import csv
import itertools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

from ecu.controllers import ARITHMETIC, CONTROLLERS
from plant_emulator.faults import ScheduledFault, fault_kind
from plant_emulator.physics import FRICTION_MODELS
from plant_emulator.profiles import (
    DEFAULT_PROFILE,
    PROFILES,
    ProfileError,
    ThrottleParameters,
    get_profile,
    with_overrides,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SCENARIO_DIR = Path(__file__).with_name("scenarios")
REFERENCE_KINDS = ("step", "square", "sine", "ramp", "points", "csv")


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the file and the key."""


class _Table:
    """One TOML table being read: every key taken is checked, every key left over is an error."""

    def __init__(self, data: object, where: str, source: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{source}: {where or 'top level'}: expected a table, got {data!r}")
        self.data = data
        self.where = where
        self.source = source
        self.taken: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def error(self, key: str, expected: str, value: object) -> ScenarioError:
        return ScenarioError(f"{self.source}: {self._name(key)}: expected {expected}, got {value!r}")

    def has(self, key: str) -> bool:
        return key in self.data

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        low: float = -math.inf,
        high: float = math.inf,
        low_open: bool = False,
    ) -> float:
        self.taken.add(key)
        if key not in self.data:
            if default is None:
                raise ScenarioError(f"{self.source}: {self._name(key)}: missing (a number is required)")
            return default
        value = self.data[key]
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        ok = ok and (value > low if low_open else value >= low) and value <= high
        if not ok:
            bound = f"{'>' if low_open else '>='} {low:g}" if low > -math.inf else ""
            bound += f"{' and ' if bound else ''}<= {high:g}" if high < math.inf else ""
            raise self.error(key, f"a finite number {bound}".strip(), value)
        return float(value)

    def integer(self, key: str, default: int, *, low: int = 0) -> int:
        self.taken.add(key)
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise self.error(key, f"an integer >= {low}", value)
        return value

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        self.taken.add(key)
        if key not in self.data and default is None:
            raise ScenarioError(f"{self.source}: {self._name(key)}: missing")
        value = self.data.get(key, default)
        if not isinstance(value, str) or (choices is not None and value not in choices):
            raise self.error(key, f"one of {', '.join(choices)}" if choices else "a string", value)
        return value

    def table(self, key: str) -> _Table:
        self.taken.add(key)
        return _Table(self.data.get(key, {}), self._name(key), self.source)

    def array(self, key: str) -> list[object]:
        self.taken.add(key)
        value = self.data.get(key, [])
        if not isinstance(value, list):
            raise self.error(key, "an array", value)
        return value

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.taken)
        if unknown:
            raise ScenarioError(f"{self.source}: {self._name(unknown[0])}: unknown key")


@dataclass(frozen=True)
class Reference:
    """Target plate angle over time, as the test bench sends it."""

    kind: str
    times_s: tuple[float, ...] = ()
    angles_rad: tuple[float, ...] = ()
    hold: bool = False
    low_rad: float = 0.0
    high_rad: float = 0.0
    frequency_hz: float = 0.0

    def __call__(self, time_s: float) -> float:
        if self.kind == "square":
            phase = (time_s * self.frequency_hz) % 1.0
            return self.high_rad if phase < 0.5 else self.low_rad
        if self.kind == "sine":
            middle = 0.5 * (self.low_rad + self.high_rad)
            amplitude = 0.5 * (self.high_rad - self.low_rad)
            return middle + amplitude * math.sin(2 * math.pi * self.frequency_hz * time_s)
        index = bisect.bisect_right(self.times_s, time_s) - 1
        if index < 0:
            return self.angles_rad[0]
        if index >= len(self.times_s) - 1 or self.hold:
            return self.angles_rad[index]
        t0, t1 = self.times_s[index], self.times_s[index + 1]
        a0, a1 = self.angles_rad[index], self.angles_rad[index + 1]
        return a0 + (a1 - a0) * (time_s - t0) / (t1 - t0)


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    control_period_s: float
    seed: int
    reference: Reference
    profile: str
    plant_overrides: dict[str, float]
    friction: str
    initial_angle_rad: float | None
    substep_rate_hz: float
    tps_noise_counts: float
    current_noise_a: float
    faults: tuple[ScheduledFault, ...]
    controller: str
    arith: str
    settle_window_s: float
    source: str = "<scenario>"
    text: str = field(default="", repr=False)

    @property
    def steps(self) -> int:
        return round(self.duration_s / self.control_period_s)

    def plant_parameters(self) -> ThrottleParameters:
        return with_overrides(get_profile(self.profile), self.plant_overrides)


def _reference(table: _Table, base_dir: Path) -> Reference:
    kind = table.string("kind", None, REFERENCE_KINDS)
    if kind == "step":
        initial = table.number("initial_rad", 0.0)
        final = table.number("final_rad")
        at = table.number("time_s", 0.0, low=0.0)
        return Reference("points", (0.0, at), (initial, final), hold=True)
    if kind in ("square", "sine"):
        low = table.number("low_rad")
        high = table.number("high_rad")
        frequency = table.number("frequency_hz", low=0.0, low_open=True)
        return Reference(kind, low_rad=low, high_rad=high, frequency_hz=frequency)
    if kind == "ramp":
        start_angle = table.number("start_rad")
        end_angle = table.number("end_rad")
        start = table.number("start_s", 0.0, low=0.0)
        end = table.number("end_s", low=start, low_open=True)
        return Reference("points", (0.0, start, end), (start_angle, start_angle, end_angle))
    if kind == "points":
        hold = table.string("interpolation", "linear", ("linear", "hold")) == "hold"
        points = table.array("points")
        times, angles = [], []
        for number, point in enumerate(points):
            if (
                not isinstance(point, list)
                or len(point) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in point)
            ):
                raise table.error(f"points[{number}]", "[time_s, angle_rad]", point)
            times.append(float(point[0]))
            angles.append(float(point[1]))
        return _points_reference(table, "points", times, angles, hold)
    file_name = table.string("file", None)
    path = (base_dir / file_name).resolve()
    hold = table.string("interpolation", "linear", ("linear", "hold")) == "hold"
    times, angles = _read_trace(path, table)
    return _points_reference(table, "file", times, angles, hold)


def _points_reference(
    table: _Table, key: str, times: list[float], angles: list[float], hold: bool
) -> Reference:
    if not times:
        raise table.error(key, "at least one point", [])
    if any(b <= a for a, b in itertools.pairwise(times)):
        raise table.error(key, "strictly increasing times", times)
    return Reference("points", tuple(times), tuple(angles), hold=hold)


def _read_trace(path: Path, table: _Table) -> tuple[list[float], list[float]]:
    """A CSV trace with columns ``time_s`` and ``angle_rad``."""
    try:
        with path.open(newline="") as handle:
            rows = list(csv.DictReader(handle))
    except OSError as exc:
        raise ScenarioError(
            f"{table.source}: {table._name('file')}: cannot read {path}: {exc.strerror}"
        ) from None
    times, angles = [], []
    for line, row in enumerate(rows, start=2):
        try:
            times.append(float(row["time_s"]))
            angles.append(float(row["angle_rad"]))
        except (KeyError, TypeError, ValueError):
            raise ScenarioError(
                f"{path}:{line}: expected numeric columns time_s and angle_rad, got {row!r}"
            ) from None
    return times, angles


def _faults(table: _Table) -> tuple[ScheduledFault, ...]:
    faults = []
    for number, entry in enumerate(table.array("faults")):
        fault = _Table(entry, f"faults[{number}]", table.source)
        kind_name = fault.string("kind", None)
        try:
            kind = fault_kind(kind_name)
        except ValueError as exc:
            raise ScenarioError(f"{table.source}: faults[{number}].kind: {exc}") from None
        start = fault.number("start_s", low=0.0)
        end = fault.number("end_s", math.inf, low=start, low_open=True) if fault.has("end_s") else math.inf
        fault.taken.add("end_s")
        value = fault.number("value", 0.0)
        fault.done()
        faults.append(ScheduledFault(kind, start, end, value))
    return tuple(faults)


def parse_scenario(text: str, source: str = "<scenario>", base_dir: Path | None = None) -> Scenario:
    """Parse and check a scenario; every problem is a ``ScenarioError`` naming the file and key."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    base_dir = base_dir or Path.cwd()
    top = _Table(data, "", source)
    name = top.string("name", Path(source).stem)
    duration = top.number("duration_s", low=0.0, low_open=True, high=86_400.0)
    period = top.number("control_period_s", 0.001, low=1e-4, high=0.1)
    seed = top.integer("seed", 0)

    if not top.has("reference"):
        raise ScenarioError(f"{source}: reference: missing (a table with a kind is required)")
    reference_table = top.table("reference")
    reference = _reference(reference_table, base_dir)
    reference_table.done()

    plant = top.table("plant")
    profile = plant.string("profile", DEFAULT_PROFILE, tuple(PROFILES))
    friction = plant.string("friction", "stiction", FRICTION_MODELS)
    initial = plant.number("initial_angle_rad", math.nan) if plant.has("initial_angle_rad") else None
    plant.taken.add("initial_angle_rad")
    substep_rate = plant.number("substep_rate_hz", 20_000.0, low=10_000.0, high=1e6)
    overrides_table = plant.table("overrides")
    overrides = dict(overrides_table.data)
    try:
        with_overrides(get_profile(profile), overrides)
    except ProfileError as exc:
        raise ScenarioError(f"{source}: plant.overrides: {exc}") from None
    plant.done()

    sensors = top.table("sensors")
    tps_noise = sensors.number("tps_noise_counts", 1.0, low=0.0)
    current_noise = sensors.number("current_noise_a", 0.01, low=0.0)
    sensors.done()

    faults = _faults(top)

    controller_table = top.table("controller")
    controller = controller_table.string("name", "pid", tuple(CONTROLLERS))
    arith = controller_table.string("arith", "fixed", ARITHMETIC)
    controller_table.done()

    metrics = top.table("metrics")
    settle_window = metrics.number("settle_window_s", 0.3, low=0.0)
    metrics.done()
    top.done()

    return Scenario(
        name=name,
        duration_s=duration,
        control_period_s=period,
        seed=seed,
        reference=reference,
        profile=profile,
        plant_overrides={key: float(value) for key, value in overrides.items()},
        friction=friction,
        initial_angle_rad=initial,
        substep_rate_hz=substep_rate,
        tps_noise_counts=tps_noise,
        current_noise_a=current_noise,
        faults=faults,
        controller=controller,
        arith=arith,
        settle_window_s=settle_window,
        source=source,
        text=text,
    )


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc.strerror}") from None
    return parse_scenario(text, str(path), path.parent)


def builtin_scenario(name: str = "paper") -> Scenario:
    return load_scenario(SCENARIO_DIR / f"{name}.toml")
