"""COM layer shared by every node: DBC signals in and out, E2E Profile 1, deadlines, range checks.

It plays the part of AUTOSAR COM + E2E + deadline monitoring for one node of the DBC:

* transmit: pack the signals of a message the node sends, saturate each to its DBC range, and
  protect E2E frames (alive counter 0..14, CRC-8 SAE J1850 over data and data ID, via ``autosar-e2e``);
* receive: accept a frame of a message the node receives only if its length, E2E CRC, alive counter
  and every decoded signal's range are right (cantools does not range-check on decode); count every
  rejection per message and reason; keep the latest valid signals and when they arrived;
* deadlines: a received cyclic message times out ``RxTimeoutCycles`` of its cycles after the last
  valid frame; time is counted in control steps, so lockstep and real time behave alike.

Nothing here knows about throttles: the ECU and the plant emulator map signals to their own inputs.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Protocol

import can
from cantools.database.can import Database, Message
from e2e.p01 import e2e_p01_check, e2e_p01_protect
from etv_hil.dbc import (
    e2e_profile,
    load_database,
    message_attribute,
    rx_timeout_steps,
    steps_per_transmission,
)
from etv_hil.dbc.codec import MessageCodec

E2E_COUNTER_MODULO = 15
"""Profile 1 alive counter runs 0..14; 15 is not a valid counter value."""

E2E_REASONS = frozenset({"crc", "counter_repeated", "counter_jump"})


@dataclass
class _SignalRange:
    name: str
    minimum: float
    maximum: float


def signal_ranges(message: Message) -> list[_SignalRange]:
    ranges = []
    for signal in message.signals:
        # A millionth of a resolution step absorbs the float error of scaling, nothing more.
        tolerance = abs(signal.scale) * 1e-6
        low = signal.minimum if signal.minimum is not None else -math.inf
        high = signal.maximum if signal.maximum is not None else math.inf
        ranges.append(_SignalRange(signal.name, low - tolerance, high + tolerance))
    return ranges


class CompiledChecks(Protocol):
    """A received message's payload checks compiled (``tools.runs.compiled``): the same CRC, decode
    and range checks as ``Com._payload_reason``, on a payload of the message's length."""

    def check(self, data: bytes | bytearray) -> tuple[str | None, dict[str, float] | None]: ...


class CompiledPacking(Protocol):
    """A sent message's packing compiled: saturation, packing and E2E protection as ``Com.encode``
    does them; the payload and the signals it saturated."""

    def pack(self, values: dict[str, float], counter: int) -> tuple[bytes, list[str]]: ...


SECOND_SENDER_MIN = 20
"""Counter rejections of a message before a second sender is suspected (with a quarter of its frames)."""


@dataclass
class RxChannel:
    """Reception state of one message the node receives."""

    message: Message
    steps_per_cycle: int
    timeout_steps: int | None
    protected: bool
    data_id: int
    max_delta_counter: int
    ranges: list[_SignalRange]
    codec: MessageCodec
    signals: dict[str, float] | None = None
    last_valid_step: int | None = None
    last_counter: int | None = None
    fresh: bool = False
    accepted: int = 0
    lost_frames: int = 0
    consecutive_e2e_failures: int = 0
    rejected: Counter = field(default_factory=Counter)
    compiled: CompiledChecks | None = None


@dataclass
class TxChannel:
    """Transmission state of one message the node sends."""

    message: Message
    steps_per_cycle: int
    protected: bool
    data_id: int
    ranges: list[_SignalRange]
    codec: MessageCodec
    counter: int = 0
    sent: int = 0
    saturated: Counter = field(default_factory=Counter)
    compiled: CompiledPacking | None = None


