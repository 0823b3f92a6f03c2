"""What the subcommands share: exit statuses, argument types, the run options and the progress line."""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import os
import sys
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from etv_hil.ecu.laws import ARITHMETIC
from etv_hil.tools.cli.parsing import EXIT_FAILURE as EXIT_FAILURE
from etv_hil.tools.cli.parsing import EXIT_USAGE as EXIT_USAGE
from etv_hil.tools.cli.parsing import Parser as Parser
from etv_hil.tools.cli.parsing import UsageError as UsageError
from etv_hil.tools.runtime.bus import (
    BusSettings,
    add_bus_arguments,
    is_in_process,
    names_a_bus,
    resolve_config,
    settings_from_args,
)
from etv_hil.tools.runtime.timing import MAX_CONTROL_PERIOD_S, MIN_CONTROL_PERIOD_S, MODES
from etv_hil.tools.runtime.transports import LOOPBACK_HOST

if TYPE_CHECKING:  # a run's modules (the CAN log's too), imported by the commands that run one: a node
    # starts without them
    from etv_hil.tools.runs.folder import RunResult
    from etv_hil.tools.testbench.node import TestBench
    from tqdm import tqdm


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_float(text: str) -> float:
    value = _number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    value = _number(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def control_period(text: str) -> float:
    """A control period in s, within the bounds a scenario has too."""
    value = _number(text)
    if not (math.isfinite(value) and MIN_CONTROL_PERIOD_S <= value <= MAX_CONTROL_PERIOD_S):
        raise argparse.ArgumentTypeError(
            f"expected a period in s from {MIN_CONTROL_PERIOD_S:g} to {MAX_CONTROL_PERIOD_S:g}, got {text!r}"
        )
    return value


def _integer(text: str, minimum: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    return _integer(text, 1, "an integer >= 1")


def non_negative_int(text: str) -> int:
    return _integer(text, 0, "an integer >= 0")


def output_folder(path: str | None, option: str) -> Path | None:
    """Make the folder a command will write (checked before any work, so no run is lost to it)."""
    if path is None:
        return None
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot create the folder: {exc.strerror}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: the folder is not writable")
    return folder


def output_file(path: str | None, option: str) -> Path | None:
    """A file a command will write: its folder must exist and be writable, and it no folder."""
    if path is None:
        return None
    file = Path(path)
    if file.is_dir():
        raise UsageError(f"{option} {path}: is a folder (expected a file name)")
    if file.exists() and not file.is_file():
        # a device or a FIFO: writing would replace the node (as root, /dev/null) or block
        raise UsageError(f"{option} {path}: exists and is not a regular file")
    parent = file.parent
    if not parent.is_dir():
        raise UsageError(f"{option} {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: the folder {parent} is not writable")
    return file


def input_file(path: str | None, option: str) -> Path | None:
    """A file a command reads: it must be a readable file."""
    if path is None:
        return None
    file = Path(path)
    if not file.is_file():
        raise UsageError(f"{option} {path}: {'is a folder' if file.is_dir() else 'no such file'}")
    if not os.access(file, os.R_OK):
        raise UsageError(f"{option} {path}: not readable")
    return file


def port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text!r}")
    return value


def add_bind_options(parser: argparse.ArgumentParser, server: str, verb: str, default_port: int) -> None:
    """``--host``, ``--allow-remote`` and ``--port`` of a server without authentication
    (``bind_address``)."""
    parser.add_argument(
        "--host",
        default=LOOPBACK_HOST,
        help=f"IP address to {verb} (default {LOOPBACK_HOST}); not a loopback one only with --allow-remote",
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help=f"allow a --host other machines can reach (the {server} has no authentication)",
    )
    parser.add_argument(
        "--port",
        type=port,
        default=default_port,
        help=f"TCP port (default {default_port}; 0 picks a free one)",
    )


def bind_address(host: str, allow_remote: bool, server: str = "hub") -> tuple[str, bool]:
    """The address a server (``hub``, ``panel``) binds for ``--host`` and whether other machines
    can reach it: a server without authentication binds the loopback unless ``--allow-remote``."""
    text = LOOPBACK_HOST if host == "localhost" else host.strip("[]")
    try:
        address = ipaddress.ip_address(text)
    except ValueError:
        raise UsageError(f"--host {host}: expected an IP address, e.g. {LOOPBACK_HOST}") from None
    remote = not address.is_loopback
    if remote and not allow_remote:
        raise UsageError(
            f"--host {host}: not a loopback address, and the {server} has no authentication "
            "(add --allow-remote to expose it anyway)"
        )
    return str(address), remote


def warn_remote(server: str, host: str, consequence: str) -> None:
    """The one-line warning of a server that listens where other machines reach it."""
    print(
        f"etv-hil {server}: warning: listening on {host}, reachable from other machines; the {server} "
        f"has no authentication: {consequence}",
        file=sys.stderr,
        flush=True,
    )


ARITHMETIC_METAVAR = "{" + ",".join(ARITHMETIC) + "}"


def arithmetic(text: str) -> str:
    """An ``--arith`` value; ``c`` needs a C compiler, checked here before anything runs."""
    if text not in ARITHMETIC:
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {', '.join(ARITHMETIC)})")
    if text == "c":
        from etv_hil.ecu.firmware.native import CompilerMissingError, c_compiler

        try:
            c_compiler()
        except CompilerMissingError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("--arith c: ")) from None
    return text


