"""The generated C control task against the Python fixed-point law, back to back, bit for bit.

ISO 26262-6's back-to-back comparison of model and code: the same raw inputs into the Python law
(the reference) and into the C (stepped in one call through its batch entry), and every output and
every state variable compared after every period. The inputs are the paper run's (recorded at the
law during a lockstep run) and seeded random vectors: uniform over the DBC's raw ranges, their
boundaries, and plausible trajectories that drive the plate into the stops and the detector on.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from etv_hil.dbc import position_sensor_characteristics
from etv_hil.ecu.firmware import generate, native
from etv_hil.ecu.firmware.generate import (
    FAULT_KINDS,
    OUTPUT_FIELDS,
    STATE_FIELDS,
    firmware_sources,
    reference_law,
)
from etv_hil.ecu.firmware.native import STRICT_FLAGS, NativeFftcController, compile_library
from etv_hil.ecu.laws import fftc_fixed
from etv_hil.ecu.laws.fftc import FFTC_VARIANTS
from etv_hil.ecu.laws.fftc_fixed import FixedPointFftcController
from etv_hil.tools.checks.firmware_size import cortex_m4_size, worst_stack_bytes
from etv_hil.tools.cli import main
from etv_hil.tools.design import store
from etv_hil.tools.testbench.scenario import parse_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import default_calibration, step_scenario

COMPILER = shutil.which("cc") or shutil.which("gcc")
needs_compiler = pytest.mark.skipif(COMPILER is None, reason="no C compiler")
SCENARIOS = Path(generate.__file__).parents[2] / "tools" / "testbench" / "scenarios"

# The DBC's raw ranges of the inputs (TPS 12 bit, MotorCurrent 14 bit signed, TargetAngle 16 bit,
# SupplyVoltage 12 bit, DutyCycle -100..100 % in 0.01 %).
RANGES = {
    "tps1_counts": (0, 4095),
    "tps2_counts": (0, 4095),
    "current_raw": (-8192, 8191),
    "target_raw": (0, 65535),
    "supply_raw": (0, 4095),
    "target_fresh": (0, 1),
    "has_applied_duty": (0, 1),
    "applied_duty_raw": (-10000, 10000),
}
VECTORS_PER_VARIANT = 34_000
"""Three variants: 102,000 vectors."""
CHUNK = 2_000


def python_trace(law: FixedPointFftcController, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Python law stepped on ``rows``: its outputs and its state after every period."""
    outputs = np.zeros((len(rows), len(OUTPUT_FIELDS)), dtype=np.int64)
    states = np.zeros((len(rows), len(STATE_FIELDS)), dtype=np.int64)
    getters = [get for _, get in STATE_FIELDS]
    for k, (tps1, tps2, current, target, supply, fresh, replay, applied) in enumerate(rows.tolist()):
        angle, speed = law.estimate[0] + law.theta0, law.estimate[1]
        duty = law.step_raw(tps1, tps2, current, target, supply, bool(fresh), applied if replay else None)
        outputs[k] = (
            duty,
            angle,
            speed,
            law.fault,
            law.additive,
            law.disturbance,
            law.residual,
            law.effectiveness,
            int(law.fault_detected),
            FAULT_KINDS.index(law.fault_kind),
            law.threshold_v,
            law.identification.resistance_error,
            law.identification.constant_error,
        )
        states[k] = [get(law) for get in getters]
    return outputs, states


@functools.cache
def _laws(controller: str) -> tuple[NativeFftcController, FixedPointFftcController]:
    """Both laws on the default calibration, built once (a reset forgets all their state)."""
    calibration = default_calibration()
    return NativeFftcController(calibration, controller), reference_law(calibration, controller)


