"""A lean loopback CAN hub between processes, and its python-can interface ``etvhub``.

python-can-remote relays frames as JSON-framed websocket messages through two threads per client,
which limits its round trips and costs a large share of a core in a 1 kHz loop (measured: the
docs' benchmark page, and ``etv-hil bench``'s floors of both). This hub is one single-threaded
``selectors`` loop on 127.0.0.1 that relays records from each client to all the others, and the
client is a ``can.BusABC``, registered as the python-can interface ``etvhub``
(``interface="etvhub", channel="127.0.0.1:PORT"``).

The wire protocol (version 2), both ways, is a stream of records: a 14-byte header (timestamp in s,
arbitration ID, flags, DLC) and 8 data bytes, or 64 for a CAN FD frame (flag ``FD``), so a classic
frame is the 22-byte record of version 1. A record with the flag ``CONTROL`` is no frame: its
arbitration ID names what it is (``HELLO`` from a client, ``WELCOME`` from the hub, the client's
``FILTERS``). A client says hello first (its options: its own frames back, its protocol version);
the hub welcomes it once it relays to it, so a client misses no frame sent after its constructor
returns.

The hub is built so that no client can kill or stall it, as a CAN controller cannot stall the bus:
client sockets are non-blocking and every client has a bounded send queue. A client that reads too
slowly loses frames, as a SocketCAN socket's receive queue overflows, never its connection: when
its queue passes the bound the hub keeps the half of it with the highest priority (the lowest IDs,
as arbitration does on CAN) and counts the rest as lost. A client that sends three quarters of the
traffic, and more in a second than any control loop's (``FLOOD_BYTES_PER_S``), while a reader that
keeps reading still overflows, is flooding the bus: it goes bus-off (dropped with one line), not
its victims. A client that breaks the protocol is dropped; frames
that are no frames a bus can carry (a timestamp not finite, an ID beyond its bits) are dropped
and counted; connections that never say hello are dropped after a timeout; resets and accept
errors are counted, not raised; the number of clients is limited.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import math
import select
import selectors
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import can
from etv_hil.tools.runtime.transports import LOOPBACK_HOST, parse_hub_channel
from etv_hil.tools.runtime.transports.server import BackgroundServer

PROTOCOL_VERSION = 2
HEADER = struct.Struct("<dIBB")
"""timestamp (s), arbitration ID, flags, DLC (the data length in bytes, for FD frames too)."""
RECORD = struct.Struct("<dIBB8s")
"""A classic frame or a control record: the header and 8 data bytes (22 bytes, as in version 1)."""
FD_RECORD = struct.Struct("<dIBB64s")
"""A CAN FD frame: the header and 64 data bytes."""
FLAGS_OFFSET, DLC_OFFSET = 12, 13
EXTENDED, REMOTE, ERROR, FD, BRS, ESI, OWN, CONTROL = 1, 2, 4, 8, 16, 32, 64, 128
"""``OWN``: set by the hub on a frame it returns to its sender (``receive_own_messages``)."""
WELCOME, HELLO, FILTERS, FILTERS_MORE = 0, 1, 2, 3
"""Kinds of control records (their arbitration ID). ``FILTERS`` (an FD-sized record, DLC = number
of filters, each an ID and a mask of 4 bytes) replaces the client's filters with those it has been
sent since its last ``FILTERS``, ``FILTERS_MORE`` adds to that list first (more than 8 filters)."""
OPTION_OWN = 1
"""HELLO option: relay the client's own frames back to it as well."""
FILTER_EXTENDED = 1 << 31
"""In a filter's ID and mask: the ``extended`` key of python-can's filter (the mask bit says it is
given, the ID bit says its value)."""
FILTERS_PER_RECORD = 8
MAX_FILTERS = 256
"""Filters a client may have: each costs the hub a check per distinct ID it relays to the client,
and the list memory; python-can programs use a handful."""
STANDARD_MASK = 0x1FFFFFFF

# The plain classic flags and DLCs, as byte values to delete: what remains after deleting them
# from the flags bytes of a chunk of records is what needs a look record by record.
_PLAIN_FLAGS = bytes(range((EXTENDED | REMOTE | ERROR) + 1))
_CLASSIC_DLCS = bytes(range(9))
# The same C-speed test of the timestamp and the ID: a timestamp's top byte 0x7F or 0xFF may be a
# NaN or an infinity (a finite one there is beyond 1e300 s, no time either); an ID whose upper two
# bytes are 0 and whose second is below 8 is a valid standard ID (and a valid extended one).
_FINITE_TOP = bytes(b for b in range(256) if b & 0x7F != 0x7F)
_ZERO = b"\0"
_STANDARD_SECOND = bytes(range(8))
TIMESTAMP_TOP, ID_SECOND, ID_THIRD, ID_TOP = 7, 9, 10, 11

