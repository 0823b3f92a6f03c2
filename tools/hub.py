"""The embedded loopback hub: python-can-remote's server on 127.0.0.1 with a virtual backend.

Every client (``interface="remote"``, ``channel="ws://127.0.0.1:PORT/"``) gets its own virtual bus
on one shared channel, so a frame one process sends reaches every other process, never itself.
The hub binds the loopback address only unless told otherwise.
"""

from __future__ import annotations

import logging
import sys
import threading
from typing import TYPE_CHECKING

from can_remote import RemoteServer

from tools.bus import LOOPBACK_HOST

if TYPE_CHECKING:  # typing.Self is Python 3.11; annotations are not evaluated at run time
    from typing import Self

HUB_CHANNEL = "etv-hil"
GIL_SWITCH_INTERVAL_S = 1e-4


class BackgroundServer:
    """A server run in a daemon thread: ``start``/``stop`` or ``with``. Subclasses provide
    ``serve_forever`` and ``halt`` (make ``serve_forever`` return and release the socket)."""

    _thread: threading.Thread | None = None

    def serve_forever(self) -> None:
        raise NotImplementedError

    def halt(self) -> None:
        raise NotImplementedError

    def start(self) -> Self:
        self._thread = threading.Thread(target=self.serve_forever, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> None:
        self.halt()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()


class Hub(BackgroundServer):
    """python-can-remote's server on a virtual channel; ``url`` is the channel clients connect to."""

    def __init__(self, host: str = LOOPBACK_HOST, port: int = 0, channel: str = HUB_CHANNEL) -> None:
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
