"""The bench's CAN log, ``can.blf``: every frame the bench saw and sent, on the run's time base.

In lockstep the log is on simulated time: the frames of step ``k`` are stamped from ``k * period``,
``FRAME_SPACING_S`` apart, in the nodes' causal order within the step (``SENDER_ORDER``: the plant
samples, the bench sets the target, the ECU answers both; then each node's own order). Two runs of
a scenario therefore write the same file byte for byte, whatever the transport's scheduling, and a
replay with ``python -m can.player`` keeps the run's timing. Frames are held until their step can
no longer get another frame (two steps later, by lockstep causality) and written a block of
``BLOCK_FRAMES`` at a time, so the log's memory is a block, whatever the run's length. In real
time the stamps are the wall clock's.

Frames the bench sent are marked Tx (``is_rx`` False), the others Rx.

Each block is sorted and stamped in one piece and packed as one numpy record array
(``BlockBlfWriter``) instead of python-can's per-frame packing (the log cost about a sixth of an
in-process step); the file is python-can's byte for byte (a test compares the two writers).

``write_mf4`` copies the log into ASAM MDF 4 (``can.mf4``, python-can's writer on asammdf, an
optional extra) with the DBC attached, so that asammdf decodes the signals.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import can
import numpy as np
from can.io import blf
from cantools.database import Database

SENDER_ORDER = ("ThrottleBody", "TestBench", "ECU")
FRAME_SPACING_S = 1e-6
"""Simulated time: the frames of one step lie this far apart from the step's start, in order."""
BLOCK_FRAMES = 4096
"""Frames a simulated-time log gathers before it packs them in one piece (about 200 KiB)."""
MAX_TIMESTAMP_S = 1e11
"""In real time a frame's stamp is its sender's wall clock: beyond this (year 5138), or not finite,
it is no time a log can hold (a NaN from any client on the bus made the BLF writer raise)."""


_CLASSIC_OBJECT = np.dtype(
    [
        # blf.OBJ_HEADER_BASE_STRUCT
        ("signature", "S4"),
        ("header_size", "<u2"),
        ("header_version", "<u2"),
        ("object_size", "<u4"),
        ("object_type", "<u4"),
        # blf.OBJ_HEADER_V1_STRUCT
        ("time_flags", "<u4"),
        ("client_index", "<u2"),
        ("object_version", "<u2"),
        ("timestamp_ns", "<u8"),
        # blf.CAN_MSG_STRUCT
        ("channel", "<u2"),
        ("flags", "u1"),
        ("dlc", "u1"),
        ("arbitration_id", "<u4"),
        ("data", "S8"),
    ]
)
"""One classic CAN frame as python-can's BLF writer lays it out: its structs, unpadded (48 bytes,
a multiple of 4, so no padding follows)."""
_HEADER_SIZE = blf.OBJ_HEADER_BASE_STRUCT.size + blf.OBJ_HEADER_V1_STRUCT.size
assert _CLASSIC_OBJECT.itemsize == _HEADER_SIZE + blf.CAN_MSG_STRUCT.size


