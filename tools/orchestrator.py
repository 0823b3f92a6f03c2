"""Running a scenario: the hub, the plant and ECU processes, the test bench, and the run folder.

``run_processes`` is what ``etv-hil demo`` and ``etv-hil run`` do: start the loopback hub, the ECU
process, the test bench (in this process) and the plant process, run the scenario in lockstep or
real time, stop everything, and write the run folder. ``run_in_process`` runs the same three nodes
in one thread on python-can's ``virtual`` bus, for tests and quick studies (lockstep only).

Run folder: ``can.blf``, ``signals.csv``, ``metrics.json``, ``figures/*.png``, ``scenario.toml``
and, for process runs, one log file per process.
"""

from __future__ import annotations

import contextlib
import json
import queue
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import can
import numpy as np

from dbc import choice_names
from tools.bench import TestBench
from tools.bus import BusSettings, open_bus
from tools.figures import write_figures
from tools.metrics import bang_bang_t90_s, fault_metrics, run_metrics
from tools.nodes import build_ecu, build_plant, node_statistics
from tools.recorder import write_csv
from tools.runtime import (
    DeadlockError,
    SchedulerStatistics,
    run_lockstep,
    run_lockstep_in_process,
    run_realtime,
)
from tools.scenario import Scenario

Progress = Callable[[int, int, TestBench], None]
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
STALL_TIMEOUT_S = 10.0
REACTION_GRACE_S = 0.2


class RunError(RuntimeError):
    """A run that could not complete; the message says which part failed and how."""


@dataclass
class RunResult:
    folder: Path
    metrics: dict[str, object]
    table: dict[str, np.ndarray]


def default_run_folder(scenario: Scenario) -> Path:
    return Path("runs") / f"{datetime.now():%Y%m%d-%H%M%S}-{scenario.name}"


def _bench_progress(progress: Progress | None, bench: TestBench) -> Callable[[object], None] | None:
    if progress is None:
        return None

    def on_step(node: object) -> None:
        if node is bench:
            progress(bench.step_index, bench.total_steps, bench)

    return on_step


def run_in_process(
    scenario: Scenario,
    out_dir: Path | None = None,
    controller: str | None = None,
    progress: Progress | None = None,
    figures: bool = True,
    arith: str | None = None,
) -> RunResult:
    """The whole loop in one thread on the python-can virtual bus, in lockstep."""
    controller = controller or scenario.controller
    arith = arith or scenario.arith
    folder = _prepare_folder(out_dir or default_run_folder(scenario), scenario)
    channel = f"etv-hil-{uuid.uuid4().hex}"
    plant = build_plant(scenario)
    ecu = build_ecu(controller, scenario.profile, scenario.control_period_s, arith=arith)
    bench = TestBench(scenario.reference, scenario.control_period_s, scenario.steps, folder / "can.blf")
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    started = time.perf_counter()
    try:
        run_lockstep_in_process(
            [(plant, buses[0]), (ecu, buses[1]), (bench, buses[2])],
            until=lambda: bench.finished,
            on_step=_bench_progress(progress, bench),
        )
    finally:
        for bus in buses:
            bus.shutdown()
        bench.recorder.close()
    wall_time = time.perf_counter() - started
    statistics = SchedulerStatistics(steps=ecu.step_index)
    return _finish(
        scenario,
        bench,
        "lockstep",
        controller,
        arith,
        node_statistics(ecu, statistics),
        node_statistics(plant, SchedulerStatistics(steps=plant.step_index)),
        folder,
        "virtual",
        wall_time,
        figures,
    )


class _Child:
    """A node process whose stdout carries JSON event lines."""

    def __init__(self, name: str, arguments: list[str], log_path: Path) -> None:
        self.name = name
        self._log = log_path.open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", *arguments],
            stdout=subprocess.PIPE,
            stderr=self._log,
            stdin=subprocess.DEVNULL,
            text=True,
        )
        self.events: queue.Queue[dict[str, object]] = queue.Queue()
        self.stopped: dict[str, object] | None = None
        self.died_on_its_own = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue
            if event.get("event") == "stopped":
                self.stopped = event
            self.events.put(event)

    def wait_ready(self, timeout_s: float) -> dict[str, object]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RunError(
                    f"{self.name} process exited with status {self.process.returncode} while starting"
                )
            try:
                event = self.events.get(timeout=0.1)
            except queue.Empty:
                continue
            if event.get("event") == "ready":
                return event
        raise RunError(f"{self.name} process did not get ready within {timeout_s:g} s")

    def stop(self) -> int:
        self.died_on_its_own = self.process.poll() is not None
        if not self.died_on_its_own:
            self.process.terminate()
        try:
            self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._reader.join(timeout=2)
        self._log.close()
        return self.process.returncode


