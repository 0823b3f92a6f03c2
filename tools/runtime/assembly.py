"""Putting the nodes together, and running one node as a process on any bus.

The plant is built from a scenario (what the throttle is); the ECU from its calibration alone (which
calibration it runs), as a real ECU is flashed with a data set and knows nothing of the part.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import can
from etv_hil.dbc import acceptance_filters
from etv_hil.tools.runtime.bus import HUB_WAIT_S, BusOpenError, BusSettings, bus_name, open_bus
from etv_hil.tools.runtime.interruption import SIGNALS, StopRequest
from etv_hil.tools.runtime.schedulers import SchedulerStatistics, run_locked, run_lockstep, run_realtime
from etv_hil.tools.runtime.timing import MODES as MODES
from etv_hil.tools.runtime.timing import CpuMeter

if TYPE_CHECKING:  # each node's modules are imported by its build_*: a plant process loads none of the
    # ECU's, an ECU process none of the plant's
    from etv_hil.ecu.calibration import EcuCalibration
    from etv_hil.ecu.node import EcuNode
    from etv_hil.plant_emulator.node import PlantNode
    from etv_hil.tools.testbench.scenario import Scenario


def build_plant(scenario: Scenario) -> PlantNode:
    from etv_hil.plant_emulator.emulator import ThrottleEmulator
    from etv_hil.plant_emulator.node import PlantNode

    emulator = ThrottleEmulator(
        scenario.plant_parameters(),
        scenario.control_period_s,
        friction=scenario.friction,  # type: ignore[arg-type]
        substep_rate_hz=scenario.substep_rate_hz,
        initial_angle_rad=scenario.initial_angle_rad,
        seed=scenario.seed,
        tps_noise_counts=scenario.tps_noise_counts,
        current_noise_a=scenario.current_noise_a,
        schedule=list(scenario.faults),
    )
    return PlantNode(emulator)


def build_ecu(
    calibration: EcuCalibration,
    controller: str,
    arith: str = "fixed",
    wait_for_setpoint: bool = True,
    nvm_path: Path | None = None,
    xcp_fd: bool = False,
) -> EcuNode:
    """The ECU running ``controller`` on ``calibration``, with its diagnostics (its DTC memory kept
    in ``nvm_path``, or in RAM only) and its XCP slave (on CAN FD with ``xcp_fd``); it knows nothing
    of the plant it drives."""
    identity = {
        "calibration_identity": Path(calibration.source).name,
        "calibration_sha256": bytes.fromhex(calibration.sha256),
    }
    from etv_hil.ecu.application import build_control_task
    from etv_hil.ecu.diagnostics.stack import EcuDiagnostics
    from etv_hil.ecu.node import EcuNode
    from etv_hil.ecu.xcp.stack import EcuXcp

    diagnostics = EcuDiagnostics(calibration.period_s, identity, nvm_path)
    task = build_control_task(calibration, controller, arith)
    return EcuNode(task, wait_for_setpoint, diagnostics, EcuXcp(calibration, fd=xcp_fd))


def node_statistics(node: EcuNode | PlantNode, scheduler: SchedulerStatistics) -> dict[str, object]:
    return scheduler.to_json() | node.statistics()


def serve(
    name: str,
    node: EcuNode | PlantNode,
    settings: BusSettings,
    mode: str,
    period_s: float,
    announce: bool,
    out: TextIO = sys.stdout,
    locked: bool = False,
    hub_wait_s: float = HUB_WAIT_S,
) -> dict[str, object]:
    """Run one node until SIGINT, SIGTERM or SIGHUP; with ``announce``, JSON ready/stopped lines go
    to ``out``. A hub not there yet is waited for, up to ``hub_wait_s`` (one line says so)."""
    stop = StopRequest()  # set by a signal handler: no lock (interruption.StopRequest)

    def request_stop(signum: int, _frame: object) -> None:
        stop.set()

    previous = {s: signal.signal(s, request_stop) for s in SIGNALS}
    where = bus_name(settings)

    def waiting(line: str) -> None:
        print(f"etv-hil {name}: {line}", file=sys.stderr, flush=True)

    bus = open_bus(settings, wait_s=hub_wait_s, waiting=waiting, cancelled=stop.is_set)
    bus.set_filters(acceptance_filters())
    cpu = CpuMeter()
    scheduler_name = (
        mode if mode == "lockstep" else f"{mode} ({'locked to TB_Sensors' if locked else 'own clock'})"
    )
    try:
        if announce:
            ready = {"event": "ready", "node": name, "bus": where, "channel": bus.channel_info}
            print(json.dumps(ready), file=out, flush=True)
        else:
            # The interface and channel as resolved (options, config file, environment): a
            # backend's own channel_info may say no more than "unknown".
            print(f"etv-hil {name}: {scheduler_name} on {where}; Ctrl-C to stop", file=sys.stderr, flush=True)
        try:
            if mode == "lockstep":
                scheduler = run_lockstep(bus, node, stop)
            elif locked:
                scheduler = run_locked(bus, node, period_s, stop)
            else:
                scheduler = run_realtime(bus, node, period_s, stop)
        except (can.CanError, OSError) as exc:
            raise BusOpenError(f"{name}: lost the CAN bus ({where}): {exc}") from None
    finally:
        with contextlib.suppress(can.CanError, OSError):
            bus.shutdown()
        close = getattr(node, "close", None)  # the ECU writes its NVM
        if close is not None:
            close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    statistics = node_statistics(node, scheduler) | cpu.summary() | {"scheduler": scheduler_name}
    if announce:
        print(json.dumps({"event": "stopped", "node": name, "statistics": statistics}), file=out, flush=True)
    return statistics