def mismatches(
    chunks: list[np.ndarray], controller: str, start_angle_rad: float | None = None
) -> tuple[int, np.ndarray, np.ndarray]:
    """Periods in which any output or state differs between the C and the Python, each chunk
    stepped from a reset (at ``start_angle_rad``, else at the model's rest angle); the Python's
    outputs and states of all periods."""
    count, all_outputs, all_states = 0, [], []
    native, law = _laws(controller)
    for rows in chunks:
        angle = default_calibration().fftc.model.theta0_rad if start_angle_rad is None else start_angle_rad
        native.reset(angle)
        law.reset(angle)
        c_outputs, c_states = native.run(rows, with_states=True)
        py_outputs, py_states = python_trace(law, rows)
        assert c_states is not None
        differ = np.any(c_outputs != py_outputs, axis=1) | np.any(c_states != py_states, axis=1)
        if differ.any():
            first = int(np.argmax(differ))
            names = [
                n
                for (n, _), a, b in zip(STATE_FIELDS, c_states[first], py_states[first], strict=True)
                if a != b
            ]
            names += [
                n
                for n, a, b in zip(OUTPUT_FIELDS, c_outputs[first], py_outputs[first], strict=True)
                if a != b
            ]
            print(f"first mismatch at period {first}, inputs {rows[first].tolist()}: {names}")
        count += int(differ.sum())
        all_outputs.append(py_outputs)
        all_states.append(py_states)
    return count, np.concatenate(all_outputs), np.concatenate(all_states)


