"""``etv-hil soak``: fuzz the running ECU with random and mutated frames; exit 1 on any crash.

``etv-hil soak --hub``: attack the etvhub hub through raw sockets while well-behaved clients relay
frames; exit 1 if it crashed or kept a stalled reader."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from etv_hil.tools.cli import COMMANDS
from etv_hil.tools.cli.common import (
    EXIT_FAILURE,
    UsageError,
    log,
    non_negative_float,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
)
from etv_hil.tools.runtime import interruption
from etv_hil.tools.runtime.transports import parse_hub_channel
from etv_hil.tools.testbench.scenario import builtin_scenario, load_scenario


def register(commands: argparse._SubParsersAction) -> None:
    soak = commands.add_parser("soak", help=COMMANDS["soak"])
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
    soak.add_argument(
        "--hub",
        action="store_true",
        help="attack the etvhub hub instead: resets, a stalled reader and a flood, beside a relaying pair",
    )
    soak.add_argument(
        "--hub-channel", help="--hub: HOST:PORT of a running hub to attack (default: start one)"
    )
    soak.add_argument(
        "--resets", type=positive_int, help="--hub: connect-then-reset connections (default 10000)"
    )
    soak.add_argument(
        "--reset-rate",
        type=positive_float,
        help="--hub: resets per second in the attack windows (default 2000)",
    )
    soak.set_defaults(handler=run)


HUB_OPTIONS = (("hub_channel", "--hub-channel"), ("resets", "--resets"), ("reset_rate", "--reset-rate"))


def _listing(counts: dict[str, int]) -> str:
    return ", ".join(f"{key} {value}" for key, value in counts.items()) or "none"


def run(args: argparse.Namespace) -> int:
    report_file = output_file(args.json, "--json")
    if args.hub:
        return run_hub(args, report_file)
    for key, option in HUB_OPTIONS:
        if getattr(args, key) is not None:
            raise UsageError(f"{option}: only with --hub")

    from etv_hil.tools.checks.soak import flood_deadlines, run_soak

    scenario = builtin_scenario("paper") if args.scenario is None else load_scenario(args.scenario)
    # A signal ends the soak early: the report of what ran is still printed and written.
    with interruption.graceful():
        # Said once the handlers are in and the ECU runs: a signal from now on ends the soak with
        # its report (a test waits for this line, never for a fixed time).
        started = (
            f"etv-hil soak: {args.frames} hostile frames into the running ECU; a signal stops it, reported"
        )
        report = run_soak(scenario, args.frames, args.seed, on_started=lambda: log(started)).to_json()
        if args.flood_seconds > 0 and not interruption.requested():
            report["flood"] = flood_deadlines(scenario, args.flood_seconds)
    if report_file is not None:
        report_file.write_text(json.dumps(report, indent=2) + "\n")
    _print_report(report)
    interruption.raise_if_requested("the report above covers what ran")
    return 0 if report["crashes"] == 0 and report["unsafe_commands"] == 0 else EXIT_FAILURE


def _print_report(report: dict[str, object]) -> None:
    """The soak's report, one line a figure."""
    print(f"frames injected    {report['frames_injected']} ({_listing(report['injected_by_kind'])})")  # type: ignore[arg-type]
    print(f"frames rejected    {report['frames_rejected_total']} ({_listing(report['frames_rejected'])})")  # type: ignore[arg-type]
    diagnostics: dict[str, int] = report.get("diagnostics", {})  # type: ignore[assignment]
    if diagnostics:
        isotp_errors = sum(v for k, v in diagnostics.items() if k.startswith("isotp_"))
        nrcs = {k.removeprefix("nrc_"): v for k, v in diagnostics.items() if k.startswith("nrc_")}
        print(
            f"diagnostics        {diagnostics.get('frames_rx', 0)} frames on the request IDs: "
            f"{diagnostics.get('requests', 0)} UDS requests served (NRC {_listing(nrcs)}), "
            f"{diagnostics.get('frames_not_classic_data', 0)} not data frames, {isotp_errors} ISO-TP errors, "
            f"{diagnostics.get('frames_dropped', 0)} dropped"
        )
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
        print(
            f"tester             {f['tester_requests_served']} UDS requests served: "  # type: ignore[index]
            f"ECU deadline misses {f['deadline_misses_with_tester']} of {f['ecu_steps_with_tester']} periods"  # type: ignore[index]
        )


def run_hub(args: argparse.Namespace, report_file: Path | None) -> int:
    from etv_hil.tools.checks.hub_soak import format_hub_report, run_hub_soak

    if args.hub_channel is not None:
        try:
            parse_hub_channel(args.hub_channel)
        except ValueError as exc:
            raise UsageError(f"--hub-channel {args.hub_channel!r}: {exc}") from None
    report = run_hub_soak(args.hub_channel, args.resets or 10_000, args.reset_rate or 2000.0)
    if report_file is not None:
        report_file.write_text(json.dumps(report, indent=2) + "\n")
    print(format_hub_report(report))
    return 0 if report["crashes"] == 0 and report["stalled_reader_kept"] else EXIT_FAILURE
