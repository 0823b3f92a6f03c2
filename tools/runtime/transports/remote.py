"""The embedded loopback hub: python-can-remote's server on 127.0.0.1 with a virtual backend.

Every client (``interface="remote"``, ``channel="ws://127.0.0.1:PORT/"``) gets its own virtual bus
on one shared channel, so a frame one process sends reaches every other process, never itself.
The hub binds the loopback address only unless told otherwise.
"""

from __future__ import annotations

import logging
import sys

from can_remote import RemoteServer
from etv_hil.tools.runtime.transports import LOOPBACK_HOST, REMOTE_VIRTUAL_CHANNEL
from etv_hil.tools.runtime.transports.server import BackgroundServer

GIL_SWITCH_INTERVAL_S = 1e-4


class RemoteHub(BackgroundServer):
    """python-can-remote's server on a virtual channel; ``url`` is the channel clients connect to."""

    def __init__(
        self, host: str = LOOPBACK_HOST, port: int = 0, channel: str = REMOTE_VIRTUAL_CHANNEL
    ) -> None:
        # can_remote logs every connection at INFO; the nodes report what matters themselves.
        logging.getLogger("can_remote").setLevel(logging.WARNING)
        # The server relays each frame through two threads per client; with the default 5 ms GIL
        # switch interval a frame can wait several ms for a thread to run.
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        self._server = RemoteServer(host, port, interface="virtual", channel=channel)
        self.host = host
        self.port = int(self._server.server_port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}/"

    def serve_forever(self) -> None:
        self._server.serve_forever(poll_interval=0.05)

    def halt(self) -> None:
        self._server.shutdown()
        self._server.server_close()