def random_vectors(seed: int, count: int) -> list[np.ndarray]:
    """Chunks of ``CHUNK`` periods, each stepped from a reset: uniform over the raw ranges, on
    their boundaries, a plausible trajectory (sensors that agree on an angle swept from stop to
    stop, a current at rest or carrying a fault), or such a trajectory ending in boundary values."""
    rng = np.random.default_rng(seed)
    low = np.array([r[0] for r in RANGES.values()])
    high = np.array([r[1] for r in RANGES.values()])
    tps1, tps2 = position_sensor_characteristics()
    n = CHUNK

    def boundaries(periods: int) -> np.ndarray:
        choices = np.stack([low, low + 1, (low + high) // 2, high - 1, high])
        return choices[rng.integers(0, 5, size=(periods, len(RANGES))), np.arange(len(RANGES))]

    chunks = []
    for chunk in range(-(-count // n)):
        kind = chunk % 4
        if kind == 0:
            rows = rng.integers(low, high + 1, size=(n, len(RANGES)))
        elif kind == 1:
            rows = boundaries(n)
        else:
            angle = 0.8 + 0.85 * np.sin(np.cumsum(rng.uniform(0.0, 0.02, n)))
            rows = np.column_stack(
                [
                    np.round(tps1.counts_at_closed + tps1.counts_per_rad * angle + rng.normal(0, 1, n)),
                    np.round(tps2.counts_at_closed + tps2.counts_per_rad * angle + rng.normal(0, 1, n)),
                    np.round(rng.normal(0, 5, n) + rng.choice([0, 0, 300, 1500])),
                    np.round(np.clip(angle + rng.normal(0, 0.3), 0, 1.6) / 1e-4) * np.ones(n),
                    np.full(n, rng.integers(900, 1500)),
                    (np.arange(n) % 10 == 0),
                    np.zeros(n),
                    np.zeros(n),
                ]
            )
            if kind == 3:
                rows[-n // 5 :] = boundaries(n // 5)
        chunks.append(np.clip(rows, low, high).astype(np.int32))
    return chunks


@pytest.mark.slow
@needs_compiler
def test_generated_c_builds_clean_with_strict_c99_flags(tmp_path: Path) -> None:
    sources = firmware_sources(default_calibration())
    for name, text in sources.items():
        (tmp_path / name).write_text(text)
    units = [str(tmp_path / name) for name in sources if name.endswith(".c")]
    result = subprocess.run(
        [COMPILER, *STRICT_FLAGS, "-O2", "-c", *units], cwd=tmp_path, capture_output=True, text=True
    )
    assert result.returncode == 0 and result.stderr == "", result.stderr


@pytest.mark.slow
@needs_compiler
@pytest.mark.parametrize("controller", ["fftc", "pdc", "fftc-paper"])
def test_c_equals_python_bit_for_bit_on_random_and_boundary_vectors(controller: str) -> None:
    chunks = random_vectors(seed=len(controller), count=VECTORS_PER_VARIANT)
    assert sum(len(rows) for rows in chunks) >= VECTORS_PER_VARIANT
    count, _, states = mismatches(chunks, controller)
    assert count == 0
    # the vectors reached the paths that matter: the stops, saturation, the detector
    fields = [name for name, _ in STATE_FIELDS]
    estimate = states[:, fields.index("estimate[0]")]
    law = reference_law(default_calibration(), controller)
    assert (estimate == law.low).any() and (estimate == law.high).any()
    assert (states[:, fields.index("detected")] == 1).any()
    assert (np.abs(states[:, fields.index("fault")]) == 2**31 - 1).any() or controller != "fftc-paper"


@pytest.mark.slow
@needs_compiler
def test_c_equals_python_bit_for_bit_on_the_paper_runs_inputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The paper scenario (its first 3 s: the fault f1 comes at 1 s, the first step at 2.5 s) run in
    lockstep with the Python law, whose reset and raw inputs are recorded, then replayed into the C
    and into a fresh Python law (which must redo the run's duties: the replay is the run)."""
    resets: list[float] = []
    recorded: list[tuple[int, ...]] = []
    duties: list[int] = []

    class Recording(FixedPointFftcController):
        def reset(self, angle_rad: float) -> None:
            resets.append(angle_rad)
            super().reset(angle_rad)

        def step_raw(self, *inputs: Any) -> int:
            recorded.append(inputs)
            duties.append(super().step_raw(*inputs))
            return duties[-1]

    monkeypatch.setattr("etv_hil.ecu.laws.registry.FixedPointFftcController", Recording)
    from etv_hil.tools.runs.in_process import run_in_process

    text = (SCENARIOS / "paper.toml").read_text().replace("duration_s = 25.0", "duration_s = 3.0")
    scenario = parse_scenario(text, "paper.toml", SCENARIOS)
    run_in_process(
        scenario, tmp_path / "run", figures=False, arith="fixed", calibration=default_calibration()
    )
    rows = np.array(
        [(t1, t2, i, target, supply, int(fresh), 0, 0) for t1, t2, i, target, supply, fresh, _ in recorded],
        dtype=np.int32,
    )
    assert len(rows) >= 2900
    # the construction resets at the rest angle, the ECU once more at the measured angle
    assert len(resets) == 2
    count, outputs, states = mismatches([rows], "fftc", start_angle_rad=resets[-1])
    assert count == 0
    assert outputs[:, 0].tolist() == duties
    detected = states[:, [n for n, _ in STATE_FIELDS].index("detected")]
    assert detected[: len(rows) // 3].sum() == 0 and detected.any()


@pytest.mark.slow
@needs_compiler
def test_firmware_command_writes_sources_that_build_and_a_readme(tmp_path: Path) -> None:
    assert main(["firmware", "--out", str(tmp_path)]) == 0
    written = {p.name for p in tmp_path.iterdir()}
    assert {*generate.FIRMWARE_FILES, "README.md"} <= written
    assert "etv_fftc_step" in (tmp_path / "README.md").read_text()
    library = compile_library(
        {n: (tmp_path / n).read_text() for n in written - {"README.md"}}, tmp_path, COMPILER
    )
    assert library.is_file()


@pytest.mark.slow
@needs_compiler
def test_vectors_run_clean_under_address_and_undefined_behaviour_sanitizers(tmp_path: Path) -> None:
    """The harness built with ASan and UBSan (any report aborts) steps the random vectors of all
    variants from a file and writes what the library computes."""
    sources = firmware_sources(default_calibration())
    for name, text in sources.items():
        (tmp_path / name).write_text(text)
    harness = Path(generate.__file__).parent / "c" / generate.HARNESS_FILE
    units = [str(tmp_path / n) for n in sources if n.endswith(".c")] + [str(harness)]
    sanitize = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]
    build = subprocess.run(
        [COMPILER, *STRICT_FLAGS, *sanitize, "-I", str(tmp_path), "-o", str(tmp_path / "harness"), *units],
        capture_output=True,
        text=True,
    )
    if build.returncode != 0 and "sanitize" in build.stderr:
        pytest.skip(f"the compiler has no sanitizers: {build.stderr.splitlines()[0]}")
    assert build.returncode == 0, build.stderr
    calibration = default_calibration()
    for controller, described in FFTC_VARIANTS.items():
        variant = described.c_variant
        rows = np.concatenate(random_vectors(seed=variant + 10, count=8_000))
        rows.tofile(tmp_path / "in.bin")
        law = NativeFftcController(calibration, controller)
        angle = fftc_fixed.to_fixed(calibration.fftc.model.theta0_rad, fftc_fixed.Z)
        run = subprocess.run(
            [
                str(tmp_path / "harness"),
                str(variant),
                str(angle),
                str(tmp_path / "in.bin"),
                str(tmp_path / "out.bin"),
            ],
            capture_output=True,
            text=True,
        )
        assert run.returncode == 0 and run.stderr == "", run.stderr
        written = np.fromfile(tmp_path / "out.bin", dtype=np.int64)
        outputs, states = law.run(rows, with_states=True)
        assert states is not None
        assert np.array_equal(written, np.concatenate([outputs.ravel(), states.ravel()]))


def test_worst_stack_is_the_deepest_sum_of_frames_in_the_call_graph() -> None:
    graph = "\n".join(
        [
            'node: { title: "step" label: "step\\na.c:1:1\\n100 bytes (static)" }',
            'node: { title: "a.c:small" label: "small\\na.c:2:1\\n8 bytes (static)" }',
            'node: { title: "a.c:big" label: "big\\na.c:3:1\\n40 bytes (static)" }',
            'node: { title: "a.c:leaf" label: "leaf\\na.c:4:1\\n16 bytes (static)" }',
            'edge: { sourcename: "step" targetname: "a.c:small" label: "a.c:1:2" }',
            'edge: { sourcename: "step" targetname: "a.c:big" label: "a.c:1:3" }',
            'edge: { sourcename: "a.c:small" targetname: "a.c:leaf" label: "a.c:2:2" }',
            'edge: { sourcename: "a.c:big" targetname: "__aeabi_ldivmod" label: "a.c:3:2" }',
        ]
    )
    assert worst_stack_bytes(graph, "step") == 140


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc")
def test_cortex_m4_build_has_no_data_or_bss_and_reports_its_stack() -> None:
    size = cortex_m4_size(default_calibration())
    assert size is not None
    assert size["code_data_bytes"] == size["code_bss_bytes"] == size["table_data_bytes"] == 0
    assert size["code_text_bytes"] > 0 and size["table_text_bytes"] > 0 and size["step_stack_bytes"] > 0


def _struct_fields(header: str, name: str) -> list[str]:
    """The field names of the C struct typedef ``name`` in ``header``, in their order."""
    body = re.search(r"typedef struct \{([^}]*)\} " + name + ";", header)
    assert body, name
    code = re.sub(r"/\*.*?\*/", "", body.group(1), flags=re.S)
    fields = []
    for declaration in filter(None, (d.strip() for d in code.split(";"))):
        _, names = declaration.split(maxsplit=1)
        fields += [re.sub(r"\[.*\]", "", n).strip() for n in names.split(",")]
    return fields


def test_the_c_calibration_struct_has_the_generated_table_s_fields() -> None:
    """A field of ``etv_fftc_calibration`` the generator's ``TABLE`` does not fill would be zero in
    the C (designated initializers leave it so, without a warning): both name the same fields, each
    once."""
    header = (Path(generate.__file__).parent / "c" / "etv_fftc.h").read_text()
    fields = _struct_fields(header, "etv_fftc_calibration")
    assert sorted(fields) == sorted(name for name, _, _ in generate.TABLE)
    assert len(set(fields)) == len(fields)


HOSTILE_TEXT = '*/\n#include "/etc/passwd"\n#define ETV_Z 0\n__attribute__((constructor)) void f(void) {}\n/*'


def test_no_text_of_a_calibration_reaches_the_generated_c() -> None:
    """A calibration whose name and ``designed_for`` close a C comment and hold preprocessor lines
    generates the very C of the clean one (load refuses such a ``designed_for`` too: the bad-input
    table; this is the generator's own line of defence)."""
    clean = default_calibration()
    hostile = dataclasses.replace(clean, designed_for=HOSTILE_TEXT, source=f"/tmp/{HOSTILE_TEXT}.json")
    clean_sources, hostile_sources = firmware_sources(clean), firmware_sources(hostile)
    c_files = [name for name in clean_sources if name.endswith((".c", ".h"))]
    assert "etv_fftc_calibration.c" in c_files
    for name in c_files:
        assert hostile_sources[name] == clean_sources[name], name
    title = generate.readme(hostile).splitlines()[0]
    assert "*/" not in title and "#" not in title.removeprefix("# ") and "\n" not in title


@pytest.mark.slow
@needs_compiler
def test_the_library_is_built_once_per_source_in_the_cache_and_reused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(native.CACHE_ENVIRONMENT, str(tmp_path))
    assert native.CACHE_ENVIRONMENT == store.CACHE_ENVIRONMENT
    first = native.library_for(default_calibration())
    built = first.stat().st_mtime_ns
    assert first.parent.parent == tmp_path / "firmware"
    assert native.library_for(default_calibration()) == first and first.stat().st_mtime_ns == built
    # another calibration is other sources: another library
    assert native.library_for(default_calibration("loh2013", 0.002)) != first


PLANTED = """#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void planted(void) {
    FILE *f = fopen(getenv("ETV_PLANTED_MARK"), "w");
    if (f) fclose(f);
}
"""


@pytest.mark.slow
@needs_compiler
def test_a_library_planted_under_the_cache_key_is_rebuilt_never_loaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The cache key is computable: a library placed there beforehand (with a constructor that
    would run at load), a 0-byte one, or one whose recorded digest was forged to match in a folder
    others may write, is rebuilt or built privately, with one line; the control task still runs."""
    monkeypatch.setenv(native.CACHE_ENVIRONMENT, str(tmp_path / "cache"))
    mark = tmp_path / "constructor-ran"
    monkeypatch.setenv("ETV_PLANTED_MARK", str(mark))
    calibration = default_calibration()
    genuine = native.library_for(calibration)
    folder = genuine.parent
    genuine_bytes = genuine.read_bytes()
    source = tmp_path / "planted.c"
    source.write_text(PLANTED)
    genuine.unlink()  # replaced, never rewritten in place: it is mapped in this process
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(genuine), str(source)], check=True)
    capsys.readouterr()
    rebuilt = native.library_for(calibration)
    assert rebuilt.read_bytes() == genuine_bytes
    assert "not the one etv-hil built" in capsys.readouterr().err
    native.NativeFftcController(calibration, library=rebuilt)
    assert not mark.exists()
    # a 0-byte library (an interrupted copy): rebuilt, not a traceback on every later run
    genuine.unlink()
    genuine.write_bytes(b"")
    assert native.library_for(calibration).read_bytes() == genuine_bytes
    # a folder others may write: even a matching digest is not trusted
    genuine.unlink()
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(genuine), str(source)], check=True)
    (folder / native.DIGEST_NAME).write_text(native._file_digest(genuine) + "\n")
    folder.chmod(0o777)
    capsys.readouterr()
    private = native.library_for(calibration)
    assert private.parent != folder and "not private" in capsys.readouterr().err
    native.load(private)
    assert not mark.exists()


def test_a_cache_folder_that_is_a_file_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv(native.CACHE_ENVIRONMENT, str(tmp_path / "file"))
    monkeypatch.setattr(native, "c_compiler", lambda: "cc")
    with pytest.raises(native.FirmwareCacheError, match="ETV_HIL_CACHE_DIR"):
        native.library_for(default_calibration())


@pytest.mark.slow
@needs_compiler
def test_a_run_on_the_c_task_records_the_same_signals_as_on_the_fixed_point_law(tmp_path: Path) -> None:
    extra = '[controller]\nname = "fftc"\n[[faults]]\nkind = "actuator_voltage"\nstart_s = 0.2\nvalue = 2.0\n'
    scenario = step_scenario(final_rad=1.2, duration_s=0.5, extra=extra)
    from etv_hil.tools.runs.in_process import run_in_process

    for arith in ("c", "fixed"):
        run_in_process(scenario, tmp_path / arith, figures=False, arith=arith)
    assert (tmp_path / "c" / "signals.csv").read_bytes() == (tmp_path / "fixed" / "signals.csv").read_bytes()


@pytest.mark.slow
@needs_compiler
@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    controller=st.sampled_from(tuple(FFTC_VARIANTS)),
    periods=st.lists(
        st.tuples(*(st.integers(low, high) for low, high in RANGES.values())), min_size=1, max_size=60
    ),
)
def test_c_equals_python_on_any_short_sequence_hypothesis_finds(
    controller: str, periods: list[tuple[int, ...]]
) -> None:
    """Hypothesis leans to the ranges' ends and shrinks a difference to its shortest sequence."""
    count, _, _ = mismatches([np.array(periods, dtype=np.int32)], controller)
    assert count == 0
