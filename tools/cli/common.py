"""What the subcommands share: exit statuses, argument types, the run options and the progress line."""

from __future__ import annotations

import argparse
import math
import sys

from etv_hil.ecu.laws import ARITHMETIC, CONTROLLERS
from etv_hil.tools.runs.folder import RunResult
from etv_hil.tools.runtime.assembly import MODES
from etv_hil.tools.testbench.node import TestBench

EXIT_USAGE = 2
EXIT_FAILURE = 1


class UsageError(ValueError):
    """Options that do not go together; the message names them (exit status 2)."""


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text!r}")
    return value


def add_run_options(command: argparse.ArgumentParser) -> None:
    """The options of the commands that run a scenario (``run``, ``demo``)."""
    command.add_argument("--mode", choices=MODES, default="lockstep", help="lockstep (default) or realtime")
    command.add_argument(
        "--controller", choices=tuple(CONTROLLERS), help="override the scenario's controller"
    )
    command.add_argument("--arith", choices=ARITHMETIC, help="override the scenario's FFTC arithmetic")
    command.add_argument(
        "--calibration", help="ECU calibration file to run (default: the scenario's [ecu], else the plant's)"
    )
    command.add_argument("--out", help="run folder (default runs/<time>-<scenario>)")
    command.add_argument(
        "--in-process", action="store_true", help="all nodes in this process on the python-can virtual bus"
    )


def log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class Progress:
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
