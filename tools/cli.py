"""``etv-hil``: the command line of the HIL emulator."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from dbc import ContractError
from ecu.controllers import ARITHMETIC, CONTROLLERS
from ecu.fftc_calibration import CalibrationError
from plant_emulator.profiles import DEFAULT_PROFILE, PROFILES, ProfileError, get_profile
from tools.bench import TestBench
from tools.bus import LOOPBACK_HOST, BusOpenError, add_bus_arguments, settings_from_args
from tools.experiment import comparison_markdown, run_experiment
from tools.hub import Hub
from tools.loopback import LoopbackHub
from tools.nodes import MODES, build_ecu, build_plant, serve
from tools.orchestrator import RunError, RunResult, default_run_folder, run_in_process, run_processes
from tools.scenario import ScenarioError, builtin_scenario, load_scenario, parse_scenario

EXIT_USAGE = 2
EXIT_FAILURE = 1


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text!r}")
    return value


class _Progress:
    """A one-line progress display on stderr (a line per 10 % when stderr is not a terminal)."""

    def __init__(self) -> None:
        self.interactive = sys.stderr.isatty()
        self.shown = -1

    def __call__(self, step: int, total: int, bench: TestBench) -> None:
        fraction = step / total
        if self.interactive:
            if step % 100 and step != total:
                return
            bar = "#" * int(30 * fraction)
            time_s = step * bench.period_s
            print(
                f"\r  t = {time_s:6.2f} / {total * bench.period_s:.2f} s  [{bar:<30}]",
                end="",
                file=sys.stderr,
            )
            if step == total:
                print(file=sys.stderr)
        elif int(fraction * 10) > self.shown:
            self.shown = int(fraction * 10)
            print(f"  {self.shown * 10:3d} % of {total * bench.period_s:g} s", file=sys.stderr, flush=True)


def _format(value: object, scale: float = 1.0, digits: int = 3) -> str:
    return "-" if value is None else f"{float(value) * scale:.{digits}f}"  # type: ignore[arg-type]


def print_summary(result: RunResult) -> None:
    m = result.metrics
    print(f"\nrun folder: {result.folder}")
    print(
        f"scenario {m['scenario']}, controller {m['controller']}, {m['mode']} over {m['transport']}, "
        f"{m['duration_s']:g} s simulated in {m['wall_time_s']:.1f} s ({m['realtime_factor']:.1f}x real time)"
    )
    print(
        f"\n{'step at [s]':>11} {'from [rad]':>10} {'to [rad]':>9} {'t90 [s]':>8} {'overshoot [deg]':>15} "
        f"{'steady err [deg]':>16}"
    )
    for step in m["steps"]:  # type: ignore[attr-defined]
        print(
            f"{step['t_start_s']:11.3f} {step['from_rad']:10.3f} {step['to_rad']:9.3f} "
            f"{_format(step['t90_s']):>8} "
            f"{_format(step['overshoot_rad'], math.degrees(1), 2):>15} "
            f"{_format(step['steady_state_error_rad'], math.degrees(1), 2):>16}"
        )
    print(
        f"\nRMS tracking error {_format(m['rms_error_rad'], math.degrees(1), 2)} deg; "
        f"ECU frames received {m['frames_rx']}, rejected {m['frames_rejected']}; "
        f"deadline misses {m['deadline_misses']}"
    )


def _demo(args: argparse.Namespace) -> int:
    """The paper's experiment: the FFTC (fixed point) across processes, then its baselines."""
    scenario = builtin_scenario("paper")
    if args.controller or args.arith:
        return _run(args, None)
    if args.in_process and args.mode != "lockstep":
        raise ScenarioError("--in-process runs in lockstep only")
    out = Path(args.out) if args.out else default_run_folder(scenario)
    result = run_experiment(
        scenario, out, args.mode, args.in_process, _Progress(), log=lambda text: print(text, file=sys.stderr)
    )
    print_summary(result.main)
    print("\n" + comparison_markdown(result.comparison), end="")
    print(f"fixed vs float duty on the same inputs: {result.fixed_vs_float_max_duty_diff_pct:.3f} % at most")
    print(f"figures 2-7 and comparison.md in {result.folder}")
    return 0