DEFAULT_MAX_CLIENTS = 64
DEFAULT_MAX_QUEUE_BYTES = 256 * 1024
"""A client further behind than this (about 12000 classic frames, seconds of a 1 kHz loop's
traffic) loses the lowest-priority half of what waits for it."""
FLOOD_SHARE = 0.75
FLOOD_BYTES_PER_S = 8 << 20
"""A sender of this share of the traffic and at least this much of it in the current second
(380,000 classic frames: some forty 1 Mbit/s CAN buses, where a lockstep run sends a few MB/s in
all), while a reader that keeps reading overflows, is flooding the bus: it goes bus-off. A heavy
sender that stays below, or a reader that stalled, only costs that reader frames."""
FLOOD_WINDOW_S = 1.0
READING_SHARE = 64
DEFAULT_HELLO_TIMEOUT_S = 2.0
MAX_PENDING = 32
"""Connections that have not said hello yet; beyond this the oldest is dropped, so that a flood of
idle connections cannot lock out a real client."""
LISTEN_BACKLOG = 1024
"""Connections the kernel holds for the hub while it relays: a burst of them (a reset flood) waits
there instead of timing out (with Python's default of 128, 2 connects of 2000 timed out in one
soak here)."""
ACCEPT_BURST = 16
"""Connections accepted per round of the loop: the frames of the connected clients come first."""
ACCEPT_PAUSE_S = 0.1
"""Out of file descriptors: stop accepting for this long instead of spinning on the listener."""
RECV_BYTES = 65536
CLOSE_DRAIN_S = 2.0
"""A client that shuts down waits this long at most for the hub to close after its last frames."""
LOG_LINES_PER_S = 10
KEEPALIVE_IDLE_S, KEEPALIVE_INTERVAL_S, KEEPALIVE_PROBES = 10, 5, 3
"""A client whose peer vanished without a FIN or a reset (a machine gone, with --allow-remote) is
found by TCP keepalive after about 25 s, and its slot freed."""
SEND_BUFFER_BYTES = 64 * 1024
"""The kernel's send buffer for each client, fixed: left to autotuning it grew to some 20 MB for a
client that stopped reading here, memory the hub would hold for it beyond its queue's bound."""


def pack(frame: can.Message) -> bytes:
    flags = (EXTENDED if frame.is_extended_id else 0) | (REMOTE if frame.is_remote_frame else 0)
    flags |= ERROR if frame.is_error_frame else 0
    timestamp = frame.timestamp or time.time()
    if frame.is_fd:
        flags |= FD | (BRS if frame.bitrate_switch else 0) | (ESI if frame.error_state_indicator else 0)
        return FD_RECORD.pack(timestamp, frame.arbitration_id, flags, len(frame.data), bytes(frame.data))
    return RECORD.pack(timestamp, frame.arbitration_id, flags, frame.dlc, bytes(frame.data[:8]))


def record_size(flags: int) -> int:
    return FD_RECORD.size if flags & FD else RECORD.size


BUS_CHANNEL = 0
"""The channel of every frame a client receives: the hub is one CAN bus, the first and only channel
of its interface (python-can's ASC and BLF writers number it 1, as CANoe does). Its address is no
channel: python-can's writers take the trailing digits of a channel name, which made the hub's port
the channel number of ``can.logger``'s ASC file."""


def unpack(record: bytes | bytearray | memoryview, channel: int = BUS_CHANNEL) -> can.Message:
    flags = record[FLAGS_OFFSET]
    timestamp, arbitration_id, flags, dlc, data = (FD_RECORD if flags & FD else RECORD).unpack(record)
    remote = bool(flags & REMOTE)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & EXTENDED),
        is_remote_frame=remote,
        is_error_frame=bool(flags & ERROR),
        is_fd=bool(flags & FD),
        bitrate_switch=bool(flags & BRS),
        error_state_indicator=bool(flags & ESI),
        dlc=dlc,
        data=b"" if remote else data[:dlc],
        channel=channel,
        is_rx=not flags & OWN,
    )


