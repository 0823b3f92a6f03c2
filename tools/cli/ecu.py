"""``etv-hil ecu``: the virtual ECU alone on a bus, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from etv_hil.plant_emulator.profiles import DEFAULT_PROFILE, PROFILES
from etv_hil.tools.cli import COMMANDS
from etv_hil.tools.cli.common import (
    ARITHMETIC_METAVAR,
    UsageError,
    arithmetic,
    control_period,
    log,
    non_negative_float,
)
from etv_hil.tools.runtime.assembly import build_ecu, serve
from etv_hil.tools.runtime.bus import HUB_WAIT_S, add_bus_arguments, settings_from_args
from etv_hil.tools.runtime.timing import DEFAULT_CONTROL_PERIOD_S, MODES

if TYPE_CHECKING:  # loaded by the ECU's command: the plant's, which shares the node options, does not
    from etv_hil.ecu.calibration import EcuCalibration


def add_node_options(command: argparse.ArgumentParser, default_mode: str) -> None:
    """The options every node command has: its scheduler, the JSON announcements, the bus."""
    command.add_argument("--mode", choices=MODES, default=default_mode, help=f"default {default_mode}")
    command.add_argument("--announce", action="store_true", help="print JSON ready/stopped lines on stdout")
    command.add_argument(
        "--hub-wait",
        type=non_negative_float,
        default=HUB_WAIT_S,
        metavar="S",
        help=f"wait up to S seconds for a hub that is not there yet (default {HUB_WAIT_S:g})",
    )
    add_bus_arguments(command, from_config=True)


def add_calibration_options(command: argparse.ArgumentParser) -> None:
    """--profile and --period of a shipped (or designed once) calibration, or --calibration FILE."""
    command.add_argument(
        "--profile",
        choices=tuple(PROFILES),
        default=DEFAULT_PROFILE,
        help="run the nominal calibration of this throttle (shipped, or designed once into the cache)",
    )
    command.add_argument(
        "--period",
        type=control_period,
        help=f"control period in s (default {DEFAULT_CONTROL_PERIOD_S:g}, or the file's)",
    )
    command.add_argument(
        "--calibration", help="calibration file to run instead (from `etv-hil design --out`)"
    )


def calibration_from_args(args: argparse.Namespace) -> EcuCalibration:
    """The calibration the options of ``add_calibration_options`` name."""
    from etv_hil.ecu.calibration import load_calibration

    if args.calibration:
        calibration = load_calibration(args.calibration)
        if args.period is not None and not math.isclose(args.period, calibration.period_s, rel_tol=1e-9):
            raise UsageError(
                f"--period {args.period:g}: the calibration {args.calibration} "
                f"is for {calibration.period_s:g} s"
            )
        return calibration
    from etv_hil.tools.design.store import calibration_for  # a file given is run as it is: no design

    period = DEFAULT_CONTROL_PERIOD_S if args.period is None else args.period
    return load_calibration(calibration_for(args.profile, period, log))


def register(commands: argparse._SubParsersAction) -> None:
    from etv_hil.ecu.laws import registry  # the ECU's command only: the plant shares the node options

    ecu = commands.add_parser("ecu", help=COMMANDS["ecu"])
    ecu.add_argument("--controller", choices=registry.names(), default="pid")
    ecu.add_argument(
        "--arith",
        type=arithmetic,
        metavar=ARITHMETIC_METAVAR,
        default="fixed",
        help="FFTC/PDC arithmetic (default fixed)",
    )
    add_calibration_options(ecu)
    clock = ecu.add_mutually_exclusive_group()
    clock.add_argument(
        "--lock-to-sensor",
        dest="own_clock",
        action="store_false",
        help="real time: step on each TB_Sensors frame, as rusEFI's loop is locked to its ADC "
        "(the default, chosen by measurement: etv-hil bench --schedulers)",
    )
    clock.add_argument(
        "--own-clock",
        dest="own_clock",
        action="store_true",
        help="real time: step on the ECU's own clock (the calibration's period) with the latest frames",
    )
    ecu.add_argument(
        "--no-setpoint-barrier",
        action="store_true",
        help="lockstep: step on the sensor frame alone, using the latest setpoint",
    )
    ecu.add_argument(
        "--nvm",
        metavar="FILE",
        type=Path,
        help="the ECU's NVM file: its DTC memory and written identifiers survive a restart "
        "(created if missing; default: none, the memory lives in RAM; runs keep it in their folder)",
    )
    ecu.add_argument(
        "--xcp-fd",
        action="store_true",
        help="its XCP slave on CAN FD (64-byte commands and DAQ packets; default classic CAN, 8 bytes)",
    )
    add_node_options(ecu, "realtime")
    ecu.set_defaults(handler=run, own_clock=False)


def run(args: argparse.Namespace) -> int:
    bus = settings_from_args(args)
    calibration = calibration_from_args(args)
    # The setpoint barrier belongs to lockstep; in real time the latest setpoint is used.
    barrier = args.mode == "lockstep" and not args.no_setpoint_barrier
    node = build_ecu(
        calibration,
        args.controller,
        args.arith,
        wait_for_setpoint=barrier,
        nvm_path=args.nvm,
        xcp_fd=args.xcp_fd,
    )
    serve(
        "ecu",
        node,
        bus,
        args.mode,
        calibration.period_s,
        args.announce,
        locked=not args.own_clock,
        hub_wait_s=args.hub_wait,
    )
    return 0