def _run(args: argparse.Namespace, scenario_source: str | None) -> int:
    scenario = builtin_scenario("paper") if scenario_source is None else load_scenario(scenario_source)
    out = Path(args.out) if args.out else None
    if args.in_process:
        if args.mode != "lockstep":
            raise ScenarioError("--in-process runs in lockstep only")
        result = run_in_process(scenario, out, args.controller, _Progress(), arith=args.arith)
    else:
        result = run_processes(scenario, args.mode, out, args.controller, _Progress(), arith=args.arith)
    print_summary(result)
    return 0


def _ecu(args: argparse.Namespace) -> int:
    # The setpoint barrier belongs to lockstep; in real time the latest setpoint is used.
    barrier = args.mode == "lockstep" and not args.no_setpoint_barrier
    node = build_ecu(args.controller, args.profile, args.period, wait_for_setpoint=barrier, arith=args.arith)
    serve(
        "ecu",
        node,
        settings_from_args(args),
        args.mode,
        args.period,
        args.announce,
        locked=args.lock_to_sensor,
    )
    return 0


def _plant(args: argparse.Namespace) -> int:
    if args.scenario:
        scenario = load_scenario(args.scenario)
    else:
        # A plant started alone needs no reference; the scenario only carries profile and defaults.
        defaults = "\n".join(
            [
                "duration_s = 1.0",
                "[reference]",
                'kind = "step"',
                "final_rad = 0.0",
                "[plant]",
                f'profile = "{args.profile}"',
            ]
        )
        scenario = parse_scenario(defaults, "<etv-hil plant defaults>")
    if args.period is not None:
        scenario = dataclasses.replace(scenario, control_period_s=args.period)
    serve(
        "plant",
        build_plant(scenario),
        settings_from_args(args),
        args.mode,
        scenario.control_period_s,
        args.announce,
    )
    return 0


