"""``etv-hil hub``: the embedded loopback hub between processes, until SIGINT/SIGTERM.

The hub has no authentication: any process that reaches its port can put frames on the bus (and
E2E Profile 1 protects against corruption, not forgery). It binds the loopback address unless told
otherwise, and another address needs ``--allow-remote``, with a warning.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from typing import TYPE_CHECKING

from etv_hil.tools.cli import COMMANDS
from etv_hil.tools.cli.common import (
    EXIT_FAILURE,
    UsageError,
    add_bind_options,
    bind_address,
    positive_int,
    warn_remote,
)
from etv_hil.tools.runtime.interruption import StopRequest
from etv_hil.tools.runtime.timing import CpuMeter
from etv_hil.tools.runtime.transports import DEFAULT_HUB_PORT, REMOTE_VIRTUAL_CHANNEL
from etv_hil.tools.runtime.transports.etvhub import DEFAULT_MAX_CLIENTS, EtvHub

if TYPE_CHECKING:  # python-can-remote's server and client load with --transport remote only
    from etv_hil.tools.runtime.transports.remote import RemoteHub


def register(commands: argparse._SubParsersAction) -> None:
    hub = commands.add_parser("hub", help=COMMANDS["hub"])
    add_bind_options(hub, "hub", "bind", DEFAULT_HUB_PORT)
    hub.add_argument(
        "--max-clients",
        type=positive_int,
        default=DEFAULT_MAX_CLIENTS,
        help=f"etvhub: clients at the most (default {DEFAULT_MAX_CLIENTS}); more are refused",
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
    host, remote = bind_address(args.host, args.allow_remote)
    try:
        if args.transport == "remote":
            from etv_hil.tools.runtime.transports.remote import RemoteHub

            hub: RemoteHub | EtvHub = RemoteHub(host, args.port, args.hub_channel)
            interface, channel = "remote", hub.url
        else:
            hub = EtvHub(host, args.port, max_clients=args.max_clients)
            interface, channel = "etvhub", hub.channel
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise UsageError(f"--host {args.host} --port {args.port}: cannot bind: {reason}") from None
    if remote:
        warn_remote("hub", host, "any peer can put frames on the bus")
    return serve(hub, interface, channel, args.announce)


def serve(hub: RemoteHub | EtvHub, interface: str, channel: str, announce: bool) -> int:
    """Relay until SIGINT or SIGTERM; exit 1 if the hub's thread dies."""
    stop = StopRequest()  # set by a signal handler: no lock (interruption.StopRequest)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    hub.start()
    if announce:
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
    if announce:
        statistics: dict[str, object] = cpu.summary()
        if isinstance(hub, EtvHub):
            statistics |= {"connections": dict(hub.counts)}
        print(json.dumps({"event": "stopped", "node": "hub", "statistics": statistics}), flush=True)
    return 0