def _plain_classic(buffer: bytearray, whole: int) -> bool:
    """The common case: the first ``whole`` bytes are valid classic frames only, found by C-speed
    passes over their flags, DLCs, timestamps and IDs instead of a look at each record."""
    size = RECORD.size
    return not (
        buffer[FLAGS_OFFSET:whole:size].translate(None, _PLAIN_FLAGS)
        or buffer[DLC_OFFSET:whole:size].translate(None, _CLASSIC_DLCS)
        or buffer[TIMESTAMP_TOP:whole:size].translate(None, _FINITE_TOP)
        or buffer[ID_TOP:whole:size].translate(None, _ZERO)
        or buffer[ID_THIRD:whole:size].translate(None, _ZERO)
        or buffer[ID_SECOND:whole:size].translate(None, _STANDARD_SECOND)
    )


def invalid_frame(record: bytes) -> str | None:
    """Why a well-formed frame record holds no frame a bus can carry (None if it does): a
    timestamp that is not finite, an ID beyond 11 or 29 bits. Such a frame is dropped, not its
    sender (a python-can program may stamp a frame badly; it is not breaking the protocol)."""
    timestamp, arbitration_id, flags, _ = HEADER.unpack_from(record)
    if not math.isfinite(timestamp) or abs(timestamp) > 1e300:
        return "a non-finite timestamp"
    if arbitration_id > (STANDARD_MASK if flags & EXTENDED else 0x7FF):
        return f"ID 0x{arbitration_id:X} beyond its {'29' if flags & EXTENDED else '11'} bits"
    return None


def data_record_problem(flags: int, dlc: int) -> str | None:
    """Why a frame record from a client is no frame (None if it is one)."""
    if flags & OWN:
        return "a frame marked as the hub's echo"
    if flags & FD:
        if dlc > 64 or flags & REMOTE:
            return f"an FD frame with DLC {dlc}" if dlc > 64 else "a remote FD frame"
    elif dlc > 8 or flags & (BRS | ESI):
        return f"a classic frame with DLC {dlc}" if dlc > 8 else "BRS or ESI on a classic frame"
    return None


def encode_filters(filters: Sequence[dict[str, object]] | None) -> list[bytes]:
    """python-can filters as FILTERS records (none: all frames). The hub keeps a superset of what
    python-can's own check passes (IDs and masks cut to 29 bits); the client checks again."""
    entries = []
    for item in filters or ():
        can_id = int(item["can_id"]) & STANDARD_MASK  # type: ignore[call-overload]
        mask = int(item["can_mask"]) & STANDARD_MASK  # type: ignore[call-overload]
        if "extended" in item:
            mask |= FILTER_EXTENDED
            can_id |= FILTER_EXTENDED if item["extended"] else 0
        entries.append(struct.pack("<II", can_id & mask, mask))
    chunks = [entries[k : k + FILTERS_PER_RECORD] for k in range(0, len(entries), FILTERS_PER_RECORD)]
    chunks = chunks or [[]]
    return [
        FD_RECORD.pack(
            0.0, FILTERS if n == len(chunks) - 1 else FILTERS_MORE, CONTROL | FD, len(c), b"".join(c)
        )
        for n, c in enumerate(chunks)
    ]


def hello_record(options: int = 0) -> bytes:
    """What a client sends first: its options and its protocol version."""
    return RECORD.pack(0.0, HELLO, CONTROL, 2, bytes([options, PROTOCOL_VERSION]) + bytes(6))


def _records(data: bytes | bytearray) -> Iterator[tuple[int, int]]:
    """Offsets and sizes of the whole records in ``data`` (already checked by the hub)."""
    offset = 0
    while offset < len(data):
        size = record_size(data[offset + FLAGS_OFFSET])
        yield offset, size
        offset += size


def _matches(key: int, filters: tuple[tuple[int, int], ...]) -> bool:
    return any((key ^ can_id) & mask == 0 for can_id, mask in filters)


def _select(records: bytes, filters: tuple[tuple[int, int], ...] | None, own: bool) -> bytes:
    """The records a client gets: those its filters pass, marked ``OWN`` if they are its own."""
    if filters is None and not own:
        return records
    # Classic records only (a record of another size would show its flags at a stride position).
    classic = not len(records) % RECORD.size
    if not own and classic and not records[FLAGS_OFFSET :: RECORD.size].translate(None, _PLAIN_FLAGS):
        return _select_classic(records, filters)  # type: ignore[arg-type]
    out = bytearray()
    for offset, size in _records(records):
        if filters is not None:
            arbitration_id = int.from_bytes(records[offset + 8 : offset + 12], "little")
            extended = FILTER_EXTENDED if records[offset + FLAGS_OFFSET] & EXTENDED else 0
            if not _matches(arbitration_id | extended, filters):
                continue
        start = len(out)
        out += records[offset : offset + size]
        if own:
            out[start + FLAGS_OFFSET] |= OWN
    return bytes(out)


