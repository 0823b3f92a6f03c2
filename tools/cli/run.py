"""``etv-hil run SCENARIO.toml``: run any scenario file."""

from __future__ import annotations

import argparse
from pathlib import Path

from etv_hil.ecu.firmware.native import CompilerMissingError, c_compiler
from etv_hil.tools.cli.common import (
    Progress,
    UsageError,
    add_run_options,
    log,
    output_folder,
    print_summary,
    run_bus,
)
from etv_hil.tools.design.store import scenario_calibration
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.runs.processes import run_processes
from etv_hil.tools.testbench.scenario import Scenario, load_scenario


def register(commands: argparse._SubParsersAction) -> None:
    run = commands.add_parser("run", help="run a scenario file")
    run.add_argument("scenario", help="scenario TOML file")
    add_run_options(run)
    run.set_defaults(handler=lambda args: run_scenario(args, load_scenario(args.scenario)))


def run_scenario(args: argparse.Namespace, scenario: Scenario) -> int:
    if args.in_process and args.mode != "lockstep":
        raise UsageError("--in-process runs in lockstep only")
    if args.arith is None and scenario.arith == "c":
        # the scenario's own arith = "c" needs a compiler as much as --arith c, checked as early
        try:
            c_compiler()
        except CompilerMissingError as exc:
            reason = str(exc).removeprefix("--arith c: ")
            raise UsageError(f'{scenario.source}: controller.arith = "c": {reason}') from None
    bus = run_bus(args)
    override = Path(args.calibration) if args.calibration else None
    calibration_path, calibration = scenario_calibration(scenario, override, log)
    out = output_folder(args.out, "--out")
    if args.in_process:
        result = run_in_process(
            scenario, out, args.controller, Progress(), arith=args.arith, calibration=calibration
        )
    else:
        result = run_processes(
            scenario,
            args.mode,
            out,
            args.controller,
            Progress(),
            arith=args.arith,
            calibration_path=calibration_path,
            bus=bus,
        )
    print_summary(result)
    return 0
