"""A scenario across processes: the hub, the ECU and the plant as processes, the bench here.

``run_processes`` is what ``etv-hil demo`` and ``etv-hil run`` do: start the loopback hub, the ECU
process, the test bench (in this process) and the plant process, run the scenario in lockstep or
real time, stop everything, and write the run folder (``tools.runs.folder``). The ECU and the plant
talk only over CAN; the ECU process runs the calibration file it is given.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
from cantools.database import Database
from etv_hil.dbc import acceptance_filters, choice_names, rx_timeout_steps
from etv_hil.ecu.files import write_output
from etv_hil.tools.design.store import scenario_calibration
from etv_hil.tools.runs.folder import (
    Progress,
    RunError,
    RunResult,
    bench_progress,
    default_run_folder,
    finish,
    prepare_folder,
    recording_bench,
    write_partial,
)
from etv_hil.tools.runtime import interruption
from etv_hil.tools.runtime.bus import BusSettings, bus_name, discard_buffered, node_arguments, open_bus
from etv_hil.tools.runtime.schedulers import (
    DeadlockError,
    SchedulerStatistics,
    run_lockstep,
    run_realtime,
)
from etv_hil.tools.testbench.scenario import Scenario, scenario_json

START_TIMEOUT_S = 30.0
SCENARIO_JSON = "scenario.json"
STOP_TIMEOUT_S = 10.0
STALL_TIMEOUT_S = 10.0
REACTION_GRACE_S = 0.2
SELF_EXIT_GRACE_S = 5.0
"""How long the survivors of a dead hub get to notice and exit on their own, so that their exit
status is theirs ("lost the CAN bus"), not the orchestrator's SIGTERM."""