def add_run_options(command: argparse.ArgumentParser) -> None:
    """The options of the commands that run a scenario (``run``, ``demo``)."""
    from etv_hil.ecu.laws import registry  # the laws load with the command that runs one

    command.add_argument(
        "--mode", choices=MODES, help="lockstep (default) or realtime (the default with --external)"
    )
    command.add_argument("--controller", choices=registry.names(), help="override the scenario's controller")
    command.add_argument(
        "--arith", type=arithmetic, metavar=ARITHMETIC_METAVAR, help="override the scenario's FFTC arithmetic"
    )
    command.add_argument(
        "--calibration", help="ECU calibration file to run (default: the scenario's [ecu], else the plant's)"
    )
    command.add_argument("--out", help="run folder (default runs/<time>-<scenario>)")
    command.add_argument(
        "--in-process", action="store_true", help="all nodes in this process, on an in-process bus"
    )
    from etv_hil.tools.testbench.can_log import LOG_FORMATS

    command.add_argument(
        "--log",
        type=log_file,
        action="append",
        default=[],
        metavar="FILE.EXT",
        help="also write the CAN log as FILE (repeatable), in the format of its extension through "
        f"python-can's writers: {', '.join(LOG_FORMATS)} (mf4 with the DBC attached, needs the mf4 "
        "extra); a name without a folder goes in the run folder, a bare format is can.FORMAT there",
    )
    add_require_option(command)
    add_bus_arguments(command)


def add_require_option(command: argparse.ArgumentParser) -> None:
    command.add_argument(
        "--require",
        action="append",
        default=[],
        type=requirement,
        metavar="EXPR",
        help="a requirement the run must meet, as a campaign's: 'rms_error_rad < 0.02', 'no limp-home' "
        "(repeatable, beside the scenario's requirements); a failed one is exit status 1",
    )