_ID_AND_FLAGS = struct.Struct("<8xIB9x")


def _select_classic(records: bytes, filters: tuple[tuple[int, int], ...]) -> bytes:
    """``_select`` for classic records: the filters are checked once per distinct ID (a flood of one
    ID costs C-speed passes, not a Python step per frame, which would delay the other clients)."""
    distinct = set(_ID_AND_FLAGS.iter_unpack(records))
    passed = {
        (arbitration_id, flags)
        for arbitration_id, flags in distinct
        if _matches(arbitration_id | (FILTER_EXTENDED if flags & EXTENDED else 0), filters)
    }
    if not passed:
        return b""
    if len(passed) == len(distinct):
        return records
    size = RECORD.size
    return b"".join(
        records[n * size : (n + 1) * size]
        for n, key in enumerate(_ID_AND_FLAGS.iter_unpack(records))
        if key in passed
    )


def _priority(arbitration_id: int, flags: int) -> int:
    """Arbitration order: the 11-bit base ID first, a standard frame before an extended one of the
    same base, then the extension."""
    if flags & EXTENDED:
        return ((arbitration_id >> 18) << 19) | (1 << 18) | (arbitration_id & 0x3FFFF)
    return arbitration_id << 19


_CLASSIC = [("head", "V8"), ("id", "<u4"), ("flags", "u1"), ("rest", "V9")]
"""A classic record as numpy's structured type (``by_priority``)."""


def by_priority(records: bytes, budget_bytes: int) -> tuple[bytes, int]:
    """The records CAN's arbitration would let through first, within ``budget_bytes``, in their
    order; and how many were left out. Classic records (a flood's) at C speed: a Python step per
    record made an overflowing hub too slow to keep up with the flood it should survive."""
    # numpy is the hub's alone (EtvHub loads it as it starts): a node on the hub, whose client this
    # module also holds, starts without it
    import numpy as np

    classic = not len(records) % RECORD.size
    if classic and not records[FLAGS_OFFSET :: RECORD.size].translate(None, _PLAIN_FLAGS):
        table = np.frombuffer(records, dtype=np.dtype(_CLASSIC))
        ids = table["id"].astype(np.int64)
        extended = (table["flags"] & EXTENDED).astype(bool)
        keys = np.where(extended, ((ids >> 18) << 19) | (1 << 18) | (ids & 0x3FFFF), ids << 19)
        order = np.argsort(keys, kind="stable")
        keep = np.zeros(len(table), dtype=bool)
        keep[order[: budget_bytes // RECORD.size]] = True
        return table[keep].tobytes(), int(len(table) - keep.sum())
    entries = [
        (
            _priority(
                int.from_bytes(records[offset + 8 : offset + 12], "little"), records[offset + FLAGS_OFFSET]
            ),
            offset,
            size,
        )
        for offset, size in _records(records)
    ]
    kept: set[int] = set()
    total = 0
    for _, offset, size in sorted(entries):
        if total + size > budget_bytes:
            break
        kept.add(offset)
        total += size
    out = b"".join(records[offset : offset + size] for _, offset, size in entries if offset in kept)
    return out, len(entries) - len(kept)


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    name: str
    connected_at_s: float
    received: bytearray = field(default_factory=bytearray)
    outgoing: bytearray = field(default_factory=bytearray)
    """Bytes being sent (the first record may be partly sent already)."""
    backlog: bytearray = field(default_factory=bytearray)
    """Whole records waiting behind ``outgoing``."""
    lost: int = 0
    """Frames lost to this client's overflows."""
    drained: int = 0
    """Bytes sent to this client since its last overflow."""
    window_bytes: int = 0
    """Bytes this client sent in the current flood window."""
    active: bool = False
    own: bool = False
    filters: tuple[tuple[int, int], ...] | None = None
    staged_filters: list[tuple[int, int]] = field(default_factory=list)
    writing: bool = False
    open: bool = True


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def bind_family(host: str) -> socket.AddressFamily:
    """The address family of a host given as an IP address (IPv6 literals may be in brackets)."""
    address = ipaddress.ip_address(host.strip("[]"))
    return socket.AF_INET6 if address.version == 6 else socket.AF_INET


def _keep_alive(sock: socket.socket) -> None:
    """Only for clients that said hello: the reset flood's connections need no more system calls."""
    with contextlib.suppress(OSError, AttributeError):  # TCP_KEEPIDLE and friends are Linux's names
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPIDLE, KEEPALIVE_IDLE_S)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPINTVL, KEEPALIVE_INTERVAL_S)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_KEEPCNT, KEEPALIVE_PROBES)


