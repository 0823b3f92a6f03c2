"""``etv-hil hub``: the embedded loopback hub between processes, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from etv_hil.tools.cli.common import EXIT_FAILURE, port
from etv_hil.tools.runtime.timing import CpuMeter
from etv_hil.tools.runtime.transports import DEFAULT_HUB_PORT, LOOPBACK_HOST, REMOTE_VIRTUAL_CHANNEL
from etv_hil.tools.runtime.transports.etvhub import EtvHub
from etv_hil.tools.runtime.transports.remote import RemoteHub


def register(commands: argparse._SubParsersAction) -> None:
    hub = commands.add_parser(
        "hub", help="run the loopback hub between processes (etvhub, or python-can-remote's server)"
    )
    hub.add_argument("--host", default=LOOPBACK_HOST, help=f"address to bind (default {LOOPBACK_HOST})")
    hub.add_argument(
        "--port",
        type=port,
        default=DEFAULT_HUB_PORT,
        help=f"TCP port (default {DEFAULT_HUB_PORT}; 0 picks a free one)",
    )
    hub.add_argument(
        "--hub-channel", default=REMOTE_VIRTUAL_CHANNEL, help="remote: the virtual channel behind the server"
    )
    hub.add_argument(
        "--transport",
        choices=("etvhub", "remote"),
        default="etvhub",
        help="etvhub (default, lean TCP relay) or remote (python-can-remote's websocket server)",
    )
    hub.add_argument("--announce", action="store_true", help="print a JSON ready line on stdout")
    hub.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if args.transport == "remote":
        hub: RemoteHub | EtvHub = RemoteHub(args.host, args.port, args.hub_channel)
        interface, channel = "remote", hub.url
    else:
        hub = EtvHub(args.host, args.port)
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
    cpu = CpuMeter()
    while not stop.wait(0.2):
        if not hub.running:
            # Its thread died (the traceback is on stderr): a hub that relays nothing must not
            # look alive to the nodes' orchestrator.
            print("etv-hil: error: the hub stopped relaying", file=sys.stderr)
            return EXIT_FAILURE
    hub.stop()
    if args.announce:
        print(json.dumps({"event": "stopped", "node": "hub", "statistics": cpu.summary()}), flush=True)
    return 0
