"""Putting the nodes together from a scenario, and running one node as a process on any bus."""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from typing import TextIO

import can

from ecu.controllers import build_control_task
from ecu.node import EcuNode
from plant_emulator.emulator import ThrottleEmulator
from plant_emulator.node import PlantNode
from plant_emulator.profiles import get_profile
from tools.bus import BusOpenError, BusSettings, open_bus
from tools.runtime import SchedulerStatistics, run_locked, run_lockstep, run_realtime
from tools.scenario import Scenario

MODES = ("lockstep", "realtime")


def build_plant(scenario: Scenario) -> PlantNode:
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
    controller: str, profile: str, period_s: float, wait_for_setpoint: bool = True, arith: str = "fixed"
) -> EcuNode:
    """The ECU calibrated for the nominal throttle of ``profile``; it does not know a scenario's overrides."""
    return EcuNode(build_control_task(controller, get_profile(profile), period_s, arith), wait_for_setpoint)


def node_statistics(node: EcuNode | PlantNode, scheduler: SchedulerStatistics) -> dict[str, object]:
    return {
        "steps": scheduler.steps,
        "deadline_misses": scheduler.deadline_misses,
        "max_lateness_s": scheduler.max_lateness_s,
        **node.statistics(),
    }


def _cpu_fraction(wall_start: float, cpu_start: float) -> dict[str, float]:
    wall = time.perf_counter() - wall_start
    return {
        "wall_s": wall,
        "cpu_fraction_of_core": (time.process_time() - cpu_start) / wall if wall > 0 else 0.0,
    }


def serve(
    name: str,
    node: EcuNode | PlantNode,
    settings: BusSettings,
    mode: str,
    period_s: float,
    announce: bool,
    out: TextIO = sys.stdout,
    locked: bool = False,
) -> dict[str, object]:
    """Run one node until SIGINT/SIGTERM; with ``announce``, JSON ready/stopped lines go to ``out``."""
    stop = threading.Event()

    def request_stop(signum: int, _frame: object) -> None:
        stop.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    bus = open_bus(settings)
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    try:
        if announce:
            print(
                json.dumps({"event": "ready", "node": name, "channel": bus.channel_info}),
                file=out,
                flush=True,
            )
        else:
            print(
                f"etv-hil {name}: {mode} on {bus.channel_info}; Ctrl-C to stop", file=sys.stderr, flush=True
            )
        try:
            if mode == "lockstep":
                scheduler = run_lockstep(bus, node, stop)
            elif locked:
                scheduler = run_locked(bus, node, period_s, stop)
            else:
                scheduler = run_realtime(bus, node, period_s, stop)
        except (can.CanError, OSError) as exc:
            raise BusOpenError(f"{name}: lost the CAN bus ({bus.channel_info}): {exc}") from None
    finally:
        with contextlib.suppress(can.CanError, OSError):
            bus.shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    statistics = node_statistics(node, scheduler) | _cpu_fraction(wall_start, cpu_start)
    if announce:
        print(json.dumps({"event": "stopped", "node": name, "statistics": statistics}), file=out, flush=True)
    return statistics