class BlockBlfWriter(can.BLFWriter):
    """python-can's BLF writer with ``write_frames``: classic frames packed a block at a time.

    The objects are python-can's bytes (``on_message_received``'s structs and timestamps, in
    nanoseconds from the first frame's millisecond) and go through its own buffer and containers
    (``_flush`` cuts the stream at every ``max_container_size``, however it was filled), so the
    file is the one python-can writes frame by frame. FD and error frames, rare, go through
    ``on_message_received``."""

    def write_frames(self, frames: list[can.Message], timestamps: list[float]) -> None:
        """Log ``frames`` at ``timestamps`` (simulated time), in order."""
        start = 0
        for index, frame in enumerate(frames):
            if frame.is_fd or frame.is_error_frame:
                self._write_classic(frames[start:index], timestamps[start:index])
                frame.timestamp = timestamps[index]
                self.on_message_received(frame)
                start = index + 1
        self._write_classic(frames[start:], timestamps[start:])

    def _channel_number(self, channel: object) -> int:
        """As ``on_message_received`` numbers a frame's channel: python-can's 0 is BLF's 1."""
        number = can.util.channel2int(channel)  # type: ignore[arg-type]
        return self.channel if number is None else number + 1

    def _write_classic(self, frames: list[can.Message], timestamps: list[float]) -> None:
        if not frames:
            return
        stamps = np.array(timestamps, dtype=float)
        if self.start_timestamp is None:
            self.start_timestamp = int(timestamps[0] * 1000) / 1000  # as _add_object: BLF's precision
        self.stop_timestamp = timestamps[-1]
        objects = np.zeros(len(frames), dtype=_CLASSIC_OBJECT)
        objects["signature"] = b"LOBJ"
        objects["header_size"] = _HEADER_SIZE
        objects["header_version"] = 1
        objects["object_size"] = _CLASSIC_OBJECT.itemsize
        objects["object_type"] = blf.CAN_MESSAGE
        objects["time_flags"] = blf.TIME_ONE_NANS
        objects["timestamp_ns"] = np.maximum(((stamps - self.start_timestamp) * 1e9).astype(np.int64), 0)
        objects["channel"] = [self._channel_number(f.channel) for f in frames]
        objects["flags"] = [
            (blf.REMOTE_FLAG if f.is_remote_frame else 0) | (0 if f.is_rx else blf.DIR) for f in frames
        ]
        objects["dlc"] = [f.dlc for f in frames]
        objects["arbitration_id"] = [
            f.arbitration_id | blf.CAN_MSG_EXT if f.is_extended_id else f.arbitration_id for f in frames
        ]
        objects["data"] = [bytes(f.data) for f in frames]
        packed = objects.tobytes()
        self._buffer.append(packed)
        self._buffer_size += len(packed)
        self.object_count += len(frames)
        while self._buffer_size >= self.max_container_size:
            self._flush()


def _on_a_bus(frame: can.Message) -> bool:
    """An ID within its 11 or 29 bits, a DLC code of 4 bits (CAN FD's: its length), at most 8 bytes
    (CAN FD: 64). python-can's message does not check this; its BLF writer raised on a DLC beyond a
    byte (the run lost its log) and cut a longer payload to 8 bytes without a word."""
    if not 0 <= frame.arbitration_id < (1 << 29 if frame.is_extended_id else 1 << 11):
        return False
    if frame.is_fd:
        return 0 <= frame.dlc <= 64 and len(frame.data) <= 64
    return 0 <= frame.dlc <= 15 and len(frame.data) <= 8


class CanLog:
    def __init__(
        self, path: Path, database: Database, period_s: float, simulated_time: bool, max_steps: int | None
    ) -> None:
        self._writer = BlockBlfWriter(str(path))
        self.period_s = period_s
        self.simulated_time = simulated_time
        self.max_steps = max_steps
        self._rank = {
            m.frame_id: SENDER_ORDER.index(m.senders[0]) if m.senders and m.senders[0] in SENDER_ORDER else 3
            for m in database.messages
        }
        # (step, rank, arrival, frame) of the frames not written yet, in arrival order.
        self._pending: list[tuple[int, int, int, can.Message]] = []
        self._arrival = itertools.count()
        self._latest_step = 0
        self._oldest_pending: float = math.inf
        """The earliest step held (a bound: ``log`` looks at the steps held only when it can write one)."""
        self.dropped_invalid = 0
        """Frames not logged: in real time a timestamp not finite or out of range; in any mode a
        frame no CAN bus carries (``_on_a_bus``), which a client of an in-process bus can make."""

    def log(self, frame: can.Message, step: int | None, sent: bool) -> None:
        """Log a frame; ``step`` is its lockstep step, None for one the bench could not place (a
        frame it could not decode: the latest step known)."""
        if not _on_a_bus(frame):
            self.dropped_invalid += 1
            return
        # BLF numbers channels; a backend's channel name (a hub URL, a virtual channel) is no number.
        frame.channel = None
        frame.is_rx = not sent
        if not self.simulated_time:
            if not (math.isfinite(frame.timestamp) and 0 <= frame.timestamp < MAX_TIMESTAMP_S):
                self.dropped_invalid += 1
                return
            self._writer.on_message_received(frame)
            return
        step = self._latest_step if step is None else step
        self._latest_step = max(self._latest_step, step)
        rank = self._rank.get(frame.arbitration_id, len(SENDER_ORDER))
        self._pending.append((step, rank, next(self._arrival), frame))
        self._oldest_pending = min(self._oldest_pending, step)
        # A frame of step k + 2 is sent only after every frame of step k is in (lockstep causality):
        # a block of those steps can be written.
        if len(self._pending) >= BLOCK_FRAMES and self._oldest_pending <= step - 2:
            done = [entry for entry in self._pending if entry[0] <= step - 2]
            self._pending = [entry for entry in self._pending if entry[0] > step - 2]
            self._oldest_pending = min((entry[0] for entry in self._pending), default=math.inf)
            self._write(done)

    def _write(self, entries: list[tuple[int, int, int, can.Message]]) -> None:
        """Write whole steps' frames, each step's in causal order, stamped on simulated time."""
        entries = sorted(entry for entry in entries if self.max_steps is None or entry[0] < self.max_steps)
        if not entries:
            return
        steps = np.array([entry[0] for entry in entries])
        # each frame's place in its step: its index less its step's first index (steps are sorted)
        places = np.arange(len(steps)) - np.searchsorted(steps, steps, side="left")
        stamps = steps * self.period_s + places * FRAME_SPACING_S
        self._writer.write_frames([entry[3] for entry in entries], stamps.tolist())

    def close(self, complete_steps: int) -> None:
        """Write what is held of the steps the run completed, drop the rest, close the file."""
        self._write([entry for entry in self._pending if entry[0] < complete_steps])
        self._pending.clear()
        self._oldest_pending = math.inf
        self._writer.stop()


