"""``etv-hil bench``: how fast the loop runs, side by side with the floor of the same machine.

Everything is measured in one run, and every speed is also given against its floor measured in the
same run (a bare ping-pong of one frame each way between the same endpoints), because the machine
is shared and its absolute speed varies from run to run.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
from etv_hil.dbc import position_sensor_characteristics
from etv_hil.ecu.application import EcuInputs, PositionSample, build_control_task
from etv_hil.ecu.calibration import EcuCalibration, load_calibration
from etv_hil.ecu.files import write_output
from etv_hil.ecu.firmware.native import CompilerMissingError, c_compiler
from etv_hil.ecu.laws.interface import ControlInputs
from etv_hil.ecu.laws.registry import build_law
from etv_hil.plant_emulator.emulator import ThrottleEmulator
from etv_hil.plant_emulator.profiles import DEFAULT_PROFILE, get_profile
from etv_hil.tools.checks.bench_scenario import bench_scenario
from etv_hil.tools.checks.campaign_speed import campaign_speed
from etv_hil.tools.checks.firmware_size import cortex_m4_size
from etv_hil.tools.checks.xcp_load import daq_cost
from etv_hil.tools.checks.xcp_load import format_lines as xcp_daq_lines
from etv_hil.tools.design.store import calibration_for, scenario_calibration
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.runs.processes import (
    NVM_FILE,
    SCENARIO_JSON,
    NodeProcess,
    ecu_arguments,
    node_options,
    plant_arguments,
    run_processes,
)
from etv_hil.tools.runtime.assembly import build_ecu, build_plant
from etv_hil.tools.runtime.bus import BusSettings, open_bus
from etv_hil.tools.runtime.schedulers import run_lockstep_in_process
from etv_hil.tools.runtime.timing import percentiles
from etv_hil.tools.runtime.transports.direct import DirectBus
from etv_hil.tools.testbench.node import TestBench
from etv_hil.tools.testbench.scenario import builtin_scenario, scenario_json

PERIOD_S = 0.001
PROFILE_FILE = "profile.txt"
GOALS = {
    # The user's command (etv-hil run paper.toml --in-process), its recorder and run folder included:
    "realtime_factor_in_process_c": (">=", 20.0),
    "realtime_factor_in_process": (">=", 5.0),  # the Python fixed-point path
    "loop_vs_compute_floor": (">=", 0.5),
    "cli_start_s": ("<", 0.5),  # etv-hil --help
    # each node of etv-hil run paper.toml, from its command to its ready line
    "ecu_start_s": ("<", 0.5),
    "plant_start_s": ("<", 0.5),
    "hub_start_s": ("<", 0.5),
    "lockstep_vs_floor_in_process": (">=", 0.5),
    "campaign_speedup_2_workers": (">=", 1.8),  # worker start-up included, as a user pays it
    "campaign_realtime_factor_2_workers": (">=", 30.0),
    "dask_overhead_per_run_s": ("<", 0.25),  # 5 % of a 5 s run
    "lockstep_vs_floor_hub": (">=", 0.5),
    "realtime_factor_hub": (">=", 10.0),
    "realtime_deadline_miss_pct": ("<", 0.1),
    "ecu_loop_latency_p99_s": ("<", 0.0002),
    "ecu_step_fraction_of_period_fixed": ("<", 0.02),
    "ecu_step_fraction_of_period_c": ("<", 0.005),
}


def _calibration() -> EcuCalibration:
    return load_calibration(calibration_for(DEFAULT_PROFILE, PERIOD_S))


def _time_steps(step: Callable[[int], object], count: int) -> dict[str, float]:
    samples = []
    for k in range(count):
        started = time.perf_counter()
        step(k)
        samples.append(time.perf_counter() - started)
    result: dict[str, float] = percentiles(samples)  # type: ignore[assignment]
    result["fraction_of_period"] = result["median_s"] / PERIOD_S
    return result


def control_task_costs(steps: int) -> dict[str, dict[str, float]]:
    """One control step of each law on a slewing, noisy measurement (median, p99, share of 1 ms)."""
    tps1, tps2 = position_sensor_characteristics()
    rng = np.random.default_rng(1)
    angles = 0.8 + 0.6 * np.sin(np.linspace(0, 4 * np.pi, steps))
    inputs = [
        EcuInputs(
            PositionSample(
                round(tps1.counts_from_angle(a) + rng.normal()),
                round(tps2.counts_from_angle(a) + rng.normal()),
                1.0,
                12.0,
            ),
            False,
            1.2 if k % 1000 < 500 else 0.3,
            False,
        )
        for k, a in enumerate(angles)
    ]
    results = {}
    laws = [("fftc_float", "fftc", "float"), ("fftc_fixed", "fftc", "fixed"), ("pid", "pid", "float")]
    try:
        c_compiler()
        laws.append(("fftc_c", "fftc", "c"))
    except CompilerMissingError:
        pass  # no compiler, no C row: the report says None
    for label, controller, arith in laws:
        task = build_control_task(_calibration(), controller, arith)
        results[label] = _time_steps(lambda k, task=task: task.step(inputs[k]), steps)
    if "fftc_c" in results:
        # the C law alone, with its ctypes call: what the generated code costs the ECU beyond the
        # task's own checks (which every law pays, see the PID's row)
        law = build_law("fftc", _calibration(), "c")
        law_inputs = [
            ControlInputs(
                i.setpoint_rad or 0.0,
                0.0,
                i.position.tps1_counts,
                i.position.tps2_counts,
                i.position.motor_current_a,
                i.position.supply_voltage_v,
            )
            for i in inputs
            if i.position is not None
        ]
        results["fftc_c_law"] = _time_steps(lambda k: law.step(law_inputs[k]), steps)
    return results


def _fraction(costs: dict[str, dict[str, float]], label: str) -> float | None:
    return costs[label]["fraction_of_period"] if label in costs else None


def plant_cost(steps: int, compiled: bool = False) -> dict[str, float]:
    """One plant period with its sub-steps: the Python emulator's, or (``compiled``) the C one that
    ``--arith c`` runs in process (``tools.runs.compiled``)."""
    emulator = ThrottleEmulator(get_profile(), PERIOD_S, initial_angle_rad=0.3)
    if compiled:
        from etv_hil.tools.runs.compiled import CompiledEmulator

        emulator = CompiledEmulator(emulator)  # type: ignore[assignment]

    def period(k: int) -> None:
        emulator.sample()
        emulator.advance(40.0 if (k // 200) % 2 == 0 else -30.0, True)

    return _time_steps(period, steps) | {"substeps": emulator.substeps}


def in_process_floor(round_trips: int, python_can_virtual: bool = False) -> float:
    """Round trips per second of one frame each way between two buses of one in-process channel:
    the lean bus the in-process loop runs on, or python-can's ``virtual`` bus (the reference)."""
    channel = f"bench-{uuid.uuid4().hex}"
    if python_can_virtual:
        a, b = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    else:
        a, b = DirectBus(channel), DirectBus(channel)
    frame = can.Message(arbitration_id=0x100, data=bytes(4), is_extended_id=False)
    try:
        started = time.perf_counter()
        for _ in range(round_trips):
            a.send(frame)
            b.send(b.recv(1.0))
            a.recv(1.0)
        return round_trips / (time.perf_counter() - started)
    finally:
        a.shutdown()
        b.shutdown()


