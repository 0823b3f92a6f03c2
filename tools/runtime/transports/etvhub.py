"""A lean loopback CAN hub between processes, and its python-can interface ``etvhub``.

python-can-remote relays frames as JSON-framed websocket messages through two threads per client;
measured here, its ping-pong floor is about 2200 round trips a second and the hub takes 60 % of a
core in a 1 kHz loop. This hub is one single-threaded ``selectors`` loop on 127.0.0.1 that relays
fixed 22-byte records (timestamp, ID, flags, DLC, 8 data bytes) from each client to all the others,
and the client is a small ``can.BusABC``, registered as the python-can interface ``etvhub``
(``interface="etvhub", channel="127.0.0.1:PORT"``), so every node can use it unchanged.
"""

from __future__ import annotations

import select
import selectors
import socket
import struct
import threading
import time

import can
from etv_hil.tools.runtime.transports import LOOPBACK_HOST
from etv_hil.tools.runtime.transports.server import BackgroundServer

RECORD = struct.Struct("<dIBB8s")
"""timestamp (s), arbitration ID, flags, DLC, data."""
EXTENDED, REMOTE, ERROR = 1, 2, 4
WELCOME = 0x80
"""Flag of the record the hub sends a new client once it relays to it: a client that has it
misses no frame sent after its constructor returns."""


def pack(frame: can.Message) -> bytes:
    flags = (EXTENDED if frame.is_extended_id else 0) | (REMOTE if frame.is_remote_frame else 0)
    flags |= ERROR if frame.is_error_frame else 0
    timestamp = frame.timestamp or time.time()
    return RECORD.pack(timestamp, frame.arbitration_id, flags, frame.dlc, bytes(frame.data[:8]))


def unpack(record: bytes, channel: str) -> can.Message:
    timestamp, arbitration_id, flags, dlc, data = RECORD.unpack(record)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & EXTENDED),
        is_remote_frame=bool(flags & REMOTE),
        is_error_frame=bool(flags & ERROR),
        dlc=dlc,
        data=data[: min(dlc, 8)] if not flags & REMOTE else b"",
        channel=channel,
        is_rx=True,
    )


class EtvHub(BackgroundServer):
    """Relays every record a client sends to every other client."""

    def __init__(self, host: str = LOOPBACK_HOST, port: int = 0) -> None:
        self._listener = socket.create_server((host, port))
        self._listener.setblocking(False)
        self.host, self.port = self._listener.getsockname()[:2]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ)
        self._clients: dict[socket.socket, bytearray] = {}
        self._stop = threading.Event()

    @property
    def channel(self) -> str:
        return f"{self.host}:{self.port}"

    def serve_forever(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._selector.select(timeout=0.05):
                if key.fileobj is self._listener:
                    self._accept()
                elif key.fileobj in self._clients:
                    self._relay(key.fileobj)  # type: ignore[arg-type]
        for client in list(self._clients):
            self._drop(client)
        self._selector.close()
        self._listener.close()

    def _accept(self) -> None:
        client, _ = self._listener.accept()
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client.setblocking(True)
        self._clients[client] = bytearray()
        self._selector.register(client, selectors.EVENT_READ)
        client.sendall(RECORD.pack(0.0, 0, WELCOME, 0, bytes(8)))

    def _drop(self, client: socket.socket) -> None:
        # A client can fail twice in one round of events (a relay to it fails, then its own read
        # event comes up): the second time it is already gone.
        if self._clients.pop(client, None) is None:
            return
        self._selector.unregister(client)
        client.close()

    def _relay(self, client: socket.socket) -> None:
        try:
            chunk = client.recv(65536)
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(client)
            return
        pending = self._clients[client]
        pending += chunk
        whole = len(pending) - len(pending) % RECORD.size
        if not whole:
            return
        records = bytes(pending[:whole])
        del pending[:whole]
        for other in list(self._clients):
            if other is not client:
                try:
                    other.sendall(records)
                except OSError:
                    self._drop(other)

    def halt(self) -> None:
        self._stop.set()


class EtvHubBus(can.BusABC):
    """python-can interface ``etvhub``: a client of ``EtvHub`` (``channel="host:port"``)."""

    def __init__(self, channel: str, **kwargs: object) -> None:
        host, _, port = str(channel).removeprefix("tcp://").rstrip("/").rpartition(":")
        try:
            self._socket = socket.create_connection((host or LOOPBACK_HOST, int(port)), timeout=5)
        except (OSError, ValueError) as exc:
            raise can.CanInitializationError(f"cannot reach the etvhub at {channel!r}: {exc}") from exc
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buffer = bytearray()
        try:
            while len(self._buffer) < RECORD.size:
                chunk = self._socket.recv(RECORD.size - len(self._buffer))
                if not chunk:
                    raise OSError("closed before welcoming")
                self._buffer += chunk
        except OSError as exc:
            raise can.CanInitializationError(f"the etvhub at {channel!r} did not welcome us: {exc}") from exc
        if not RECORD.unpack(bytes(self._buffer))[2] & WELCOME:
            raise can.CanInitializationError(f"{channel!r} is not an etvhub")
        self._buffer.clear()
        self._socket.settimeout(None)
        self.channel_info = f"etvhub {host or LOOPBACK_HOST}:{port}"
        self.channel = str(channel)
        super().__init__(channel=channel, **kwargs)

    def fileno(self) -> int:
        return self._socket.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.perf_counter() + timeout
        while len(self._buffer) < RECORD.size:
            remaining = None if deadline is None else max(deadline - time.perf_counter(), 0.0)
            ready, _, _ = select.select([self._socket], [], [], remaining)
            if not ready:
                return None, False
            chunk = self._socket.recv(65536)
            if not chunk:
                raise can.CanOperationError("the etvhub closed the connection")
            self._buffer += chunk
        record = bytes(self._buffer[: RECORD.size])
        del self._buffer[: RECORD.size]
        return unpack(record, self.channel), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self._socket.sendall(pack(msg))
        except OSError as exc:
            raise can.CanOperationError(f"etvhub send failed: {exc}") from exc

    def shutdown(self) -> None:
        super().shutdown()
        self._socket.close()