class EtvHub(BackgroundServer):
    """Relays every frame a client sends to every other client (and back to it, if it asked)."""

    def __init__(
        self,
        host: str = LOOPBACK_HOST,
        port: int = 0,
        *,
        max_clients: int = DEFAULT_MAX_CLIENTS,
        max_queue_bytes: int = DEFAULT_MAX_QUEUE_BYTES,
        hello_timeout_s: float = DEFAULT_HELLO_TIMEOUT_S,
        log: Callable[[str], None] = _stderr,
    ) -> None:
        import numpy  # noqa: F401 - by_priority's, now: an overflowing hub must not stop to import it

        self._listener = socket.create_server(
            (host.strip("[]"), port), family=bind_family(host), backlog=LISTEN_BACKLOG
        )
        self._listener.setblocking(False)
        self.host, self.port = self._listener.getsockname()[:2]
        self.max_clients, self.max_queue_bytes = max_clients, max_queue_bytes
        self.hello_timeout_s = hello_timeout_s
        self._log = log
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ)
        self._listening = True
        self._resume_accept_s = 0.0
        self._pending: dict[socket.socket, _Client] = {}
        """Connected, not yet said hello; insertion order is age order."""
        self._active: list[_Client] = []
        self._stop = threading.Event()
        self._refusal_logged_s = -1e9
        self._log_second_s, self._said, self._unsaid = -1e9, 0, 0
        self._window_start_s, self._window_bytes = time.monotonic(), 0
        self.counts = dict.fromkeys(
            (
                "connections",
                "clients",
                "closed",
                "resets",
                "frames_lost",
                "bus_off",
                "dropped_protocol",
                "frames_invalid",
                "dropped_no_hello",
                "refused_full",
                "accept_errors",
            ),
            0,
        )
        """What the hub has seen: connections accepted, clients that said hello, closes and resets
        by the peer, frames lost to slow readers' overflows, flooders gone bus-off, clients
        dropped (protocol, no hello), frames dropped as invalid
        (``invalid_frame``), connections refused, accept errors."""

    @property
    def channel(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"

    @property
    def clients(self) -> int:
        return len(self._active)

    def serve_forever(self) -> None:
        try:
            while not self._stop.is_set():
                accept = False
                for key, mask in self._selector.select(timeout=0.05):
                    client = key.data
                    if client is None:
                        accept = True
                        continue
                    if mask & selectors.EVENT_WRITE and client.open:
                        self._flush(client)
                    if mask & selectors.EVENT_READ and client.open:
                        self._read(client)
                now = time.monotonic()
                if accept:
                    self._accept(now)
                elif not self._listening and now >= self._resume_accept_s:
                    self._selector.register(self._listener, selectors.EVENT_READ)
                    self._listening = True
                self._expire_pending(now)
        finally:
            for client in [*self._pending.values(), *self._active]:
                self._close(client)
            self._selector.close()
            self._listener.close()

    def _accept(self, now: float) -> None:
        for _ in range(ACCEPT_BURST):
            try:
                sock, address = self._listener.accept()
            except BlockingIOError:
                return
            except OSError as exc:
                self.counts["accept_errors"] += 1
                if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    # The listener stays readable while the kernel has no descriptor for us: pause.
                    self._selector.unregister(self._listener)
                    self._listening = False
                    self._resume_accept_s = now + ACCEPT_PAUSE_S
                    return
                continue  # ECONNABORTED and the like: that connection is gone, the next may not be
            self.counts["connections"] += 1
            try:
                sock.setblocking(False)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            except OSError:
                sock.close()
                self.counts["resets"] += 1
                continue
            if len(self._pending) >= MAX_PENDING:
                oldest = next(iter(self._pending.values()))
                self.counts["dropped_no_hello"] += 1
                self._close(oldest)
            client = _Client(sock, f"{address[0]}:{address[1]}", now)
            self._pending[sock] = client
            self._selector.register(sock, selectors.EVENT_READ, client)

    def _expire_pending(self, now: float) -> None:
        while self._pending:
            oldest = next(iter(self._pending.values()))
            if now - oldest.connected_at_s < self.hello_timeout_s:
                return
            self.counts["dropped_no_hello"] += 1
            self._close(oldest)

    def _close(self, client: _Client) -> None:
        if not client.open:
            return
        client.open = False
        self._pending.pop(client.sock, None)
        if client.active:
            self._active.remove(client)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(client.sock)
        client.sock.close()

    def _drop(self, client: _Client, counter: str, reason: str) -> None:
        """Drop a client that misbehaved, with one line saying why (a peer that left is not news)."""
        if not client.open:
            return
        self.counts[counter] += 1
        self._say(f"etvhub: dropped client {client.name}: {reason}")
        self._close(client)

    def _say(self, line: str) -> None:
        """Log a line, at most ``LOG_LINES_PER_S`` a second: a stream of hostile connections must not
        fill the hub's log (the counts keep the whole story; a line says how many were left out)."""
        now = time.monotonic()
        if now - self._log_second_s >= 1.0:
            if self._unsaid:
                self._log(f"etvhub: {self._unsaid} more lines like the above left out")
            self._log_second_s, self._said, self._unsaid = now, 0, 0
        if self._said < LOG_LINES_PER_S:
            self._said += 1
            self._log(line)
        else:
            self._unsaid += 1

    def _read(self, client: _Client) -> None:
        try:
            chunk = client.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.counts["resets"] += 1
            self._close(client)
            return
        if not chunk:
            self.counts["closed"] += 1
            self._close(client)
            return
        client.received += chunk
        records = self._take_records(client)
        if records and client.open:
            self._relay(client, records)

    def _take_records(self, client: _Client) -> bytes:
        """The whole frame records received from a client, its control records applied; drops the
        client on a record that breaks the protocol."""
        buffer = client.received
        whole = len(buffer) - len(buffer) % RECORD.size
        if whole and client.active and _plain_classic(buffer, whole):
            records = bytes(buffer[:whole])
            del buffer[:whole]
            return records
        out = bytearray()
        offset = 0
        while len(buffer) - offset >= HEADER.size and client.open:
            flags, dlc = buffer[offset + FLAGS_OFFSET], buffer[offset + DLC_OFFSET]
            size = record_size(flags)
            if len(buffer) - offset < size:
                break
            record = bytes(buffer[offset : offset + size])
            offset += size
            if flags & CONTROL:
                self._control(client, record)
            elif not client.active:
                self._drop(client, "dropped_protocol", "sent a frame before saying hello")
            elif (problem := data_record_problem(flags, dlc)) is not None:
                self._drop(client, "dropped_protocol", f"sent {problem}")
            elif (invalid := invalid_frame(record)) is not None:
                self.counts["frames_invalid"] += 1
                self._say(f"etvhub: dropped a frame from {client.name}: {invalid}")
            else:
                out += record
        del buffer[:offset]
        return bytes(out)

    def _control(self, client: _Client, record: bytes) -> None:
        _, kind, _, count = HEADER.unpack_from(record)
        data = record[HEADER.size :]
        if kind == HELLO and not client.active:
            if len(self._active) >= self.max_clients:
                self.counts["refused_full"] += 1
                now = time.monotonic()
                if now - self._refusal_logged_s > 10.0:  # one line per burst, not per connection
                    self._refusal_logged_s = now
                    self._say(f"etvhub: refusing clients: {self.max_clients} connected (the limit)")
                self._close(client)
                return
            self._pending.pop(client.sock, None)
            _keep_alive(client.sock)
            client.active, client.own = True, bool(data[0] & OPTION_OWN)
            self._active.append(client)
            self.counts["clients"] += 1
            welcome = bytes([PROTOCOL_VERSION]) + bytes(7)
            self._queue(client, RECORD.pack(0.0, WELCOME, CONTROL, 1, welcome))
        elif kind in (FILTERS, FILTERS_MORE) and client.active and len(record) == FD_RECORD.size:
            if count > FILTERS_PER_RECORD:
                self._drop(client, "dropped_protocol", f"sent {count} filters in one record")
                return
            client.staged_filters += struct.iter_unpack("<II", data[: 8 * count])
            if len(client.staged_filters) > MAX_FILTERS:
                self._drop(client, "dropped_protocol", f"sent more than {MAX_FILTERS} filters")
                return
            if kind == FILTERS:
                client.filters = tuple(client.staged_filters) or None
                client.staged_filters = []
        else:
            self._drop(client, "dropped_protocol", f"sent an unexpected control record (kind {kind})")

    def _relay(self, sender: _Client, records: bytes) -> None:
        now = time.monotonic()
        if now - self._window_start_s >= FLOOD_WINDOW_S:
            self._window_start_s, self._window_bytes = now, 0
            for client in self._active:
                client.window_bytes = 0
        sender.window_bytes += len(records)
        self._window_bytes += len(records)
        for other in tuple(self._active):
            if other is not sender:
                self._queue(other, _select(records, other.filters, False))
            elif other.own:
                self._queue(other, _select(records, other.filters, True))

    def _queue(self, client: _Client, data: bytes) -> None:
        """Send what the socket takes now; queue the rest, up to the bound (``_overflow``)."""
        if not data or not client.open:
            return
        if client.outgoing or client.backlog:
            client.backlog += data
            if len(client.backlog) > self.max_queue_bytes:
                self._overflow(client)
            return
        try:
            sent = client.sock.send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self.counts["resets"] += 1
            self._close(client)
            return
        client.drained += sent
        if sent == len(data):
            return
        client.outgoing += data[sent:]
        if not client.writing:
            client.writing = True
            self._selector.modify(client.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, client)

    def _overflow(self, client: _Client) -> None:
        """A client's queue passed the bound: it keeps the highest-priority half, loses the rest;
        if it was reading all along, the flooder behind it goes bus-off."""
        half = self.max_queue_bytes // 2
        kept, lost = by_priority(bytes(client.backlog), half)
        client.backlog = bytearray(kept)
        # Reading: since its last overflow it took at least 1/64 of what came for it. A stalled
        # reader takes nothing once its kernel buffers are full (they fill before its first one).
        reading = client.lost > 0 and client.drained >= half // READING_SHARE
        if not client.lost:
            self._say(f"etvhub: client {client.name} reads too slowly: losing frames, lowest priority first")
        client.lost += lost
        client.drained = 0
        self.counts["frames_lost"] += lost
        if not reading or not self._window_bytes:
            return
        flooder = max(self._active, key=lambda other: other.window_bytes)
        share = flooder.window_bytes / self._window_bytes
        if flooder is not client and share >= FLOOD_SHARE and flooder.window_bytes >= FLOOD_BYTES_PER_S:
            self.counts["bus_off"] += 1
            self._say(
                f"etvhub: dropped client {flooder.name}: it sent {share:.0%} of the traffic while "
                f"{client.name}, reading, lost frames: bus-off"
            )
            self._close(flooder)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outgoing)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.counts["resets"] += 1
            self._close(client)
            return
        client.drained += sent
        del client.outgoing[:sent]
        if not client.outgoing and client.backlog:
            client.outgoing, client.backlog = client.backlog, bytearray()
        if not client.outgoing:
            client.writing = False
            self._selector.modify(client.sock, selectors.EVENT_READ, client)

    def halt(self) -> None:
        self._stop.set()


