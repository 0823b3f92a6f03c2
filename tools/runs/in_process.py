"""The whole loop in one thread on an in-process bus, in lockstep: tests, studies and campaigns.

The same three nodes as a process run (``tools.runs.processes``), stepped by
``run_lockstep_in_process``; the signals are the same as across processes (a test checks it).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

from etv_hil.ecu.calibration import EcuCalibration
from etv_hil.tools.design.store import scenario_calibration
from etv_hil.tools.runs.folder import (
    Progress,
    RunResult,
    RunTimeoutError,
    bench_progress,
    default_run_folder,
    finish,
    prepare_folder,
    recording_bench,
)
from etv_hil.tools.runtime import interruption
from etv_hil.tools.runtime.assembly import build_ecu, build_plant, node_statistics
from etv_hil.tools.runtime.bus import BusSettings, in_process_buses
from etv_hil.tools.runtime.schedulers import SchedulerStatistics, run_lockstep_in_process
from etv_hil.tools.testbench.scenario import Scenario

if TYPE_CHECKING:
    from etv_hil.ecu.node import EcuNode
    from etv_hil.plant_emulator.node import PlantNode
    from etv_hil.tools.testbench.node import TestBench


def compile_loop(plant: PlantNode, ecu: EcuNode, bench: TestBench) -> None:
    """What ``--arith c`` compiles besides the law (``tools.runs.compiled``): the plant period and
    the COM layers' checks and packing of the three nodes."""
    from etv_hil.tools.runs.compiled import compile_com, compiled_emulator

    plant.emulator = compiled_emulator(plant.emulator)  # type: ignore[assignment]
    for com in (plant.com, ecu.com.com, bench.com):
        compile_com(com)


def run_in_process(
    scenario: Scenario,
    out_dir: Path | None = None,
    controller: str | None = None,
    progress: Progress | None = None,
    figures: bool = True,
    arith: str | None = None,
    calibration: EcuCalibration | None = None,
    timeout_s: float | None = None,
    bus: BusSettings | None = None,
) -> RunResult:
    """The whole loop in one thread on the lean in-process bus (``transports.direct``), in lockstep.

    ``calibration`` is the ECU's; by default the scenario's (``[ecu]``, else the plant profile's
    nominal calibration at the scenario's period). ``timeout_s``: a run still going after that much
    wall time stops on a full step, writes its folder as it stands and raises ``RunTimeoutError``
    (checked between steps, so it works in any thread: a campaign's pool or a Dask worker).
    ``bus``: python-can's virtual bus of that channel instead of the lean one (``in_process_buses``):
    the same files byte for byte, and python-can code of this process on that channel joins the
    loop."""
    controller = controller or scenario.controller
    arith = arith or scenario.arith
    calibration = calibration or scenario_calibration(scenario)[1]
    folder = prepare_folder(out_dir or default_run_folder(scenario), scenario)
    plant = build_plant(scenario)
    ecu = build_ecu(calibration, controller, arith)
    bench, recording = recording_bench(scenario, calibration, folder, lockstep=True)
    if arith == "c":
        compile_loop(plant, ecu, bench)
    buses, transport, foreign_wait_s = in_process_buses(bus, 3)
    started = time.perf_counter()
    deadline = math.inf if timeout_s is None else started + timeout_s
    try:
        # A signal stops the run between two rounds of steps; the folder is then written as it stands.
        with interruption.graceful():
            run_lockstep_in_process(
                [(plant, buses[0]), (ecu, buses[1]), (bench, buses[2])],
                until=lambda: bench.finished or interruption.requested() or time.perf_counter() > deadline,
                on_step=bench_progress(progress, bench),
                foreign_wait_s=foreign_wait_s,
            )
    finally:
        for bus in buses:
            bus.shutdown()
        bench.recorder.close()
    wall_time = time.perf_counter() - started
    timed_out = not bench.finished and not interruption.requested()
    result = finish(
        scenario,
        calibration,
        bench,
        recording,
        "lockstep",
        controller,
        arith,
        node_statistics(ecu, SchedulerStatistics(steps=ecu.step_index)),
        node_statistics(plant, SchedulerStatistics(steps=plant.step_index)),
        folder,
        transport,
        wall_time,
        figures,
        interrupted="timeout" if timed_out else interruption.signal_name(),
    )
    interruption.raise_if_requested(
        f"the run up to {bench.step_index * scenario.control_period_s:.3f} s is in {folder}"
    )
    if timed_out:
        raise RunTimeoutError(
            f"exceeded its {timeout_s:g} s timeout at {bench.step_index * scenario.control_period_s:.3f} s "
            f"of {scenario.duration_s:g} s; the run so far is in {folder}"
        )
    return result
