"""``etv-hil panel [SCENARIO] [bus]``: a live panel in the browser to drive the throttle by hand.

A local web server (``tools.panel.server``) in front of the panel's own loop (``tools.panel.loop``:
plant, ECU and bench in this process, paced to the wall clock), or, with bus options, attached to
a bus as the test bench of the ECU and the plant there (``tools.panel.attached``). Like the hub, it has no
authentication, so it binds the loopback address unless ``--allow-remote``, and then warns.
Runs until SIGINT/SIGTERM, or ``--stop-after`` seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

from etv_hil.tools.cli import COMMANDS
from etv_hil.tools.cli.common import (
    ARITHMETIC_METAVAR,
    UsageError,
    add_bind_options,
    arithmetic,
    bind_address,
    input_file,
    output_folder,
    positive_float,
    positive_int,
    warn_remote,
)
from etv_hil.tools.panel.loop import SPEED_RANGE, PanelLoop, default_scenario
from etv_hil.tools.panel.server import DEFAULT_MAX_CLIENTS, PanelServer, listening_socket, uvicorn_server
from etv_hil.tools.runtime.bus import add_bus_arguments, names_a_bus, settings_from_args
from etv_hil.tools.testbench.scenario import load_scenario

DEFAULT_PORT = 8050


def speed(text: str) -> float:
    value = positive_float(text)
    low, high = SPEED_RANGE
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"expected {low:g} to {high:g} (times real time), got {text!r}")
    return value


def register(commands: argparse._SubParsersAction) -> None:
    from etv_hil.ecu.laws import registry

    panel = commands.add_parser(
        "panel",
        help=COMMANDS["panel"],
    )
    panel.add_argument(
        "scenario",
        nargs="?",
        help="scenario file for the plant, the ECU and scheduled faults (its reference is not used: "
        "the target is the panel's); default: the loh2013 throttle with the fixed-point FFTC",
    )
    panel.add_argument("--controller", choices=registry.names(), help="override the scenario's controller")
    panel.add_argument(
        "--arith", type=arithmetic, metavar=ARITHMETIC_METAVAR, help="override the scenario's FFTC arithmetic"
    )
    panel.add_argument(
        "--calibration", help="ECU calibration file (default: the scenario's [ecu], else the plant's)"
    )
    add_bind_options(panel, "panel", "serve on", DEFAULT_PORT)
    panel.add_argument(
        "--speed", type=speed, default=1.0, help="simulated seconds per wall second (default 1)"
    )
    panel.add_argument("--out", default="runs", help="where recordings go (default runs/), one folder each")
    panel.add_argument(
        "--max-clients",
        type=positive_int,
        default=DEFAULT_MAX_CLIENTS,
        help=f"pages at once at the most (default {DEFAULT_MAX_CLIENTS}); more are refused",
    )
    panel.add_argument(
        "--stop-after", type=positive_float, metavar="S", help="stop by itself after S seconds"
    )
    panel.add_argument("--announce", action="store_true", help="print JSON ready and stopped lines on stdout")
    add_bus_arguments(panel)
    panel.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    host, remote = bind_address(args.host, args.allow_remote, "panel")
    settings = settings_from_args(args)
    bus = settings if names_a_bus(settings) else None
    if bus is not None:
        for option, value in (("--controller", args.controller), ("--arith", args.arith)):
            if value is not None:
                raise UsageError(
                    f"{option}: attached to a bus, the panel drives the ECU there; drop {option}"
                )
    scenario = load_scenario(args.scenario) if args.scenario else default_scenario()
    calibration = input_file(args.calibration, "--calibration")
    runs = output_folder(args.out, "--out")
    assert runs is not None
    try:
        sock = listening_socket(host, args.port)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise UsageError(f"--host {args.host} --port {args.port}: cannot serve: {reason}") from None
    bound_port = sock.getsockname()[1]
    url = f"http://{f'[{host}]' if ':' in host else host}:{bound_port}/"
    if remote:
        warn_remote("panel", host, "any peer can drive the throttle and write run folders")
    panel = PanelLoop(
        scenario,
        controller=args.controller,
        arith=args.arith,
        calibration=calibration,
        speed=args.speed,
        bus=bus,
    )

    def ready() -> None:
        panel.start()  # once the server is up: starting it is no load on the paced loop
        if args.announce:
            print(json.dumps({"event": "ready", "node": "panel", "url": url}), flush=True)
        print(
            f"etv-hil panel: {url} ("
            + (
                f"attached to {panel.attached_to}"
                if panel.attached_to
                else f"{panel.controller} {panel.arith}"
            )
            + f", scenario {scenario.name}); "
            f"recordings go to {runs}; Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )

    server = PanelServer(panel, Path(runs), args.max_clients, on_ready=ready)
    web = uvicorn_server(server.app)
    if args.stop_after is not None:
        timer = threading.Timer(args.stop_after, lambda: setattr(web, "should_exit", True))
        timer.daemon = True
        timer.start()
    try:
        web.run(sockets=[sock])
    finally:
        recording = panel.recording
        panel.close()
        sock.close()
    if recording is not None:
        print(f"etv-hil panel: the recording in progress is in {recording}", file=sys.stderr, flush=True)
    if args.announce:
        statistics = {
            "simulated_s": panel.time_s,
            "max_lag_s": panel.max_lag_s,
            "slips": panel.slips,
            "pages_refused": server.refused,
        }
        print(json.dumps({"event": "stopped", "node": "panel", "statistics": statistics}), flush=True)
    return 0