def echo(interface: str, channel: str) -> None:
    """The far end of the hub floor: send back every frame, until told to stop by an ID 0x7FF."""
    bus = open_bus(BusSettings(interface=interface, channel=channel))
    print('{"event": "ready"}', flush=True)
    try:
        while True:
            frame = bus.recv(5.0)
            if frame is None or frame.arbitration_id == 0x7FF:
                return
            bus.send(
                can.Message(arbitration_id=0x101, data=frame.data, is_extended_id=False, is_fd=frame.is_fd)
            )
    finally:
        bus.shutdown()


def hub_floor(round_trips: int, folder: Path, transport: str, fd: bool = False) -> float:
    """Round trips per second between this process and an echo process through a hub process
    (``fd``: of a 64-byte CAN FD frame instead of a 4-byte classic one)."""
    arguments = ["hub", "--port", "0", "--transport", transport, "--announce"]
    hub = NodeProcess("hub", arguments, folder / f"floor-{transport}{'-fd' if fd else ''}.log")
    try:
        ready = hub.wait_ready(30)
        interface, channel = str(ready["interface"]), str(ready["channel"])
        far = subprocess.Popen(
            [sys.executable, "-m", "etv_hil.tools.checks.benchmark", interface, channel],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert far.stdout is not None
        far.stdout.readline()
        bus = open_bus(BusSettings(interface=interface, channel=channel))
        frame = can.Message(arbitration_id=0x100, data=bytes(64 if fd else 4), is_extended_id=False, is_fd=fd)
        try:
            for _ in range(20):  # warm up the connections
                bus.send(frame)
                bus.recv(2.0)
            started = time.perf_counter()
            for _ in range(round_trips):
                bus.send(frame)
                bus.recv(2.0)
            rate = round_trips / (time.perf_counter() - started)
            bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
        finally:
            bus.shutdown()
        far.wait(10)
        return rate
    finally:
        hub.stop()


USER_SCENARIO = "paper"
"""The scenario of the user's in-process run (``etv-hil run paper.toml --in-process``)."""
NODES = ("ecu", "plant", "hub")
HUB_ARGUMENTS = ["hub", "--port", "0", "--announce"]


def user_run(folder: Path, arith: str, duration_s: float | None) -> dict[str, float]:
    """``etv-hil run paper.toml --in-process --arith ARITH`` as a user runs it, in a process of its
    own with its recorder, run folder and figures (``duration_s``: the paper's scenario cut short,
    for ``--quick``); its metrics.json's real-time factor and the loop's time per step."""
    scenario = builtin_scenario(USER_SCENARIO)
    folder.mkdir(parents=True, exist_ok=True)
    source = Path(scenario.source)
    if duration_s is not None:
        source = folder / f"{USER_SCENARIO}.toml"
        source.write_text(
            scenario.text.replace(f"duration_s = {scenario.duration_s}", f"duration_s = {duration_s}")
        )
    out = folder / f"run-{arith}"
    shutil.rmtree(out, ignore_errors=True)
    command = ["run", str(source), "--in-process", "--arith", arith, "--out", str(out)]
    entry = [sys.executable, "-m", "etv_hil.tools.entry"]
    done = subprocess.run([*entry, *command], capture_output=True, text=True)
    if done.returncode != 0:
        failure = done.stderr.strip()[-500:]
        raise RuntimeError(f"etv-hil {' '.join(command)}: exit {done.returncode}: {failure}")
    metrics = json.loads((out / "metrics.json").read_text())
    return {
        "realtime_factor": metrics["realtime_factor"],
        "loop_us_per_step": metrics["wall_time_s"] / metrics["steps_recorded"] * 1e6,
        "simulated_s": metrics["steps_recorded"] * metrics["control_period_s"],
    }


def start_times(repeats: int, folder: Path) -> dict[str, float]:
    """Median wall time, each in a fresh process as a user starts it, of ``etv-hil --help`` and of
    each node of ``etv-hil run paper.toml`` from its command to its ready line on the bus, with the
    command lines of ``tools.runs.processes``: the hub's own, then on that hub the ECU (its
    calibration loaded and checked, the scenario's law built, its NVM file new) and the plant (the
    scenario's ``scenario.json``)."""

    def median_s(start: Callable[[], float]) -> float:
        return float(np.median([start() for _ in range(repeats)]))

    def help_s() -> float:
        started = time.perf_counter()
        command = [sys.executable, "-m", "etv_hil.tools.entry", "--help"]
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - started

    def node_s(name: str, arguments: list[str]) -> float:
        (folder / NVM_FILE).unlink(missing_ok=True)  # a run's ECU starts on a folder of its own
        started = time.perf_counter()
        node = NodeProcess(name, arguments, folder / f"start-{name}.log")
        try:
            node.wait_ready(60)
            return time.perf_counter() - started
        finally:
            node.stop()

    folder.mkdir(parents=True, exist_ok=True)
    scenario = builtin_scenario(USER_SCENARIO)
    calibration_path, _ = scenario_calibration(scenario)  # designed once here if it must be
    write_output(folder / SCENARIO_JSON, scenario_json(scenario))
    times = {"help": median_s(help_s), "hub": median_s(lambda: node_s("hub", HUB_ARGUMENTS))}
    hub = NodeProcess("hub", HUB_ARGUMENTS, folder / "start-bus.log")
    try:
        ready = hub.wait_ready(60)
        bus = BusSettings(interface=str(ready["interface"]), channel=str(ready["channel"]))
        common = node_options("lockstep", bus)
        ecu = ecu_arguments(scenario.controller, scenario.arith, calibration_path, common, True)
        ecu += ["--nvm", str(folder / NVM_FILE)]
        times["ecu"] = median_s(lambda: node_s("ecu", ecu))
        plant = plant_arguments(folder / SCENARIO_JSON, common)
        times["plant"] = median_s(lambda: node_s("plant", plant))
    finally:
        hub.stop()
    return times


def _steady_rate(run: Callable[..., object], steps: int) -> float:
    """Steps per second of a run, timed between its first and its last bench step (start-up excluded)."""
    marks: dict[str, float] = {}

    def progress(step: int, total: int, _bench: object) -> None:
        if step == 1:
            marks["first"] = time.perf_counter()
        marks["last"] = time.perf_counter()

    run(progress)
    return (steps - 1) / (marks["last"] - marks["first"])


def profile_loop(folder: Path, duration_s: float, top: int = 15) -> list[dict[str, object]]:
    """Where a lockstep step goes: cProfile of the whole loop in one process, by function
    (own time), written to ``profile.txt`` and returned as the top rows."""
    import cProfile
    import io
    import pstats

    scenario = bench_scenario(duration_s)
    plant, ecu = build_plant(scenario), build_ecu(_calibration(), "fftc", "fixed")
    bench = TestBench(scenario.reference, PERIOD_S, scenario.steps, folder / "profile.blf")
    channel = f"bench-profile-{uuid.uuid4().hex}"
    buses = [DirectBus(channel) for _ in range(3)]
    profiler = cProfile.Profile()
    try:
        profiler.enable()  # the loop only: building the nodes is start-up, not a step
        run_lockstep_in_process(
            [(plant, buses[0]), (ecu, buses[1]), (bench, buses[2])], lambda: bench.finished
        )
        profiler.disable()
    finally:
        for bus in buses:
            bus.shutdown()
        bench.recorder.close()
    text = io.StringIO()
    stats = pstats.Stats(profiler, stream=text).sort_stats("tottime")
    stats.print_stats(40)
    (folder / "profile.txt").write_text(text.getvalue())
    total = sum(entry[2] for entry in stats.stats.values())  # type: ignore[attr-defined]
    rows = []
    for (filename, line, function), entry in sorted(
        stats.stats.items(),
        key=lambda item: item[1][2],
        reverse=True,  # type: ignore[attr-defined]
    )[:top]:
        rows.append(
            {
                "function": f"{Path(filename).parent.name}/{Path(filename).name}:{line}({function})",
                "own_time_per_step_us": entry[2] / scenario.steps * 1e6,
                "share": entry[2] / total,
            }
        )
    return rows


def run_benchmark(quick: bool, folder: Path) -> dict[str, object]:
    folder.mkdir(parents=True, exist_ok=True)
    steps = 500 if quick else 5000
    lockstep_s = 0.3 if quick else 3.0
    realtime_s = 0.5 if quick else 10.0
    report: dict[str, object] = {"quick": quick, "python": sys.version.split()[0]}

    costs = control_task_costs(steps)
    report["control_task"] = costs
    report["ecu_step_fraction_of_period_fixed"] = costs["fftc_fixed"]["fraction_of_period"]
    report["ecu_step_fraction_of_period_c"] = _fraction(costs, "fftc_c")
    report["c_law_call_fraction_of_period"] = _fraction(costs, "fftc_c_law")
    report["plant"] = plant_cost(steps)
    report["firmware_cortex_m4"] = cortex_m4_size(_calibration())

    scenario = bench_scenario(lockstep_s)
    in_process_rate = _steady_rate(
        lambda progress: run_in_process(scenario, folder / "in-process", progress=progress, figures=False),
        scenario.steps,
    )
    hub_rate = _steady_rate(
        lambda progress: run_processes(scenario, "lockstep", folder / "hub", progress=progress),
        scenario.steps,
    )
    floor_in_process = in_process_floor(steps)
    floor_virtual = in_process_floor(steps, python_can_virtual=True)
    floor_hub = hub_floor(steps // 2, folder, "etvhub")
    floor_hub_fd = hub_floor(steps // 2, folder, "etvhub", fd=True)
    floor_remote = hub_floor(steps // 4, folder, "remote")
    report["lockstep"] = {
        "in_process_steps_per_s": in_process_rate,
        "in_process_floor_round_trips_per_s": floor_in_process,
        "python_can_virtual_floor_round_trips_per_s": floor_virtual,
        "hub_steps_per_s": hub_rate,
        "hub_floor_round_trips_per_s": floor_hub,
        "hub_floor_fd_round_trips_per_s": floor_hub_fd,
        "python_can_remote_floor_round_trips_per_s": floor_remote,
    }
    report["lockstep_vs_floor_in_process"] = in_process_rate / floor_in_process
    report["lockstep_vs_floor_hub"] = hub_rate / floor_hub
    report["realtime_factor_in_process_loop"] = in_process_rate * PERIOD_S

    # The user's command, as it runs: the C law's and the Python fixed point's.
    user_s = 2.0 if quick else None
    user = {"fixed": user_run(folder / "user", "fixed", user_s)}
    report["realtime_factor_in_process"] = user["fixed"]["realtime_factor"]
    report["realtime_factor_in_process_c"] = None
    report["compute_floor_us"] = None
    report["loop_vs_compute_floor"] = None
    if "fftc_c_law" in costs:
        user["c"] = user_run(folder / "user", "c", user_s)
        report["realtime_factor_in_process_c"] = user["c"]["realtime_factor"]
        # one step can cost no less than the C law (with its call) and the plant's period
        # the loop of --arith c runs the compiled plant period (tools.runs.compiled)
        report["plant_c"] = plant_cost(steps, compiled=True)
        floor_us = (costs["fftc_c_law"]["median_s"] + report["plant_c"]["median_s"]) * 1e6
        report["compute_floor_us"] = floor_us
        report["loop_vs_compute_floor"] = floor_us / user["c"]["loop_us_per_step"]
    report["user_run"] = user
    # the machine is shared: its load beside the starts, which are absolute times
    report["start_load_average_1min"] = os.getloadavg()[0]
    starts = start_times(3 if quick else 5, folder / "start")
    report["start_s"] = starts
    report["cli_start_s"] = starts["help"]
    for node in NODES:
        report[f"{node}_start_s"] = starts[node]
    report["realtime_factor_hub"] = hub_rate * PERIOD_S
    report["paper_scenario_wall_s_hub"] = 25.0 / report["realtime_factor_hub"]  # type: ignore[operator]

    arith = "c" if "fftc_c_law" in costs else "fixed"  # the compiled loop where there is a compiler
    speed = campaign_speed(4 if quick else 40, 0.3 if quick else 5.0, folder / "campaigns", arith)
    report["campaign"] = speed
    report["campaign_speedup_2_workers"] = speed["campaign_speedup_2_workers"]
    report["campaign_realtime_factor_2_workers"] = speed["campaign_realtime_factor_2_workers"]
    report["dask_overhead_per_run_s"] = speed["dask_overhead_per_run_s"]

    locked = run_processes(
        bench_scenario(realtime_s), "realtime", folder / "realtime-locked", lock_to_sensor=True
    )
    locked_ecu = locked.metrics["process_statistics"]["ECU"]  # type: ignore[index]
    report["realtime_locked_to_sensor"] = {
        "deadline_misses": int(locked_ecu["deadline_misses"]),
        "ecu_steps": int(locked_ecu["steps"]),
        "ecu_loop_latency": locked_ecu["loop_latency"],
        "end_to_end_latency": locked.metrics["process_statistics"]["plant"]["response_latency"],  # type: ignore[index]
    }
    # The ECU on its own clock (--own-clock), where a late wake-up is a deadline miss by the clock.
    realtime = run_processes(
        bench_scenario(realtime_s), "realtime", folder / "realtime", lock_to_sensor=False
    )
    processes = realtime.metrics["process_statistics"]
    ecu = processes["ECU"]  # type: ignore[index]
    misses, ecu_steps = int(ecu["deadline_misses"]), int(ecu["steps"])
    report["realtime"] = {
        "seconds": realtime_s,
        "deadline_misses": misses,
        "ecu_steps": ecu_steps,
        "ecu_loop_latency": ecu["loop_latency"],
        "end_to_end_latency": processes["plant"]["response_latency"],  # type: ignore[index]
        "cpu_fraction_of_core": {
            name: stats["cpu_fraction_of_core"] for name, stats in processes.items() if stats
        },  # type: ignore[union-attr]
    }
    report["realtime_deadline_miss_pct"] = 100.0 * misses / max(misses + ecu_steps, 1)
    # The latency goal is judged on the scheduler built for it: the ECU locked to its sensor frame.
    report["ecu_loop_latency_p99_s"] = locked_ecu["loop_latency"]["p99_s"]
    report["ecu_loop_latency_p99_s_own_clock"] = ecu["loop_latency"]["p99_s"]

    report["profile"] = profile_loop(folder, 0.2 if quick else 1.0)
    report["xcp_daq"] = daq_cost(1.0 if quick else 5.0)

    from etv_hil.tools.design.synthesis import design_fftc  # cvxpy only here
    from etv_hil.tools.design.tuning import throttle_model

    started = time.perf_counter()
    design_fftc(throttle_model(get_profile()))
    report["design_time_s"] = time.perf_counter() - started
    report["goals"] = {
        key: {"goal": f"{op} {limit:g}", "measured": report[key], "met": _met(report[key], op, limit)}
        for key, (op, limit) in GOALS.items()
    }
    return report


def _met(value: object, op: str, limit: float) -> bool | None:
    if not isinstance(value, int | float) or math.isnan(value):
        return None
    return value >= limit if op == ">=" else value < limit


def _from_before_the_user_keys(report: dict[str, object]) -> dict[str, object]:
    """A report recorded before the bench measured the user's commands (the docs' recorded run may
    be one): its bare-loop factor is the ``realtime_factor_in_process`` of then; what it did not
    measure is said so, not made up."""
    if "user_run" in report:
        return report
    return report | {
        "realtime_factor_in_process_loop": report.get("realtime_factor_in_process"),
        "user_run": {},
        "compute_floor_us": None,
        "start_s": {},
        "campaign_realtime_factor_2_workers": None,
    }


def _factor(value: object) -> str:
    return "   not measured" if value is None else f"{float(value):11.2f}"  # type: ignore[arg-type]


def _campaign_size(campaign: object) -> str:
    """What the campaign keys ran, as `` (40 x 5 s, arith c)`` (older records said less)."""
    if not isinstance(campaign, dict) or "runs" not in campaign:
        return ""
    arith = f", arith {campaign['arith']}" if "arith" in campaign else ""
    return f" ({campaign['runs']} x {campaign['run_duration_s']:g} s{arith})"


def format_report(report: dict[str, object]) -> str:
    report = _from_before_the_user_keys(report)
    c = report["control_task"]
    lock = report["lockstep"]
    rt = report["realtime"]
    locked = report["realtime_locked_to_sensor"]

    def step(label: str, numbers: dict[str, float]) -> str:
        return f"{label:<46} {_us(numbers['median_s'])} {_us(numbers['p99_s'])}"

    def ratio(label: str, loop: float, floor: float, value: float) -> str:
        return f"{label:<46} {loop:8.0f} /s {floor:7.0f} /s = {value:.2f}"

    cpu = ", ".join(f"{name} {share:.2f}" for name, share in rt["cpu_fraction_of_core"].items())
    miss_pct = report["realtime_deadline_miss_pct"]
    remote_floor = lock["python_can_remote_floor_round_trips_per_s"]
    bare_loop = report["realtime_factor_in_process_loop"]
    campaign_factor = report["campaign_realtime_factor_2_workers"]
    lines = [
        f"{'quantity':<46} {'median':>11} {'p99':>11}",
        step("control step, FFTC float", c["fftc_float"]),
        step("control step, FFTC fixed", c["fftc_fixed"]),
        *([step("control step, FFTC generated C (with the call)", c["fftc_c"])] if "fftc_c" in c else []),
        *(
            [step("  the C law alone, its ctypes call included", c["fftc_c_law"])]
            if "fftc_c_law" in c
            else []
        ),
        step("control step, PID", c["pid"]),
        step("plant period with its sub-steps", report["plant"]),
        *(
            [step("  the same compiled (--arith c in process)", report["plant_c"])]
            if "plant_c" in report
            else []
        ),
        ratio(
            "lockstep, in process: loop / floor",
            lock["in_process_steps_per_s"],
            lock["in_process_floor_round_trips_per_s"],
            report["lockstep_vs_floor_in_process"],
        ),
        f"{'python-can-remote hub floor, for comparison':<46} {remote_floor:8.0f} /s",
        f"{'etvhub floor, CAN FD 64-byte frames':<46} {lock['hub_floor_fd_round_trips_per_s']:8.0f} /s",
        ratio(
            "lockstep, etvhub: loop / floor",
            lock["hub_steps_per_s"],
            lock["hub_floor_round_trips_per_s"],
            report["lockstep_vs_floor_hub"],
        ),
        f"{'real-time factor of the bare loop in process':<46} {_factor(bare_loop)}",
        *_user_lines(report),
        f"{'campaign: 2 workers vs 1 (speed-up)':<46} {report['campaign_speedup_2_workers']:11.2f}"
        + _campaign_size(report.get("campaign")),
        f"{'campaign: real-time factor on 2 workers':<46} {_factor(campaign_factor)}",
        f"{'campaign: Dask LocalCluster overhead a run':<46} "
        + (
            f"{report['dask_overhead_per_run_s']:9.3f} s"
            if report["dask_overhead_per_run_s"] is not None
            else "not measured"
        ),
        f"{'real-time factor of lockstep on the hub':<46} {report['realtime_factor_hub']:11.2f}",
        f"{'real time 1 kHz: deadline misses':<46} {rt['deadline_misses']:11d} ({miss_pct:.2f} %)",
        step("real time: ECU loop latency", rt["ecu_loop_latency"]),
        step("real time: end-to-end latency", rt["end_to_end_latency"]),
        step("locked to the sensor frame: ECU loop latency", locked["ecu_loop_latency"]),
        step("locked to the sensor frame: end-to-end latency", locked["end_to_end_latency"]),
        f"{'real time: CPU per process (share of a core)':<46} {cpu}",
        f"{'LMI synthesis of the default calibration':<46} {report['design_time_s']:9.2f} s",
        _firmware_size_line(report["firmware_cortex_m4"]),
        "XCP DAQ beside the control step (in process, lockstep; classic CAN 500 kbit/s, FD 500 k/2 M):",
        *xcp_daq_lines(report["xcp_daq"]),
        "",
        f"where a lockstep step goes (cProfile, own time; full listing in {PROFILE_FILE}):",
        *(
            f"  {row['share'] * 100:5.1f} %  {row['own_time_per_step_us']:6.1f} us  {row['function']}"
            for row in report["profile"][:10]
        ),
        "",
        "goals:",
    ]
    for key, goal in report["goals"].items():
        if goal["measured"] is None:
            lines.append(f"  {key:<36} {goal['goal']:>8}  not measured")
            continue
        verdict = "met" if goal["met"] else "NOT met"
        lines.append(f"  {key:<36} {goal['goal']:>8}  measured {goal['measured']:.4g}  {verdict}")
    return "\n".join(lines)


def _user_lines(report: dict[str, object]) -> list[str]:
    """The user's in-process command next to the compute floor, and the start-up times."""
    user = report["user_run"]
    lines = []
    for arith in ("fixed", "c"):
        if arith in user:  # type: ignore[operator]
            run = user[arith]  # type: ignore[index]
            label = f"etv-hil run paper --in-process --arith {arith}"
            lines.append(f"{label:<46} {run['loop_us_per_step']:8.1f} us {run['realtime_factor']:8.2f}x")
    if report["compute_floor_us"] is not None:
        # a run before the compiled plant (a recorded JSON) had the Python plant in its floor
        plant = "compiled plant period" if "plant_c" in report else "plant period"
        label = f"  compute floor: C law + {plant}"
        ratio = report["loop_vs_compute_floor"]
        lines.append(f"{label:<46} {report['compute_floor_us']:8.1f} us = {ratio:.2f}")
    starts = report["start_s"]
    text = ", ".join(f"{name} {seconds:.2f}" for name, seconds in starts.items())  # type: ignore[union-attr]
    load = report.get("start_load_average_1min")
    text += "" if load is None or not text else f" (load {load:.1f})"
    lines.append(f"{'start [s]: --help; each node to its ready line':<46} {text or 'not measured'}")
    return lines


def _firmware_size_line(size: dict[str, int] | None) -> str:
    label = "C task on a Cortex-M4 (arm-none-eabi-gcc -O2)"
    if size is None:
        return f"{label:<46} not measured: no arm-none-eabi-gcc"
    return (
        f"{label:<46} .text {size['code_text_bytes']} B + table {size['table_text_bytes']} B, "
        f".data {size['code_data_bytes'] + size['table_data_bytes']} B, "
        f".bss {size['code_bss_bytes'] + size['table_bss_bytes']} B, stack {size['step_stack_bytes']} B"
    )


def _us(value: object) -> str:
    return "          -" if value is None else f"{float(value) * 1e6:8.1f} us"  # type: ignore[arg-type]


if __name__ == "__main__":  # the echo end of the hub floor
    echo(sys.argv[1], sys.argv[2])
