"""A command imports what it runs: ``etv-hil --help`` none of the emulator, the hub neither the ECU nor
the DBC's tools, a node neither the figures, the run folder nor the web panel (the speed itself is
``etv-hil bench``'s ``cli_start_s``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator

import pytest
from etv_hil.ecu.calibration import shipped_calibration

from tests.conftest import etv_hil_process

PROBE = """
import json, sys
from etv_hil.tools.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
"""


def _imported(*arguments: str) -> set[str]:
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *arguments], capture_output=True, text=True, timeout=120, check=True
    )
    return set(json.loads(done.stderr.strip().splitlines()[-1]))


def test_the_overview_imports_none_of_the_emulator():
    imported = _imported("--help")
    assert not {"numpy", "can", "cantools", "importlib.metadata"} & imported
    assert not {name for name in imported if name.startswith("etv_hil.tools.cli.") and "parsing" not in name}


def test_the_version_is_still_the_installed_distributions():
    command = [sys.executable, "-m", "etv_hil.tools.entry", "--version"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.startswith("etv-hil ")


def test_the_hub_loads_no_ecu_law_calibration_or_scenario():
    imported = _imported("hub", "--help")
    assert not {"scipy", "pydantic", "matplotlib"} & imported
    # etv_hil.ecu.laws itself (the laws' names, for the options) but none of its modules
    unused = ("etv_hil.ecu.laws.", "etv_hil.ecu.calibration", "etv_hil.ecu.model")
    unused += ("etv_hil.tools.testbench.scenario",)
    assert not {name for name in imported if name.startswith(unused)}


@pytest.mark.parametrize("node", ["ecu", "plant", "hub"])
def test_a_node_loads_neither_figures_nor_the_run_folder_nor_the_panel(node):
    imported = _imported(node, "--help")
    assert not {"matplotlib", "tqdm", "starlette", "uvicorn", "etv_hil.tools.runs.folder"} & imported


def test_the_plant_loads_neither_the_ecu_nor_its_calibration():
    # (the scenario's DTC expectations name the ECU's diagnostic description: those it reads)
    imported = _imported("plant", "--help")
    ecu = ("etv_hil.ecu.calibration", "etv_hil.ecu.model", "etv_hil.ecu.laws.", "etv_hil.ecu.node")
    assert not {name for name in imported if name.startswith((*ecu, "etv_hil.ecu.xcp", "scipy"))}


def test_a_campaign_worker_draws_no_figure():
    # a worker imports the module of the task it runs (``execute``); the report is the parent's
    probe = "import sys; import etv_hil.tools.campaigns.execution; print('matplotlib' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stderr


# What a node has imported by the time it is on the bus: its ready line stops the probe, which then
# lists the modules loaded and the BLAS threads it was given.
READY_PROBE = """
import json, os, sys

class Watch:
    def __init__(self, out):
        self.out = out

    def write(self, text):
        if '"event": "ready"' in text:
            loaded = sorted(name for name, module in sys.modules.items() if module is not None)
            blas = os.environ.get("OPENBLAS_NUM_THREADS")
            self.out.write(json.dumps({"modules": loaded, "blas_threads": blas}) + "\\n")
            self.out.flush()
            os._exit(0)
        return self.out.write(text)

    def flush(self):
        self.out.flush()