def _hub(args: argparse.Namespace) -> int:
    if args.transport == "remote":
        hub: Hub | LoopbackHub = Hub(args.host, args.port, args.hub_channel)
        interface, channel = "remote", hub.url
    else:
        hub = LoopbackHub(args.host, args.port)
        interface, channel = "etvhub", hub.channel
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    hub.start()
    if args.announce:
        ready = {"event": "ready", "node": "hub", "interface": interface, "channel": channel}
        print(json.dumps(ready), flush=True)
    else:
        print(
            f"etv-hil hub: python-can interface={interface} channel={channel}; Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )
    wall_start, cpu_start = time.perf_counter(), time.process_time()
    while not stop.wait(0.2):
        if not hub.running:
            # Its thread died (the traceback is on stderr): a hub that relays nothing must not
            # look alive to the nodes' orchestrator.
            print("etv-hil: error: the hub stopped relaying", file=sys.stderr)
            return EXIT_FAILURE
    hub.stop()
    if args.announce:
        wall = time.perf_counter() - wall_start
        usage = {"wall_s": wall, "cpu_fraction_of_core": (time.process_time() - cpu_start) / wall}
        print(json.dumps({"event": "stopped", "node": "hub", "statistics": usage}), flush=True)
    return 0


def _design(args: argparse.Namespace) -> int:
    # cvxpy is imported only here: no other command pays for it.
    from tools.design import DesignError, DesignSettings, design_fftc
    from tools.design_export import (
        c_header,
        calibration_document,
        design_report,
        format_report,
        write_calibration,
    )

    try:
        design = design_fftc(get_profile(args.profile), DesignSettings(period_s=args.period))
    except DesignError as exc:
        print(f"etv-hil: error: design for {args.profile} at {args.period:g} s: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    document = calibration_document(design)
    out = Path(args.out) if args.out else Path(f"fftc-{args.profile}-{args.period * 1e3:g}ms.json")
    write_calibration(document, out)
    if args.header:
        Path(args.header).write_text(c_header(document))
    report = design_report(design) | {"calibration": str(out), "sha256": document["sha256"]}
    print(json.dumps(report, indent=2) if args.json else format_report(report, out))
    return 0 if report["corrected_status"] == "certified" else EXIT_FAILURE


def _soak(args: argparse.Namespace) -> int:
    from tools.soak import flood_deadlines, run_soak

    scenario = builtin_scenario("paper") if args.scenario is None else load_scenario(args.scenario)
    report = run_soak(scenario, args.frames, args.seed).to_json()
    if args.flood_seconds > 0:
        report["flood"] = flood_deadlines(scenario, args.flood_seconds)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")

    def listing(counts: object) -> str:
        return ", ".join(f"{key} {value}" for key, value in counts.items()) or "none"  # type: ignore[attr-defined]

    print(f"frames injected    {report['frames_injected']} ({listing(report['injected_by_kind'])})")
    print(f"frames rejected    {report['frames_rejected_total']} ({listing(report['frames_rejected'])})")
    print(f"ECU steps          {report['ecu_steps']}")
    print(f"reactions          {listing(report['reactions'])}")
    print(f"crashes            {report['crashes']}")
    print(f"unsafe commands    {report['unsafe_commands']}")
    print(f"wall time          {report['wall_time_s']:.1f} s")
    if "flood" in report:
        f = report["flood"]
        print(
            f"flood              {f['frames_flooded']} foreign frames in {f['seconds']:g} s of real time: "
            f"ECU deadline misses {f['deadline_misses']} of {f['ecu_steps']} periods "
            f"(without: {f['deadline_misses_without_flood']} of {f['ecu_steps_without_flood']})"
        )
    return 0 if report["crashes"] == 0 and report["unsafe_commands"] == 0 else EXIT_FAILURE


def _bench(args: argparse.Namespace) -> int:
    from tools.benchmark import format_report, run_benchmark

    folder = Path(args.out) if args.out else Path("runs") / "bench"
    report = run_benchmark(args.quick, folder)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(report))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="etv-hil",
        description="CAN-bus hardware-in-the-loop emulator of an electronic throttle, with a virtual ECU.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def run_options(command: argparse.ArgumentParser) -> None:
        command.add_argument(
            "--mode", choices=MODES, default="lockstep", help="lockstep (default) or realtime"
        )
        command.add_argument(
            "--controller", choices=tuple(CONTROLLERS), help="override the scenario's controller"
        )
        command.add_argument("--arith", choices=ARITHMETIC, help="override the scenario's FFTC arithmetic")
        command.add_argument("--out", help="run folder (default runs/<time>-<scenario>)")
        command.add_argument(
            "--in-process",
            action="store_true",
            help="all nodes in this process on the python-can virtual bus",
        )

    demo = commands.add_parser(
        "demo", help="the paper's experiment: FFTC over hub, plant and ECU processes, then its baselines"
    )
    run_options(demo)
    run = commands.add_parser("run", help="run a scenario file")
    run.add_argument("scenario", help="scenario TOML file")
    run_options(run)

    def node_options(command: argparse.ArgumentParser, default_mode: str) -> None:
        command.add_argument("--mode", choices=MODES, default=default_mode, help=f"default {default_mode}")
        command.add_argument(
            "--announce", action="store_true", help="print JSON ready/stopped lines on stdout"
        )
        add_bus_arguments(command)

    ecu = commands.add_parser("ecu", help="run the virtual ECU alone on a bus until SIGINT/SIGTERM")
    ecu.add_argument("--controller", choices=tuple(CONTROLLERS), default="pid")
    ecu.add_argument(
        "--arith", choices=ARITHMETIC, default="fixed", help="FFTC/PDC arithmetic (default fixed)"
    )
    ecu.add_argument(
        "--profile", choices=tuple(PROFILES), default=DEFAULT_PROFILE, help="throttle it is calibrated for"
    )
    ecu.add_argument(
        "--period", type=_positive_float, default=0.001, help="control period in s (default 0.001)"
    )
    ecu.add_argument(
        "--lock-to-sensor",
        action="store_true",
        help="real time: step on each sensor frame (rusEFI style) instead of on the ECU's own clock",
    )
    ecu.add_argument(
        "--no-setpoint-barrier",
        action="store_true",
        help="lockstep: step on the sensor frame alone, using the latest setpoint",
    )
    node_options(ecu, "realtime")

    plant = commands.add_parser(
        "plant", help="run the throttle body emulator alone on a bus until SIGINT/SIGTERM"
    )
    plant.add_argument("--scenario", help="scenario file for the plant profile, faults, noise and seed")
    plant.add_argument("--profile", choices=tuple(PROFILES), default=DEFAULT_PROFILE)
    plant.add_argument("--period", type=_positive_float, help="control period in s (default: the scenario's)")
    node_options(plant, "realtime")

    hub = commands.add_parser("hub", help="run the loopback hub (python-can-remote server, virtual backend)")
    hub.add_argument("--host", default=LOOPBACK_HOST, help="address to bind (default 127.0.0.1)")
    hub.add_argument("--port", type=_port, default=54701, help="TCP port (default 54701; 0 picks a free one)")
    hub.add_argument("--hub-channel", default="etv-hil", help="virtual channel behind the remote hub")
    hub.add_argument(
        "--transport",
        choices=("etvhub", "remote"),
        default="etvhub",
        help="etvhub (default, lean TCP relay) or remote (python-can-remote's websocket server)",
    )
    hub.add_argument("--announce", action="store_true", help="print a JSON ready line on stdout")
    bench = commands.add_parser(
        "bench", help="benchmarks: control step, plant, lockstep and real time vs floors"
    )
    bench.add_argument(
        "--quick", action="store_true", help="short runs, for checking the command (about 20 s)"
    )
    bench.add_argument("--json", help="write the numbers as JSON to this file")
    bench.add_argument("--out", help="folder for the benchmark's runs (default runs/bench)")
    soak = commands.add_parser("soak", help="fuzz the running ECU with random and mutated frames (lockstep)")
    soak.add_argument("--frames", type=int, default=100_000, help="hostile frames to inject (default 100000)")
    soak.add_argument("--seed", type=int, default=1)
    soak.add_argument("--scenario", help="scenario to run meanwhile (default the paper's)")
    soak.add_argument("--json", help="write the report as JSON to this file")
    soak.add_argument(
        "--flood-seconds", type=float, default=2.0, help="real-time flood phase, 0 to skip (default 2)"
    )
    design = commands.add_parser(
        "design", help="T-S model and certified LMI synthesis of the FFTC calibration"
    )
    design.add_argument("--profile", choices=tuple(PROFILES), default=DEFAULT_PROFILE)
    design.add_argument("--period", type=_positive_float, default=0.001, help="ECU control period in s")
    design.add_argument("--out", help="calibration file (default fftc-<profile>-<period>ms.json)")
    design.add_argument("--header", help="also write the gains as a C header")
    design.add_argument("--json", action="store_true", help="print the report as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "demo":
            return _demo(args)
        if args.command == "run":
            return _run(args, args.scenario)
        if args.command == "ecu":
            return _ecu(args)
        if args.command == "plant":
            return _plant(args)
        if args.command == "design":
            return _design(args)
        if args.command == "soak":
            return _soak(args)
        if args.command == "bench":
            return _bench(args)
        return _hub(args)
    except (ScenarioError, ProfileError, ContractError, CalibrationError) as exc:
        print(f"etv-hil: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (BusOpenError, RunError) as exc:
        print(f"etv-hil: error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("etv-hil: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
