"""``etv-hil soak``: fuzz the running ECU with random and mutated frames; exit 1 on any crash."""

from __future__ import annotations

import argparse
import json

from etv_hil.tools.cli.common import (
    EXIT_FAILURE,
    non_negative_float,
    non_negative_int,
    output_file,
    positive_int,
)
from etv_hil.tools.runtime import interruption
from etv_hil.tools.testbench.scenario import builtin_scenario, load_scenario


def register(commands: argparse._SubParsersAction) -> None:
    soak = commands.add_parser("soak", help="fuzz the running ECU with random and mutated frames (lockstep)")
    soak.add_argument(
        "--frames", type=positive_int, default=100_000, help="hostile frames to inject (default 100000)"
    )
    soak.add_argument("--seed", type=non_negative_int, default=1)
    soak.add_argument("--scenario", help="scenario to run meanwhile (default the paper's)")
    soak.add_argument("--json", help="write the report as JSON to this file")
    soak.add_argument(
        "--flood-seconds",
        type=non_negative_float,
        default=2.0,
        help="real-time flood phase, 0 to skip (default 2)",
    )
    soak.set_defaults(handler=run)


def _listing(counts: dict[str, int]) -> str:
    return ", ".join(f"{key} {value}" for key, value in counts.items()) or "none"


def run(args: argparse.Namespace) -> int:
    from etv_hil.tools.checks.soak import flood_deadlines, run_soak

    report_file = output_file(args.json, "--json")
    scenario = builtin_scenario("paper") if args.scenario is None else load_scenario(args.scenario)
    # A signal ends the soak early: the report of what ran is still printed and written.
    with interruption.graceful():
        report = run_soak(scenario, args.frames, args.seed).to_json()
        if args.flood_seconds > 0 and not interruption.requested():
            report["flood"] = flood_deadlines(scenario, args.flood_seconds)
    if report_file is not None:
        report_file.write_text(json.dumps(report, indent=2) + "\n")
    print(f"frames injected    {report['frames_injected']} ({_listing(report['injected_by_kind'])})")  # type: ignore[arg-type]
    print(f"frames rejected    {report['frames_rejected_total']} ({_listing(report['frames_rejected'])})")  # type: ignore[arg-type]
    print(f"ECU steps          {report['ecu_steps']}")
    print(f"reactions          {_listing(report['reactions'])}")  # type: ignore[arg-type]
    print(f"crashes            {report['crashes']}")
    print(f"unsafe commands    {report['unsafe_commands']}")
    print(f"wall time          {report['wall_time_s']:.1f} s")
    if "flood" in report:
        f = report["flood"]
        print(
            f"flood              {f['frames_flooded']} foreign frames in {f['seconds']:g} s of real time: "  # type: ignore[index]
            f"ECU deadline misses {f['deadline_misses']} of {f['ecu_steps']} periods "  # type: ignore[index]
            f"(without: {f['deadline_misses_without_flood']} of {f['ecu_steps_without_flood']})"  # type: ignore[index]
        )
    interruption.raise_if_requested("the report above covers what ran")
    return 0 if report["crashes"] == 0 and report["unsafe_commands"] == 0 else EXIT_FAILURE