class NodeProcess:
    """A node (or hub) process of ``etv-hil``, whose stdout carries JSON event lines.

    It runs in a process group of its own (a terminal's Ctrl-C reaches the orchestrator, which stops
    the children in order) and dies with the orchestrator (``interruption.die_with_parent``)."""

    def __init__(self, name: str, arguments: list[str], log_path: Path) -> None:
        self.name = name
        self._log = log_path.open("w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "etv_hil.tools", *arguments],
            stdout=subprocess.PIPE,
            stderr=self._log,
            stdin=subprocess.DEVNULL,
            text=True,
            process_group=0,
            env=interruption.child_environment(),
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

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> dict[str, object]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            interruption.raise_if_requested(f"while {self.name} was starting")
            if self.process.poll() is not None:
                raise RunError(
                    f"{self.name} process exited with status {self.process.returncode} while starting"
                    f"{self._last_log_line()}"
                )
            try:
                event = self.events.get(timeout=0.1)
            except queue.Empty:
                continue
            if event.get("event") == "ready":
                return event
        raise RunError(f"{self.name} process did not get ready within {timeout_s:g} s")

    def _last_log_line(self) -> str:
        """``: <its last line of stderr>`` (the reason a node gives), or nothing."""
        self._log.flush()
        try:
            lines = [line for line in Path(self._log.name).read_text(errors="replace").splitlines() if line]
        except OSError:
            return ""
        return f": {lines[-1]}" if lines else ""

    def stop(self, grace_s: float = 0.0) -> int:
        """Stop the process (after ``grace_s`` to exit on its own) and its group; its exit status."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=grace_s)
        self.died_on_its_own = self.process.poll() is not None
        if not self.died_on_its_own:
            self._signal_group(signal.SIGTERM)
        try:
            self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._signal_group(signal.SIGKILL)
            self.process.wait()
        self._reader.join(timeout=2)
        self._log.close()
        return self.process.returncode

    def _signal_group(self, signum: int) -> None:
        # The group is the child's own (process_group=0): whatever it started goes with it.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signum)


NVM_FILE = "ecu-nvm.json"
"""The ECU's NVM file in a run folder (its DTC memory)."""


def node_options(mode: str, bus: BusSettings) -> list[str]:
    """The options every node process of a run gets: its scheduler, its bus, its ready line."""
    return ["--mode", mode, *node_arguments(bus), "--announce"]


def ecu_arguments(
    controller: str, arith: str, calibration_path: Path, common: list[str], lock_to_sensor: bool
) -> list[str]:
    """The ECU's command line in a run (without its NVM file, which is the run folder's)."""
    arguments = ["ecu", "--controller", controller, "--arith", arith, "--calibration", str(calibration_path)]
    return [*arguments, *common, "--lock-to-sensor" if lock_to_sensor else "--own-clock"]


def plant_arguments(scenario_json: Path, common: list[str]) -> list[str]:
    """The plant's command line in a run: the scenario whole, parsed once (``SCENARIO_JSON``)."""
    return ["plant", "--scenario-json", str(scenario_json), *common]


def start_nodes(
    children: list[NodeProcess],
    scenario: Scenario,
    folder: Path,
    mode: str,
    controller: str,
    arith: str,
    calibration_path: Path,
    bus: BusSettings | None,
    transport: str = "etvhub",
    external: frozenset[str] = frozenset(),
    lock_to_sensor: bool = True,
    nvm_path: Path | None = None,
) -> tuple[can.BusABC, str]:
    """Start the hub (without ``bus``), the ECU and the plant processes that are not ``external``,
    appending each to ``children`` as it starts (so that a failure stops those already running),
    and open the bench's bus before the plant sends its first frame. The bench's bus and where the
    nodes meet (for the run's summary). The ECU keeps its NVM in ``nvm_path`` (default: the run
    folder's ``ecu-nvm.json``). The plant gets the scenario whole (``scenario.json``: parsed once,
    without its faults when the bench applies them by frames), the ECU its calibration, which
    carries the period."""
    where = f"{transport} hub"
    if bus is None:
        # The hub gets a process of its own: it relays every frame to every node, and must
        # not share an interpreter lock with the bench's recorder.
        arguments = ["hub", "--port", "0", "--transport", transport, "--announce"]
        hub = NodeProcess("hub", arguments, folder / "hub.log")
        children.append(hub)
        ready = hub.wait_ready()
        bus = BusSettings(interface=str(ready["interface"]), channel=str(ready["channel"]))
    else:
        where = bus_name(bus)
    common = node_options(mode, bus)
    if "ecu" not in external:
        arguments = ecu_arguments(controller, arith, calibration_path, common, lock_to_sensor)
        arguments += ["--nvm", str(nvm_path or folder / NVM_FILE)]
        children.append(NodeProcess("ECU", arguments, folder / "ecu.log"))
        children[-1].wait_ready()
    bench_bus = open_bus(bus)
    bench_bus.set_filters(acceptance_filters())
    if "plant" not in external:
        # With an external ECU the bench applies the faults by frames, not the plant's clock.
        plant_scenario = dataclasses.replace(scenario, faults=()) if external else scenario
        write_output(folder / SCENARIO_JSON, scenario_json(plant_scenario))
        try:
            children.append(
                NodeProcess("plant", plant_arguments(folder / SCENARIO_JSON, common), folder / "plant.log")
            )
            children[-1].wait_ready()
        except BaseException:
            _shutdown_quietly(bench_bus)
            raise
    return bench_bus, where


DISCARD_LIMIT_S = 1.0
"""The bench drops the frames that reached it while the plant started (seconds of them in real
time): they precede the run. Taken through the run's loop they held the bench's first step back by
hundreds of periods, which it then skipped: an external-ECU run sent one setpoint in all."""


def run_processes(
    scenario: Scenario,
    mode: str = "lockstep",
    out_dir: Path | None = None,
    controller: str | None = None,
    progress: Progress | None = None,
    arith: str | None = None,
    on_started: Callable[[dict[str, int]], None] | None = None,
    transport: str = "etvhub",
    lock_to_sensor: bool = True,
    calibration_path: Path | None = None,
    bus: BusSettings | None = None,
    external: frozenset[str] = frozenset(),
) -> RunResult:
    """Hub, ECU and plant processes, the bench here; the ECU and plant talk only over CAN.

    ``bus`` puts the nodes on a bus of the user's (any python-can interface) instead of a hub of
    ``transport`` started here. ``external`` names the nodes that are already on that bus, real
    or started by hand (``"ecu"``, ``"plant"``, both for a bench alone): they are not started, no
    hub is (without ``bus`` the nodes meet on the default etvhub channel), the run is real time and
    the bench applies the scenario's faults by ``Bench_FaultInject`` frames
    (``tools.runs.folder.recording_bench``).

    The ECU process runs ``calibration_path`` (default: the scenario's calibration, see
    ``tools.design.store.scenario_calibration``), resolved here once so that a calibration designed on
    first use is designed once.

    If a process dies, the others are stopped, the log and the signals recorded so far are written
    (``metrics.json`` then says what failed) and ``RunError`` names the process and its exit status.
    ``on_started`` gets the process ids once all run (for fault-injection tests).
    """
    run = _ProcessRun(scenario, mode, out_dir, controller, arith, calibration_path, bus, external)
    with interruption.graceful():
        run.execute(progress, on_started, transport, lock_to_sensor)
    run.raise_failure()
    return run.collect()


class _ProcessRun:
    """One run of ``run_processes``: the children started, the bench stepped, the children
    stopped (``execute``), what failed said (``raise_failure``), the run folder finished (``collect``)."""

    def __init__(
        self,
        scenario: Scenario,
        mode: str,
        out_dir: Path | None,
        controller: str | None,
        arith: str | None,
        calibration_path: Path | None,
        bus: BusSettings | None,
        external: frozenset[str],
    ) -> None:
        self.scenario = scenario
        self.mode = mode
        self.controller = controller or scenario.controller
        self.arith = arith or scenario.arith
        self.calibration_path, self.calibration = scenario_calibration(scenario, calibration_path)
        self.folder = prepare_folder(out_dir or default_run_folder(scenario), scenario)
        self.lockstep = mode == "lockstep"
        if external and self.lockstep:
            raise RunError("a run with an external node runs in real time (--mode realtime)")
        self.bus = BusSettings() if external and bus is None else bus
        self.external = external
        self.bench, self.recording = recording_bench(
            scenario, self.calibration, self.folder, self.lockstep, external
        )
        self.children: list[NodeProcess] = []
        self.stop = threading.Event()
        self.failure: list[str] = []
        self.bench_stats: SchedulerStatistics | None = None
        self.started_nodes = False
        self.statuses: dict[str, int] = {}
        self.where = ""
        self.wall_time_s = 0.0

    def _watch(self) -> None:
        while not self.stop.is_set():
            if interruption.requested():
                self.stop.set()
                return
            for child in self.children:
                code = child.process.poll()
                if code is not None:
                    self.failure.append(f"{child.name} process died with exit status {code}")
                    # Let the survivors show their reaction (limp-home, watchdog) in the log first.
                    time.sleep(REACTION_GRACE_S)
                    self.stop.set()
                    return
            time.sleep(0.05)

    def execute(
        self,
        progress: Progress | None,
        on_started: Callable[[dict[str, int]], None] | None,
        transport: str,
        lock_to_sensor: bool,
    ) -> None:
        """Start the children, step the bench until the end or a failure, stop the children."""
        started = time.perf_counter()
        bench_bus: can.BusABC | None = None
        try:
            bench_bus, self.where = start_nodes(
                self.children,
                self.scenario,
                self.folder,
                self.mode,
                self.controller,
                self.arith,
                self.calibration_path,
                self.bus,
                transport,
                self.external,
                lock_to_sensor,
            )
            self.started_nodes = True
            threading.Thread(target=self._watch, daemon=True).start()
            if on_started is not None:
                on_started({child.name: child.process.pid for child in self.children})
            self._step(bench_bus, bench_progress(progress, self.bench))
        except interruption.RunInterruptedError:
            if self.started_nodes:
                raise
            # stopped while a node started: the children are stopped below, the folder written after
        finally:
            self.stop.set()
            if bench_bus is not None:
                _shutdown_quietly(bench_bus)
            self.bench.recorder.close()
            # The survivors of a dead hub exit on their own ("lost the CAN bus"): their status.
            children = self.children
            hub_died = bool(children) and children[0].name == "hub" and children[0].process.poll() is not None
            grace_s = SELF_EXIT_GRACE_S if hub_died else 0.0
            self.statuses = {child.name: child.stop(grace_s) for child in reversed(children)}
            self.wall_time_s = time.perf_counter() - started

    def _step(self, bench_bus: can.BusABC, on_step: Callable[[object], None] | None) -> None:
        try:
            if self.lockstep:
                run_lockstep(bench_bus, self.bench, self.stop, on_step, stall_timeout_s=STALL_TIMEOUT_S)
            else:
                discard_buffered(bench_bus, DISCARD_LIMIT_S)
                period_s = self.scenario.control_period_s
                self.bench_stats = run_realtime(bench_bus, self.bench, period_s, self.stop, on_step)
        except DeadlockError as exc:
            self.failure.append(str(exc))
        except Exception as exc:  # the bus to a dead hub fails in backend-specific ways
            self.failure.append(f"the bench lost the bus ({type(exc).__name__}: {exc})")

    def _partial(self, cause: str, signal_name: str | None = None) -> None:
        write_partial(
            self.scenario,
            self.bench,
            self.recording,
            self.mode,
            self.folder,
            cause,
            self.statuses,
            signal_name,
        )

    def raise_failure(self) -> None:
        """An interruption while starting, a dead process or a bad exit status: the folder says it,
        then ``RunError`` (or the interruption) does."""
        signal_name = interruption.signal_name()
        if not self.started_nodes and signal_name is not None:
            # interrupted while the hub or a node started: no step ran, and the folder says so
            self._partial("interrupted while starting", signal_name)
            interruption.raise_if_requested(f"while starting; {self.folder} says so")
        if signal_name is not None:
            return
        if self.failure:
            # A process that died is the cause, not the bus errors it left behind; the hub (if any),
            # started first, takes the others with it, so the first in start order is named.
            dead = [child for child in self.children if child.died_on_its_own]
            cause = (
                f"{dead[0].name} process died with exit status {self.statuses[dead[0].name]}"
                if dead
                else self.failure[0]
            )
            self._partial(cause)
            raise RunError(f"{cause}; the log and the signals up to there are in {self.folder}")
        bad = {name: code for name, code in self.statuses.items() if code != 0}
        if bad:
            raise RunError(f"processes exited abnormally: {bad}; logs in {self.folder}")

    def _statistics(self) -> dict[str, dict | None]:
        return {child.name: (child.stopped or {}).get("statistics") for child in self.children}

    def collect(self) -> RunResult:
        """The run folder finished: signals, figures, metrics with each process's statistics."""
        statistics = self._statistics()
        result = finish(
            self.scenario,
            self.calibration,
            self.bench,
            self.recording,
            self.mode,
            self.controller,
            self.arith,
            statistics.get("ECU") or {},
            statistics.get("plant") or {},
            self.folder,
            self.where,
            self.wall_time_s,
            figures=True,
            interrupted=interruption.signal_name(),
        )
        metrics = result.metrics
        metrics["process_statistics"] = statistics
        metrics["exit_status"] = self.statuses
        metrics["external"] = sorted(self.external)
        if not self.lockstep:
            metrics["host"] = self._host(result, statistics)
        metrics["interrupted"] = metrics["interrupted"] or interruption.signal_name()
        write_output(self.folder / "metrics.json", json.dumps(metrics, indent=2) + "\n")
        reached_s = self.bench.step_index * self.scenario.control_period_s
        interruption.raise_if_requested(f"the run up to {reached_s:.3f} s is in {self.folder}")
        return result

    def _host(self, result: RunResult, statistics: dict[str, dict | None]) -> dict[str, object]:
        gaps = {
            name: stats.get("max_lateness_s")
            for name, stats in statistics.items()
            if stats and "max_lateness_s" in stats  # the hub has no clock of its own
        }
        if self.bench_stats is not None:
            gaps["bench"] = self.bench_stats.max_lateness_s
        ecu_gap = (statistics.get("ECU") or {}).get("max_trigger_gap_before_limp_home_s")
        return host_verdict(
            result.table, self.bench.com.database, self.scenario.control_period_s, gaps, ecu_gap
        )


def host_verdict(
    table: dict[str, np.ndarray],
    database: Database,
    period_s: float,
    gaps_s: dict[str, float | None],
    position_gap_s: float | None = None,
) -> dict[str, object]:
    """Real time on a host without a real-time kernel: was a timeout limp-home the host's doing?

    ``position_gap_s`` is the ECU's longest time between two ``TB_Sensors`` frames as it received
    them, of the gaps that began before its first limp-home (``SchedulerStatistics.
    max_trigger_gap_before_limp_home_s``; None for an ECU that is not this host's): the
    plant sends one every period, so a gap beyond the timeout is the host's (a process not
    scheduled, the hub late), and a ``PositionTimeout`` without one is the ECU's own, spurious.
    Without it (an external ECU), and for a ``SetpointTimeout`` (against the setpoint's own timeout),
    the longest scheduling gap of any process here (``gaps_s``, over the whole run) beyond the
    message's timeout is taken as the host's."""

    def reception_timeout_s(name: str) -> float:
        steps = rx_timeout_steps(database.get_message_by_name(name), period_s)
        assert steps is not None, f"{name} has a reception deadline in the DBC"
        return steps * period_s

    timeout_s = reception_timeout_s("TB_Sensors")
    setpoint_timeout_s = reception_timeout_s("Bench_Setpoint")
    causes = {value: name for name, value in choice_names(database, "ECU_Status", "LimpHomeCause").items()}
    limp = choice_names(database, "ECU_Status", "OperatingMode")["LimpHome"]
    modes, cause_values = table["mode"], table["limp_home_cause"]
    entered = np.flatnonzero(modes == limp)
    cause = causes.get(int(cause_values[entered[0]])) if entered.size else None
    worst = max((gap for gap in gaps_s.values() if gap is not None), default=0.0)
    # The evidence a timeout limp-home is judged on: which gap, against which timeout.
    evidence: dict[str, object] | None = None
    if cause == "PositionTimeout" and position_gap_s is not None:
        evidence = {"gap": "ecu_position", "gap_s": position_gap_s, "timeout_s": timeout_s}
    elif cause == "PositionTimeout":
        evidence = {"gap": "scheduling", "gap_s": worst, "timeout_s": timeout_s}
    elif cause == "SetpointTimeout":
        evidence = {"gap": "scheduling", "gap_s": worst, "timeout_s": setpoint_timeout_s}
    by_host = evidence is not None and evidence["gap_s"] > evidence["timeout_s"]  # type: ignore[operator]
    return {
        "max_scheduling_gap_s": gaps_s,
        "ecu_max_position_gap_s": position_gap_s,
        "position_timeout_s": timeout_s,
        "setpoint_timeout_s": setpoint_timeout_s,
        "limp_home_at_s": float(table["time_s"][entered[0]]) if entered.size else None,
        "limp_home_cause": cause,
        "limp_home_caused_by_host": bool(by_host),
        "evidence": evidence,
    }


def _shutdown_quietly(bus: can.BusABC) -> None:
    """A bus whose peer is gone may fail to say goodbye; nothing is lost by that. The base class
    then still marks it shut down, so that it does not try again when collected."""
    try:
        bus.shutdown()
    except Exception:  # backend-specific: OSError, BrokenPipeError, the remote client's own errors
        with contextlib.suppress(Exception):
            can.BusABC.shutdown(bus)