class Mf4UnavailableError(RuntimeError):
    """asammdf, which python-can's MF4 writer needs, is not installed."""


def check_mf4() -> None:
    """Raise ``Mf4UnavailableError`` unless an MF4 log can be written."""
    try:
        import asammdf  # noqa: F401
    except ImportError:
        raise Mf4UnavailableError("--log mf4: needs asammdf (pip install 'etv-hil[mf4]')") from None


LOG_FORMATS = ("asc", "blf", "trc", "log", "mf4", "csv")
"""The log formats of python-can's writers a run writes by a file's extension (``--log FILE.EXT``):
Vector ASC and BLF, PEAK TRC, SocketCAN's candump log, ASAM MDF 4, python-can's CSV. The frames are
on python-can's channel 0, which ASC, BLF and TRC write as channel 1, CANoe's first."""


def write_log(blf_path: Path, path: Path, database_path: Path, simulated_time: bool) -> None:
    """The run's ``can.blf`` in the format of ``path``'s extension, through python-can's writer
    for it (``can.Logger``); an MF4 gets the DBC attached (``write_mf4``)."""
    if path.suffix.lower() == ".mf4":
        write_mf4(blf_path, path, database_path, simulated_time)
        return
    with can.BLFReader(str(blf_path)) as log, can.Logger(str(path)) as writer:
        for frame in log:
            writer.on_message_received(frame)


def write_mf4(blf_path: Path, mf4_path: Path, database_path: Path, simulated_time: bool) -> None:
    """``can.blf`` as ASAM MDF 4 with the DBC embedded, so the file alone decodes
    (``mf4_database``). On simulated time the MDF's time axis starts at 0 as the BLF's does:
    python-can's writer counts from its own start (its ``_start_time``), which is therefore set to
    the log's origin."""
    from can.io.mf4 import MF4Writer

    with can.BLFReader(str(blf_path)) as log, MF4Writer(str(mf4_path), database=str(database_path)) as mdf:
        if simulated_time and hasattr(mdf, "_start_time"):
            mdf._start_time = 0.0
            mdf.last_timestamp = 0.0
        for frame in log:
            mdf.on_message_received(frame)


def mf4_database(mdf: object) -> object:
    """The DBC an MF4 of a run carries (``write_mf4``), as the database asammdf decodes with:
    ``mdf.extract_bus_logging({"CAN": [(mf4_database(mdf), 0)]})`` needs no file beside it."""
    from asammdf.blocks.utils import load_can_database

    for index, attachment in enumerate(mdf.attachments):  # type: ignore[attr-defined]
        if attachment.file_name.lower().endswith(".dbc"):
            data, name, _ = mdf.extract_attachment(index)  # type: ignore[attr-defined]
            return load_can_database(Path(str(name)).name, contents=data)
    raise ValueError("the MF4 carries no DBC")