class EtvHubBus(can.BusABC):
    """python-can interface ``etvhub``: a client of ``EtvHub`` (``channel="host:port"``)."""

    def __init__(
        self,
        channel: str,
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        **kwargs: object,
    ) -> None:
        try:
            host, port = parse_hub_channel(channel)
        except ValueError as exc:
            raise can.CanInitializationError(f"etvhub channel {channel!r}: {exc}") from None
        try:
            self._socket = socket.create_connection((host.strip("[]"), port), timeout=5)
        except OSError as exc:
            raise can.CanInitializationError(f"cannot reach the etvhub at {channel!r}: {exc}") from exc
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buffer = bytearray()
        self._listen_only = False
        self._hub_filters = False
        self._lost: str | None = None
        self.channel = str(channel)
        self.channel_info = f"etvhub {host}:{port}"
        try:
            self._hello(receive_own_messages)
        except OSError as exc:
            self._socket.close()
            raise can.CanInitializationError(f"the etvhub at {channel!r} did not welcome us: {exc}") from exc
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self._can_protocol = can.CanProtocol.CAN_FD

    def _hello(self, receive_own_messages: bool) -> None:
        self._socket.sendall(hello_record(OPTION_OWN if receive_own_messages else 0))
        while len(self._buffer) < RECORD.size:  # the welcome alone: frames after it stay in the kernel
            chunk = self._socket.recv(RECORD.size - len(self._buffer))
            if not chunk:
                raise OSError("closed before welcoming (is it a version 1 hub, or full?)")
            self._buffer += chunk
        _, kind, flags, _, data = RECORD.unpack_from(self._buffer)
        if not (flags & CONTROL and kind == WELCOME):
            raise OSError("not an etvhub")
        if data[0] < PROTOCOL_VERSION:
            raise OSError(f"it speaks version {data[0]} of the protocol, this client {PROTOCOL_VERSION}")
        self._buffer.clear()
        self._socket.settimeout(None)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        # The hub drops what the filters reject before it is sent here, as a controller's hardware
        # filters do; BusABC.recv checks again (_recv_internal says "not filtered"), which keeps
        # python-can's semantics exact while frames sent before the change are still on their way.
        if filters is not None and len(filters) > MAX_FILTERS:
            filters = None  # more than the hub keeps: it sends everything, python-can filters alone
        if filters is None and not self._hub_filters:
            return  # the hub starts with none: a bus opened without filters sends nothing
        self._hub_filters = filters is not None
        self._send_raw(b"".join(encode_filters(filters)))

    def fileno(self) -> int:
        return self._socket.fileno()

    @property
    def state(self) -> can.BusState:
        if self._lost is not None:
            return can.BusState.ERROR
        return can.BusState.PASSIVE if self._listen_only else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        if new_state not in (can.BusState.ACTIVE, can.BusState.PASSIVE):
            raise ValueError(f"etvhub: a bus can be ACTIVE or PASSIVE (listen-only), not {new_state}")
        self._listen_only = new_state is can.BusState.PASSIVE

    def _lose(self, reason: str) -> can.CanOperationError:
        self._lost = reason
        return can.CanOperationError(f"etvhub at {self.channel!r}: {reason}")

    def _missing_bytes(self) -> int:
        """Bytes still to read for the record in the buffer (every record is at least 22 long)."""
        if len(self._buffer) < RECORD.size:
            return RECORD.size - len(self._buffer)
        return record_size(self._buffer[FLAGS_OFFSET]) - len(self._buffer)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # One record at a time from the socket, never more: what is not read stays in the kernel, so
        # ``fileno`` is readable exactly while a frame is waiting (select, asyncio, can.Notifier).
        deadline = None if timeout is None else time.perf_counter() + timeout
        while (missing := self._missing_bytes()) > 0:
            if self._lost is not None:
                raise can.CanOperationError(f"etvhub at {self.channel!r}: {self._lost}")
            remaining = None if deadline is None else max(deadline - time.perf_counter(), 0.0)
            ready, _, _ = select.select([self._socket], [], [], remaining)
            if not ready:
                return None, False
            try:
                chunk = self._socket.recv(missing)
            except OSError as exc:
                raise self._lose(f"connection lost: {exc}") from exc
            if not chunk:
                raise self._lose(
                    "the hub closed the connection (stopped, or this client flooded the bus: bus-off)"
                )
            self._buffer += chunk
        message = unpack(self._buffer)
        self._buffer.clear()
        return message, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._listen_only:
            raise can.CanOperationError("etvhub: the bus is PASSIVE (listen-only)")
        try:
            record = pack(msg)
        except struct.error as exc:
            raise can.CanOperationError(f"etvhub: cannot send {msg}: {exc}") from None
        # The hub drops a client that sends a malformed record: refuse it here, with the reason.
        problem = data_record_problem(record[FLAGS_OFFSET], record[DLC_OFFSET])
        if problem is not None or len(msg.data) > (64 if msg.is_fd else 8):
            raise can.CanOperationError(f"etvhub: cannot send {problem or 'a frame that long'}: {msg}")
        self._send_raw(record)

    def _send_raw(self, data: bytes) -> None:
        if self._lost is not None:
            raise can.CanOperationError(f"etvhub at {self.channel!r}: {self._lost}")
        try:
            self._socket.sendall(data)
        except OSError as exc:
            raise self._lose(f"send failed: {exc}") from exc

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        # A close with frames still unread is a reset, and a reset lets the kernel discard what this
        # client sent last before the hub read it (can.player's last frames were lost so, on a busy
        # machine): say the end first, then read what still comes until the hub closes too.
        with contextlib.suppress(OSError):
            self._socket.shutdown(socket.SHUT_WR)
            deadline = time.monotonic() + CLOSE_DRAIN_S
            while (remaining := deadline - time.monotonic()) > 0:
                self._socket.settimeout(remaining)
                if not self._socket.recv(RECV_BYTES):
                    break
        self._socket.close()