def requirement(text: str) -> str:
    from etv_hil.tools.campaigns.requirements import parse_requirement

    try:
        return parse_requirement(text).text
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def judge(requirements: Sequence[str], result: RunResult, external: Collection[str] = ()) -> int:
    """The run's verdict as an exit status, said in lines on stdout and kept in ``metrics.json``
    (``requirements``, ``passed``): 1 when a node sent nothing (a device under test that never
    answered: no ``ECU_Command`` from the ECU, no frame the rows follow from the plant) or when a
    requirement failed, else 0."""
    from etv_hil.tools.campaigns.requirements import parse_requirement
    from etv_hil.tools.campaigns.results import scalar_metrics

    metrics = result.metrics
    silent = _silent_nodes(result, external)
    row = scalar_metrics(metrics, result.table)
    verdicts = []
    for text in dict.fromkeys(requirements):
        judged = parse_requirement(text)
        verdicts.append({"requirement": text, "value": row.get(judged.metric), "passed": judged.passed(row)})
    metrics["silent"] = silent
    metrics["requirements"] = verdicts
    metrics["passed"] = not silent and all(verdict["passed"] for verdict in verdicts)
    (result.folder / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    for verdict in verdicts:
        value = "not measured" if verdict["value"] is None else f"{verdict['value']:.6g}"
        print(f"requirement {verdict['requirement']}: {'met' if verdict['passed'] else 'FAILED'} ({value})")
    if silent:
        log(
            f"etv-hil: error: {' and '.join(silent)} sent nothing during the run (is it on the bus, "
            f"{metrics.get('transport')}?); the run is in {result.folder}"
        )
        return EXIT_FAILURE
    failed = [verdict for verdict in verdicts if not verdict["passed"]]
    if failed:
        log(f"etv-hil: {len(failed)} of {len(verdicts)} requirements failed; the run is in {result.folder}")
        return EXIT_FAILURE
    return 0


def _silent_nodes(result: RunResult, external: Collection[str]) -> list[str]:
    """The nodes that sent nothing: no finite duty from the ECU, no recorded step of the plant."""
    import numpy as np

    silent = []
    duty = result.table.get("duty_pct")
    if duty is None or not np.isfinite(duty).any():
        silent.append("the ECU" + (" under test" if "ecu" in external else ""))
    if not result.metrics.get("steps_recorded"):
        silent.append("the plant" + (" under test" if "plant" in external else ""))
    return silent


def log_file(text: str) -> str:
    """A ``--log`` value: a format (``asc``) or a file name whose extension names one."""
    from etv_hil.tools.testbench.can_log import LOG_FORMATS

    suffix = text if "." not in text and "/" not in text else Path(text).suffix.lstrip(".")
    if suffix.lower() not in LOG_FORMATS:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected a file name ending in .{', .'.join(LOG_FORMATS)} (or one of those formats)"
        )
    return text if "." in text or "/" in text else f"can.{text}"


def check_logs(args: argparse.Namespace) -> None:
    """The extra logs asked for can be written (before the run): the MF4 writer's package is
    there, a file outside the run folder has a writable folder, no file is named twice."""
    from etv_hil.tools.testbench.can_log import Mf4UnavailableError, check_mf4

    if any(Path(name).suffix.lower() == ".mf4" for name in args.log):
        try:
            check_mf4()
        except Mf4UnavailableError as exc:
            raise UsageError(str(exc)) from None
    for name in args.log:
        if Path(name).name == "can.blf" and Path(name).parent == Path():
            raise UsageError(f"--log {name}: every run writes can.blf in its folder already")
        if Path(name).parent != Path():
            output_file(name, "--log")
    if len(set(args.log)) != len(args.log):
        raise UsageError(f"--log: a file named twice ({', '.join(args.log)})")


def write_logs(args: argparse.Namespace, result: RunResult) -> None:
    """The extra logs of a finished run, from its can.blf (``tools.testbench.can_log.write_log``)."""
    from etv_hil.dbc import DBC_PATH
    from etv_hil.tools.testbench.can_log import write_log

    folder = result.folder
    for name in args.log:
        path = Path(name) if Path(name).parent != Path() else folder / name
        write_log(folder / "can.blf", path, DBC_PATH, result.metrics["mode"] == "lockstep")


def run_bus(args: argparse.Namespace) -> BusSettings | None:
    """The bus a run's nodes go on: the one the bus options (or python-can's configuration and
    environment) name, else None (the embedded hub, or the in-process bus)."""
    settings = settings_from_args(args, in_process=args.in_process)
    if not names_a_bus(settings):
        return None
    if args.in_process and not is_in_process(settings):
        interface = resolve_config(settings)["interface"]
        raise UsageError(
            f"--in-process: the loop in one process runs on its own bus or on python-can's virtual bus "
            f"(--interface virtual --channel NAME), not on {interface}: drop --in-process or the bus options"
        )
    return settings


