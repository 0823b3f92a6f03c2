"""The UDS tester on a bus whose receive buffer is bounded, as a socket's is (udp_multicast,
SocketCAN): what piled up before the tester listened must not cost it the ECU's answer."""

from __future__ import annotations

import collections
import threading

import can
import pytest
from etv_hil.tools.diagnostics.tester import PADDING_BYTE, bus_client, client_config, isotp_addresses
from udsoncan.exceptions import TimeoutException

STATUS_ID = 0x100


class BoundedBus(can.BusABC):
    """A bus with a socket's receive buffer: a frame that finds it full is dropped. An ECU on the
    bus answers TesterPresent at once (``02 7E 00``), the way the virtual ECU answers in 2 ms.

    The tester's reader thread is starved until its first request is out (as on a loaded machine,
    where it got no CPU between its start and the request): a blocking read waits for the request.
    Only a read that does not wait (``timeout=0``) is served before it."""

    def __init__(self, capacity: int, backlog: int) -> None:
        super().__init__(channel="bounded")
        self.capacity = capacity
        self.buffer: collections.deque[can.Message] = collections.deque()
        self.ready = threading.Condition()
        self.dropped = 0
        self.requested = False
        physical, _ = isotp_addresses()
        self.request_id, self.response_id = physical.get_tx_arbitration_id(), physical.get_rx_arbitration_id()
        for counter in range(backlog):  # the ECU's cyclic frames while the tester was starting
            self._arrive(can.Message(arbitration_id=STATUS_ID, data=[counter & 0xFF, 0, 0, 0]))

    def _arrive(self, message: can.Message) -> None:
        with self.ready:
            if len(self.buffer) >= self.capacity:
                self.dropped += 1
                return
            self.buffer.append(message)
            self.ready.notify()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id != self.request_id:
            return
        with self.ready:
            self.requested = True
            self.ready.notify_all()
        if bytes(msg.data[:3]) == b"\x02\x3e\x00":
            answer = bytes([0x02, 0x7E, 0x00]).ljust(8, bytes([PADDING_BYTE]))
            self._arrive(can.Message(arbitration_id=self.response_id, data=answer, is_extended_id=False))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self.ready:
            if timeout != 0:
                self.ready.wait_for(lambda: self.requested and self.buffer, timeout)
            return (self.buffer.popleft() if self.buffer else None), False


@pytest.mark.parametrize("backlog", [0, 64, 1000])
def test_the_tester_gets_its_answer_when_its_bus_buffer_filled_up_before_it_listened(backlog):
    bus = BoundedBus(capacity=64, backlog=backlog)
    try:
        with bus_client(bus, timeout_s=2.0, config=client_config()) as client:
            assert client.tester_present().positive
        assert bus.dropped == max(0, backlog - 64)  # the backlog's overflow only, never the answer
    finally:
        bus.shutdown()


def test_a_tester_that_does_not_drop_its_backlog_loses_the_answer_to_a_full_buffer(monkeypatch):
    """The failure the drop prevents, shown with the drop switched off."""
    monkeypatch.setattr("etv_hil.tools.diagnostics.tester.discard_buffered", lambda bus, limit_s: 0)
    bus = BoundedBus(capacity=64, backlog=64)
    try:
        client = bus_client(bus, timeout_s=0.5, config=client_config())
        with client, pytest.raises(TimeoutException):
            client.tester_present()
        assert bus.dropped == 1
    finally:
        bus.shutdown()