sys.stdout = Watch(sys.stdout)
from etv_hil.tools.entry import main
sys.exit(main())
"""


def _ready(*arguments: str, environment: dict[str, str] | None = None) -> dict[str, object]:
    """What the node ``etv-hil ARGUMENTS`` (a command line of ``tools.runs.processes``) loaded before
    its ready line."""
    command = [sys.executable, "-c", READY_PROBE, *arguments, "--announce"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=180, env=environment)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def hub_bus() -> Iterator[list[str]]:
    """The bus options of a hub the ECU and the plant start on (the hub's ready line gives them)."""
    hub = etv_hil_process("hub", "--port", "0")
    try:
        assert hub.stdout is not None
        ready = json.loads(hub.stdout.readline())
        yield ["--interface", ready["interface"], "--channel", ready["channel"]]
    finally:
        hub.terminate()
        hub.wait(30)


def _ecu(bus: list[str]) -> list[str]:
    calibration = str(shipped_calibration("loh2013", 0.001))
    law = ["--controller", "fftc", "--arith", "fixed", "--calibration", calibration]
    return ["ecu", *law, "--mode", "lockstep", *bus, "--lock-to-sensor"]


def _plant(bus: list[str]) -> list[str]:
    return ["plant", "--mode", "lockstep", *bus]


HUB = ["hub", "--port", "0"]


def _names(report: dict[str, object], prefixes: tuple[str, ...]) -> set[str]:
    return {name for name in report["modules"] if name.startswith(prefixes)}  # type: ignore[union-attr]


@pytest.mark.slow
def test_the_ecu_on_the_bus_has_loaded_neither_the_plant_nor_the_bench_nor_mf4(hub_bus):
    report = _ready(*_ecu(hub_bus))
    plant = (
        "etv_hil.plant_emulator.emulator",
        "etv_hil.plant_emulator.node",
        "etv_hil.plant_emulator.physics",
    )
    assert not _names(
        report, (*plant, "etv_hil.tools.testbench", "etv_hil.tools.design", "asammdf", "pandas")
    )
    # what it runs, and checked before it runs it: its calibration and its law
    assert {"etv_hil.ecu.calibration", "etv_hil.ecu.laws.fftc_fixed", "etv_hil.ecu.node"} <= set(
        report["modules"]
    )


@pytest.mark.slow
def test_the_plant_on_the_bus_has_loaded_neither_the_ecu_nor_numpy_nor_mf4(hub_bus):
    report = _ready(*_plant(hub_bus))
    ecu = ("etv_hil.ecu.calibration", "etv_hil.ecu.model", "etv_hil.ecu.laws.", "etv_hil.ecu.node")
    # nor numpy: only the hub's own overflow handling uses it (tools.runtime.transports.etvhub)
    assert not _names(report, (*ecu, "etv_hil.ecu.xcp", "scipy", "numpy", "asammdf", "pandas"))
    assert "etv_hil.plant_emulator.node" in report["modules"]


@pytest.mark.slow
def test_the_hub_relaying_has_loaded_no_dbc_no_node_and_no_remote_server():
    report = _ready(*HUB)
    # etv_hil.ecu.laws itself (the arithmetics' names of the shared options), none of the ECU's modules
    ecu = ("etv_hil.ecu.laws.", "etv_hil.ecu.calibration", "etv_hil.ecu.model", "etv_hil.ecu.node")
    assert not _names(report, (*ecu, "cantools", "etv_hil.plant_emulator", "can_remote", "asammdf"))


@pytest.mark.slow
def test_a_node_hides_asammdf_even_with_the_mf4_extra_installed(hub_bus):
    # python-can's "import can" imports its MF4 module, which imports asammdf whenever it is
    # installed; a node writes no log file, so it never loads it
    pytest.importorskip("asammdf")
    assert not _names(_ready(*_plant(hub_bus)), ("asammdf", "pandas", "pyarrow"))


@pytest.mark.slow
def test_a_node_runs_blas_on_one_thread_unless_its_user_says_otherwise():
    assert _ready(*HUB)["blas_threads"] == "1"
    environment = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    assert _ready(*HUB, environment=environment)["blas_threads"] == "2"


def _mf4_writer_loaded(*arguments: str) -> bool:
    """Whether ``etv-hil ARGUMENTS`` (here with ``--help``: the command's modules, no run) has
    python-can's MF4 writer on asammdf."""
    probe = (
        "import sys; from etv_hil.tools.entry import main\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "import can.io.mf4; print(can.io.mf4.asammdf is not None)"
    )
    command = [sys.executable, "-c", probe, *arguments, "--help"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    return done.stdout.strip().splitlines()[-1] == "True"


@pytest.mark.slow  # asammdf's import alone takes 1-2 s
@pytest.mark.parametrize("log", ["mf4", "run.MF4", "/tmp/logs/can.mf4"])
def test_a_command_that_names_an_mf4_log_keeps_the_mf4_writer(log):
    # ``etv-hil run --log mf4`` writes an MF4 through python-can's writer on asammdf
    pytest.importorskip("asammdf")
    assert _mf4_writer_loaded("run", "--log", log)


@pytest.mark.parametrize("command", [["run", "--log", "asc"], ["demo"], ["campaign"]])
def test_a_command_that_names_no_mf4_does_not_load_asammdf(command):
    pytest.importorskip("asammdf")  # (without it, no command loads it)
    assert not _mf4_writer_loaded(*command)