def log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


BAR_FORMAT = "{percentage:3.0f}%|{bar}| {n:.2f} / {total:g} s simulated [{elapsed}<{remaining}]"


class Progress:
    """Progress on stderr in simulated seconds: a tqdm bar on a terminal, a line per 10 % when
    stderr is not one (a log, CI)."""

    def __init__(self) -> None:
        self.interactive = sys.stderr.isatty()
        self.shown = -1
        self._bar: tqdm | None = None

    def __call__(self, step: int, total: int, bench: TestBench) -> None:
        if self.interactive:
            if self._bar is None:
                from etv_hil.tools.runs.folder import terminal_bar

                self._bar = terminal_bar(round(total * bench.period_s, 3), sys.stderr, BAR_FORMAT)
            if step % 100 == 0 or step == total:
                self._bar.n = round(step * bench.period_s, 3)
                self._bar.refresh()
            if step == total:
                self._bar.close()
        elif int(step / total * 10) > self.shown:
            self.shown = int(step / total * 10)
            print(f"  {self.shown * 10:3d} % of {total * bench.period_s:g} s", file=sys.stderr, flush=True)


def _format(value: object, scale: float = 1.0, digits: int = 3) -> str:
    return "-" if value is None else f"{float(value) * scale:.{digits}f}"  # type: ignore[arg-type]


def print_summary(result: RunResult) -> None:
    m = result.metrics
    # An external ECU runs a controller of its own, which this host does not know.
    external = "ecu" in m.get("external", [])  # type: ignore[operator]
    controller = "of the external ECU" if external else m["controller"]
    print(f"\nrun folder: {result.folder}")
    print(
        f"scenario {m['scenario']}, controller {controller}, {m['mode']} over {m['transport']}, "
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
    ecu = (
        "the ECU is external (its own counts stay in it)"
        if "ecu" in m.get("external", [])  # type: ignore[operator]
        else f"ECU frames received {m['frames_rx']}, rejected {m['frames_rejected']}; "
        f"deadline misses {m['deadline_misses']}"
    )
    print(f"\nRMS tracking error {_format(m['rms_error_rad'], math.degrees(1), 2)} deg; {ecu}")
    for name in m.get("second_senders") or []:  # type: ignore[union-attr]
        print(
            f"warning: {name} seems to come from two senders (their alive counters interleave): "
            "is a second ECU or plant on this bus?",
            file=sys.stderr,
        )
    for verdict in m.get("expect_dtc", []):  # type: ignore[union-attr]
        status = "not read" if verdict["status"] is None else f"status 0x{verdict['status']:02X}"
        outcome = "as expected" if verdict["passed"] else "NOT as expected"
        print(f"expected DTC {verdict['code']} at {verdict['at_s']:g} s: {status}, {outcome}")
    host = m.get("host")
    # Only a reception timeout is judged against the host (a jam or a sensor fault is the ECU's).
    evidence = host.get("evidence") if isinstance(host, dict) else None
    if isinstance(host, dict) and isinstance(evidence, dict):
        cause, gap_ms = host["limp_home_cause"], evidence["gap_s"] * 1e3
        kind = "setpoint" if cause == "SetpointTimeout" else "position"
        timeout = f"the {evidence['timeout_s'] * 1e3:g} ms {kind} timeout"
        if evidence["gap"] == "ecu_position":
            why = f"the ECU went {gap_ms:.1f} ms without a position frame"
        else:
            why = f"a process here was {gap_ms:.1f} ms late"
        if host["limp_home_caused_by_host"]:
            print(f"limp-home ({host['limp_home_cause']}) caused by this host: {why}, beyond {timeout}")
        else:
            print(
                f"limp-home ({host['limp_home_cause']}) NOT explained by this host: {why}, within {timeout}"
            )