class Com:
    """The COM layer of one DBC node (``ECU``, ``ThrottleBody`` or ``TestBench``)."""

    def __init__(self, node: str, period_s: float, database: Database | None = None) -> None:
        self.database = database or load_database()
        if node not in {n.name for n in self.database.nodes}:
            raise ValueError(f"node {node!r} is not declared in the DBC")
        if not period_s > 0:
            raise ValueError(f"control period must be positive, got {period_s}")
        self.node = node
        self.period_s = period_s
        self.tx: dict[str, TxChannel] = {}
        self._rx_by_id: dict[int, RxChannel] = {}
        self.rx: dict[str, RxChannel] = {}
        self.frames_rx = 0
        self.frames_ignored = 0
        self.own_frames_echoed = 0
        """Frames of this node's own IDs that came back (python-can's ``udp_multicast`` echoes every
        frame to its sender): on a CAN bus a node does not receive what it sends."""
        for message in self.database.messages:
            protected = e2e_profile(message) == "P01"
            data_id = int(message_attribute(message, "E2EDataID"))
            if node in message.senders:
                self.tx[message.name] = TxChannel(
                    message,
                    steps_per_transmission(message, period_s),
                    protected,
                    data_id,
                    signal_ranges(message),
                    MessageCodec(message),
                )
            if any(node in signal.receivers for signal in message.signals):
                channel = RxChannel(
                    message=message,
                    steps_per_cycle=steps_per_transmission(message, period_s),
                    timeout_steps=rx_timeout_steps(message, period_s),
                    protected=protected,
                    data_id=data_id,
                    max_delta_counter=int(message_attribute(message, "E2EMaxDeltaCounter")),
                    ranges=signal_ranges(message),
                    codec=MessageCodec(message),
                )
                self.rx[message.name] = channel
                self._rx_by_id[message.frame_id] = channel
        self._tx_ids = {channel.message.frame_id for channel in self.tx.values()}

    def is_own(self, frame: can.Message) -> bool:
        """A frame of an ID this node sends: its own, echoed by the interface."""
        return frame.arbitration_id in self._tx_ids and not frame.is_extended_id

    # --- reception -------------------------------------------------------------------------------

    def receive(self, frame: can.Message, step: int) -> str | None:
        """Check and store one frame; return the message name if it was accepted. An echo of this
        node's own frames is not a received frame (``own_frames_echoed``)."""
        if self.is_own(frame):
            self.own_frames_echoed += 1
            return None
        self.frames_rx += 1
        channel = self._rx_by_id.get(frame.arbitration_id)
        if channel is None or frame.is_extended_id != channel.message.is_extended_frame:
            self.frames_ignored += 1
            return None
        reason = self._rejection_reason(channel, frame)
        if reason is not None:
            channel.rejected[reason] += 1
            if reason in E2E_REASONS:
                channel.consecutive_e2e_failures += 1
            return None
        channel.consecutive_e2e_failures = 0
        channel.accepted += 1
        channel.last_valid_step = step
        channel.fresh = True
        return channel.message.name

    def _rejection_reason(self, channel: RxChannel, frame: can.Message) -> str | None:
        if frame.is_error_frame or frame.is_remote_frame:
            return "not_data_frame"
        data = frame.data
        if len(data) != channel.message.length or frame.dlc != channel.message.length:
            return "length"
        compiled = channel.compiled
        reason, signals = self._payload_reason(channel, data) if compiled is None else compiled.check(data)
        if reason is not None:
            return reason
        assert signals is not None
        if channel.protected:
            counter = int(signals["AliveCounter"])
            if channel.last_counter is not None:
                delta = (counter - channel.last_counter) % E2E_COUNTER_MODULO
                if delta == 0:
                    return "counter_repeated"
                if delta > channel.max_delta_counter:
                    # Re-synchronise on the new sequence so that one genuine gap costs one frame.
                    channel.last_counter = counter
                    return "counter_jump"
                channel.lost_frames += delta - 1
            channel.last_counter = counter
        channel.signals = signals
        return None

    @staticmethod
    def _payload_reason(
        channel: RxChannel, data: bytes | bytearray
    ) -> tuple[str | None, dict[str, float] | None]:
        """The CRC, decode and range checks of a payload of the right length; its signals if it
        passes."""
        data = bytearray(data)
        if channel.protected and not e2e_p01_check(data, channel.data_id, length=len(data)):
            return "crc", None
        try:
            signals = channel.codec.decode(data)
        except Exception:  # cantools raises several types for undecodable payloads
            return "decode", None
        for signal_range in channel.ranges:
            value = signals[signal_range.name]
            if not (signal_range.minimum <= value <= signal_range.maximum) or math.isnan(value):
                return "range", None
        return None, signals

    def latest(self, name: str, step: int) -> dict[str, float] | None:
        """The latest valid signals of a received message, or None if never received or timed out."""
        channel = self.rx[name]
        if channel.signals is None or self.timed_out(name, step):
            return None
        return channel.signals

    def timed_out(self, name: str, step: int) -> bool:
        """True once a valid frame arrived and none followed within the message's timeout."""
        channel = self.rx[name]
        if channel.last_valid_step is None or channel.timeout_steps is None:
            return False
        return step - channel.last_valid_step > channel.timeout_steps

    def take_fresh(self, name: str) -> bool:
        """True (once) if a valid frame of the message arrived since the last call."""
        channel = self.rx[name]
        fresh, channel.fresh = channel.fresh, False
        return fresh

    def is_fresh(self, name: str) -> bool:
        return self.rx[name].fresh

    # --- transmission ----------------------------------------------------------------------------

    def scheduled(self, name: str, step: int) -> bool:
        """Whether a cyclic message is due at this control step (its cycle counted from step 0)."""
        steps = self.tx[name].steps_per_cycle
        return steps > 0 and step % steps == 0

    def encode(self, name: str, signals: dict[str, float]) -> can.Message:
        """Pack a frame now, saturating each signal to its DBC range and applying E2E protection."""
        channel = self.tx[name]
        if channel.compiled is not None:
            data, saturated = channel.compiled.pack(signals, channel.counter)
            for signal_name in saturated:
                channel.saturated[signal_name] += 1
        else:
            data = self._pack(channel, signals)
        if channel.protected:
            channel.counter = (channel.counter + 1) % E2E_COUNTER_MODULO
        channel.sent += 1
        return can.Message(
            arbitration_id=channel.message.frame_id,
            data=data,
            is_extended_id=channel.message.is_extended_frame,
        )

    @staticmethod
    def _pack(channel: TxChannel, signals: dict[str, float]) -> bytes:
        """The payload of ``signals``, each saturated to its DBC range (counted), E2E protected."""
        values = dict(signals)
        if channel.protected:
            values["CRC"] = 0
            values["AliveCounter"] = channel.counter
        for signal_range in channel.ranges:
            value = values[signal_range.name]
            if value < signal_range.minimum or value > signal_range.maximum or math.isnan(value):
                channel.saturated[signal_range.name] += 1
                value = 0.0 if math.isnan(value) else value
                values[signal_range.name] = min(max(value, signal_range.minimum), signal_range.maximum)
        data = bytearray(channel.codec.encode(values))
        if channel.protected:
            e2e_p01_protect(data, channel.data_id, length=len(data), increment_counter=False)
        return bytes(data)

    # --- statistics ------------------------------------------------------------------------------

    def frames_rejected(self) -> dict[str, int]:
        """Rejected frames by reason, over all received messages."""
        total: Counter = Counter()
        for channel in self.rx.values():
            total.update(channel.rejected)
        return dict(total)

    def second_senders(self) -> list[str]:
        """Protected messages that seem to come from two nodes: two senders' alive counters
        interleave, so about every other frame fails the counter check (two ECUs on one bus gave
        2589 counter rejections and no word of it). One gap or a burst of noise does not."""
        suspects = []
        for name, channel in self.rx.items():
            counter = channel.rejected.get("counter_repeated", 0) + channel.rejected.get("counter_jump", 0)
            if (
                channel.protected
                and counter >= SECOND_SENDER_MIN
                and counter >= 0.25 * (channel.accepted + counter)
            ):
                suspects.append(name)
        return suspects

    def statistics(self) -> dict[str, object]:
        return {
            "frames_rx": self.frames_rx,
            "frames_ignored": self.frames_ignored,
            "own_frames_echoed": self.own_frames_echoed,
            "frames_accepted": {name: ch.accepted for name, ch in self.rx.items()},
            "frames_rejected": self.frames_rejected(),
            "frames_rejected_by_message": {
                name: dict(ch.rejected) for name, ch in self.rx.items() if ch.rejected
            },
            "frames_lost": {name: ch.lost_frames for name, ch in self.rx.items() if ch.lost_frames},
            "frames_tx": {name: ch.sent for name, ch in self.tx.items()},
            "tx_saturated": {name: dict(ch.saturated) for name, ch in self.tx.items() if ch.saturated},
        }
