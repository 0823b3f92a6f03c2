"""A run's files do not change when the loop gets faster: signals.csv, can.blf and metrics.json of a
few shipped scenarios (cut short) match, byte for byte, the files main recorded before the recorder
and the run folder were moved off the hot path (``RECORDED``: their SHA-256).

metrics.json is compared without what differs between two runs of the same code: the wall time, the
real-time factor derived from it and the calibration file's path (the checkout's location).

The compiled loop of ``--arith c`` (``tools.runs.compiled``) writes the Python loop's signals.csv and
can.blf: against the digests recorded here, and against the Python loop on every shipped scenario
and every fault kind (paper-c, in the fast suite, runs it too).

When a change of behaviour is intended, the digests are recorded again with
``python -m tests.test_run_files`` and the change says why.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import pytest
from etv_hil.plant_emulator.faults import ScheduledFault
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.testbench.scenario import SCENARIO_DIR, Scenario, builtin_scenario

CASES: dict[str, tuple[str, float, str | None, str | None]] = {
    # case: (shipped scenario, duration_s, controller, arith)
    "paper-fixed": ("paper", 1.5, None, "fixed"),
    "paper-c": ("paper", 1.5, None, "c"),
    "paper-pid": ("paper", 1.2, "pid", None),
    "effectiveness": ("effectiveness", 1.5, None, None),
    "faults-negative": ("faults-negative", 1.2, None, None),
    "period-2ms": ("period-2ms", 2.5, None, None),
}
FILES = ("signals.csv", "can.blf", "metrics.json")
VOLATILE_METRICS = ("wall_time_s", "realtime_factor")

RECORDED: dict[str, dict[str, str]] = {
    "effectiveness": {
        "signals.csv": "a65328d74e1494754732cbbad676752d39bf3006a739ebacf2c8b72a5eb860c2",
        "can.blf": "9bbc9f10533a9d56e8ad18bdcfb994d3e12431cd8741aa38212898b83ea13a02",
        "metrics.json": "2763739c2154800138d24cce588256c75bd47ee85ff021ecd8a864b8ba3177b7",
    },
    "faults-negative": {
        "signals.csv": "d6f17bfc8c3e822c4149e07fd177470854bbd9fb9e40f0610cdec4c1a34eee55",
        "can.blf": "ba2e6489fb23722a55dff70e8da9faf50b55fa8d97904f1268fbc20d3b74bc8e",
        "metrics.json": "423392827db702e75864396fae0b433bbfe8e08d94e716f0db39b191b8d1cc3e",
    },
    "paper-c": {
        "signals.csv": "c1b77afa9734a9a2b617199398cea4f9de4f294121eb6d6f1f29cc62c72397b8",
        "can.blf": "a8525d23fa88ce757fa4a5c90e0e2c7b903f5fb5d95c3d6b2fa7557d28c9406e",
        "metrics.json": "92d71cea12c4b5b84661a75eedb562315c5c9a6e035567611bdbab1eeba8d40b",
    },
    "paper-fixed": {
        "signals.csv": "c1b77afa9734a9a2b617199398cea4f9de4f294121eb6d6f1f29cc62c72397b8",
        "can.blf": "a8525d23fa88ce757fa4a5c90e0e2c7b903f5fb5d95c3d6b2fa7557d28c9406e",
        "metrics.json": "c6e46d9ad282ce5b2b17f326d97185915ebcdd0175d15516acd9c546aa996a28",
    },
    "paper-pid": {
        "signals.csv": "511b5c1df8fec9b22c8b1a12459fcc132c9492d9d7494a12a6850d10a7a7ea15",
        "can.blf": "86e141f97f793a56d5b08184c5ab39441a42dea08c612bf3f7c4750ba3b0a053",
        "metrics.json": "d5df86d6a27e491aea00f14fb47edce2cb4f46d32587a04ab3b47d35a1eb29d0",
    },
    "period-2ms": {
        "signals.csv": "15e784c385aa4b70b7422888e83cc7bfac8b126c5147303631088c8699f9584c",
        "can.blf": "8ebeae6313a15c0503f46646f87a5420989de8214118d373fc227c2bf1e4b7ce",
        "metrics.json": "0b58cca9209a2674d78679da5c1d13c3417bd9dc2bfba2ad96587338ea2455a5",
    },
}
"""Recorded on main at d8a5091, before the change."""


def _digest(path: Path) -> str:
    data = path.read_bytes()
    if path.name == "metrics.json":
        metrics = json.loads(data)
        for key in VOLATILE_METRICS:
            metrics.pop(key)
        metrics["ecu"]["calibration"] = Path(metrics["ecu"]["calibration"]).name
        data = json.dumps(metrics, indent=2).encode()
    return hashlib.sha256(data).hexdigest()


def record(case: str, folder: Path) -> dict[str, str]:
    """Run ``case`` in process into ``folder``; the digests of its files."""
    name, duration_s, controller, arith = CASES[case]
    scenario = dataclasses.replace(builtin_scenario(name), duration_s=duration_s)
    run_in_process(scenario, folder, controller=controller, arith=arith, figures=False)
    return {file: _digest(folder / file) for file in FILES}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_run_writes_the_same_files_as_before_the_loop_was_made_faster(case, tmp_path):
    assert record(case, tmp_path) == RECORDED[case]


PYTHON_REFERENCE_FILES = ("signals.csv", "can.blf")
"""What the compiled loop (``--arith c``: ``tools.runs.compiled``) writes as the Python loop does;
metrics.json differs in the arithmetic it names."""


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", sorted(c for c, (_, _, controller, _) in CASES.items() if controller is None)
)
def test_the_compiled_loop_writes_the_signals_and_the_can_log_of_the_python_loop(case, tmp_path):
    """With ``--arith c`` the plant period and the COM layers run in C: the files are the ones the
    Python loop recorded (paper-c's digests are paper-fixed's)."""
    name, duration_s, _, _ = CASES[case]
    scenario = dataclasses.replace(builtin_scenario(name), duration_s=duration_s)
    run_in_process(scenario, tmp_path, arith="c", figures=False)
    digests = {file: _digest(tmp_path / file) for file in PYTHON_REFERENCE_FILES}
    assert digests == {file: RECORDED[case][file] for file in PYTHON_REFERENCE_FILES}


def _both_loops(scenario: Scenario, folder: Path) -> dict[str, tuple[bytes, bytes]]:
    """The files of the Python loop (fixed point) and of the compiled loop (``--arith c``)."""
    run_in_process(scenario, folder / "python", arith="fixed", figures=False)
    run_in_process(scenario, folder / "compiled", arith="c", figures=False)
    return {
        file: ((folder / "python" / file).read_bytes(), (folder / "compiled" / file).read_bytes())
        for file in PYTHON_REFERENCE_FILES
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
def test_every_shipped_scenario_gives_the_same_files_on_the_compiled_loop(name, tmp_path):
    scenario = dataclasses.replace(builtin_scenario(name), duration_s=1.0)
    for file, (python, compiled) in _both_loops(scenario, tmp_path).items():
        assert compiled == python, f"{name}: {file}"


@pytest.mark.slow
def test_every_fault_kind_gives_the_same_files_on_the_compiled_loop(tmp_path):
    """The sensor and mechanical faults no shipped scenario has: the ECU's DTCs, limp-home and
    status frames follow from the same readings."""
    schedule = (
        ScheduledFault("ActuatorEffectiveness", 0.1, 0.4, 0.4),
        ScheduledFault("StuckPlate", 0.45, 0.6),
        ScheduledFault("TPS2Offset", 0.65, 0.8, 0.3),
        ScheduledFault("TPS1Offset", 0.7, 0.9, -0.2),
        ScheduledFault("TPS1Open", 1.0, 1.1),
    )
    scenario = dataclasses.replace(builtin_scenario("paper"), duration_s=1.3, faults=schedule)
    for file, (python, compiled) in _both_loops(scenario, tmp_path).items():
        assert compiled == python, file


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as temporary:
        digests = {case: record(case, Path(temporary) / case) for case in sorted(CASES)}
    print(json.dumps(digests, indent=4))