def _bus_arguments(interface: str, channel: str) -> list[str]:
    return ["--interface", interface, "--channel", channel, "--announce"]


def run_processes(
    scenario: Scenario,
    mode: str = "lockstep",
    out_dir: Path | None = None,
    controller: str | None = None,
    progress: Progress | None = None,
    arith: str | None = None,
    on_started: Callable[[dict[str, int]], None] | None = None,
    transport: str = "etvhub",
    lock_to_sensor: bool = False,
) -> RunResult:
    """Hub, ECU and plant processes, the bench here; the ECU and plant talk only over CAN.

    If a process dies, the others are stopped, the log and the signals recorded so far are written
    (``metrics.json`` then says what failed) and ``RunError`` names the process and its exit status.
    ``on_started`` gets the process ids once all run (for fault-injection tests).
    """
    controller = controller or scenario.controller
    arith = arith or scenario.arith
    folder = _prepare_folder(out_dir or default_run_folder(scenario), scenario)
    scenario_path = Path(scenario.source) if Path(scenario.source).is_file() else folder / "scenario.toml"
    lockstep = mode == "lockstep"
    bench = TestBench(
        scenario.reference, scenario.control_period_s, scenario.steps, folder / "can.blf", lockstep=lockstep
    )
    children: list[_Child] = []
    stop = threading.Event()
    failure: list[str] = []

    def watch() -> None:
        while not stop.is_set():
            for child in children:
                code = child.process.poll()
                if code is not None:
                    failure.append(f"{child.name} process died with exit status {code}")
                    # Let the survivors show their reaction (limp-home, watchdog) in the log first.
                    time.sleep(REACTION_GRACE_S)
                    stop.set()
                    return
            time.sleep(0.05)

    bench_bus: can.BusABC | None = None
    started = time.perf_counter()
    try:
        # The hub gets a process of its own: it relays every frame to every node, and must not share
        # an interpreter lock with the bench's recorder.
        hub = _Child(
            "hub", ["hub", "--port", "0", "--transport", transport, "--announce"], folder / "hub.log"
        )
        children.append(hub)
        ready = hub.wait_ready(START_TIMEOUT_S)
        interface, channel = str(ready["interface"]), str(ready["channel"])
        common = [
            "--mode",
            mode,
            "--period",
            repr(scenario.control_period_s),
            *_bus_arguments(interface, channel),
        ]
        children.append(
            _Child(
                "ECU",
                ["ecu", "--controller", controller, "--arith", arith, "--profile", scenario.profile, *common]
                + (["--lock-to-sensor"] if lock_to_sensor else []),
                folder / "ecu.log",
            )
        )
        children[-1].wait_ready(START_TIMEOUT_S)
        bench_bus = open_bus(BusSettings(interface=interface, channel=channel))
        children.append(
            _Child("plant", ["plant", "--scenario", str(scenario_path), *common], folder / "plant.log")
        )
        children[-1].wait_ready(START_TIMEOUT_S)
        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        if on_started is not None:
            on_started({child.name: child.process.pid for child in children})
        on_step = _bench_progress(progress, bench)
        try:
            if lockstep:
                run_lockstep(bench_bus, bench, stop, on_step, stall_timeout_s=STALL_TIMEOUT_S)
            else:
                run_realtime(bench_bus, bench, scenario.control_period_s, stop, on_step)
        except DeadlockError as exc:
            failure.append(str(exc))
        except Exception as exc:  # the bus to a dead hub fails in backend-specific ways
            failure.append(f"the bench lost the bus ({type(exc).__name__}: {exc})")
    finally:
        stop.set()
        if bench_bus is not None:
            _shutdown_quietly(bench_bus)
        bench.recorder.close()
        statuses = {child.name: child.stop() for child in reversed(children)}
    wall_time = time.perf_counter() - started
    if failure:
        # A process that died is the cause, not the bus errors it left behind; the hub, started
        # first, takes the others with it, so the first in start order is named.
        dead = [child for child in children if child.died_on_its_own]
        cause = (
            f"{dead[0].name} process died with exit status {statuses[dead[0].name]}" if dead else failure[0]
        )
        _write_partial(scenario, bench, mode, folder, cause, statuses)
        raise RunError(f"{cause}; the log and the signals up to there are in {folder}")
    bad = {name: code for name, code in statuses.items() if code != 0}
    if bad:
        raise RunError(f"processes exited abnormally: {bad}; logs in {folder}")
    ecu_stats = (children[1].stopped or {}).get("statistics", {})
    plant_stats = (children[2].stopped or {}).get("statistics", {})
    result = _finish(
        scenario,
        bench,
        mode,
        controller,
        arith,
        ecu_stats,
        plant_stats,
        folder,
        f"{transport} hub",
        wall_time,
        figures=True,  # type: ignore[arg-type]
    )
    result.metrics["process_statistics"] = {
        child.name: (child.stopped or {}).get("statistics") for child in children
    }
    (folder / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
    return result


def _shutdown_quietly(bus: can.BusABC) -> None:
    """A bus whose peer is gone may fail to say goodbye; nothing is lost by that. The base class
    then still marks it shut down, so that it does not try again when collected."""
    try:
        bus.shutdown()
    except Exception:  # backend-specific: OSError, BrokenPipeError, the remote client's own errors
        with contextlib.suppress(Exception):
            can.BusABC.shutdown(bus)


def _write_partial(
    scenario: Scenario, bench: TestBench, mode: str, folder: Path, failure: str, statuses: dict[str, int]
) -> None:
    table = bench.recorder.table(lockstep=mode == "lockstep", max_steps=scenario.steps)
    write_csv(table, folder / "signals.csv")
    metrics = {
        "scenario": scenario.name,
        "mode": mode,
        "failure": failure,
        "exit_status": statuses,
        "steps_recorded": len(table["time_s"]),
    }
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")


def _prepare_folder(folder: Path, scenario: Scenario) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scenario.toml").write_text(scenario.text)
    return folder


def _finish(
    scenario: Scenario,
    bench: TestBench,
    mode: str,
    controller: str,
    arith: str,
    ecu_stats: dict[str, object],
    plant_stats: dict[str, object],
    folder: Path,
    transport: str,
    wall_time_s: float,
    figures: bool,
) -> RunResult:
    table = bench.recorder.table(lockstep=mode == "lockstep", max_steps=scenario.steps)
    write_csv(table, folder / "signals.csv")
    tracking = run_metrics(table, scenario.settle_window_s)
    parameters = scenario.plant_parameters()
    for step in tracking["steps"]:  # type: ignore[union-attr]
        limit = bang_bang_t90_s(
            parameters, scenario.friction, step["from_rad"], step["to_rad"], scenario.control_period_s
        )
        step["bang_bang_t90_s"] = limit
        step["t90_vs_bang_bang"] = step["t90_s"] / limit if step["t90_s"] and limit else None
    accommodated = choice_names(bench.com.database, "ECU_Status", "OperatingMode")["FaultAccommodated"]
    rejected = ecu_stats.get("frames_rejected", {})
    metrics: dict[str, object] = {
        "scenario": scenario.name,
        "controller": controller,
        "arith": arith,
        "mode": mode,
        "transport": transport,
        "profile": scenario.profile,
        "control_period_s": scenario.control_period_s,
        "duration_s": scenario.duration_s,
        "steps_recorded": len(table["time_s"]),
        **tracking,
        **fault_metrics(table, scenario.settle_window_s, accommodated),
        "deadline_misses": int(ecu_stats.get("deadline_misses", 0)),  # type: ignore[arg-type]
        "frames_rx": int(ecu_stats.get("frames_rx", 0)),  # type: ignore[arg-type]
        "frames_rejected": sum(rejected.values()) if isinstance(rejected, dict) else 0,
        "frames_rejected_by_reason": rejected,
        "plant_frames_rejected_by_reason": plant_stats.get("frames_rejected", {}),
        "wall_time_s": wall_time_s,
        "realtime_factor": scenario.duration_s / wall_time_s if wall_time_s > 0 else None,
    }
    (folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if figures:
        write_figures(table, folder / "figures", f"{scenario.name} / {controller} ({arith}) / {mode}")
    return RunResult(folder, metrics, table)
