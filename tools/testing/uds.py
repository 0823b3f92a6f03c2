"""A UDS tester on a test's HIL loop: udsoncan's ``Client`` over an ISO-TP connection whose frames
go through the loop's test bench, in simulated time.

The connection (``LoopConnection``, a udsoncan connection) runs can-isotp's transport logic in the
test's thread: sending a request or waiting for a response advances the loop a control period at a
time until the transport is done or the timeout (simulated time) passes. So the client's P2 is
checked against the ECU's own periods, and a lockstep run stays deterministic.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import can
import isotp
from etv_hil.tools.diagnostics.tester import ISOTP_PARAMS, client_config, isotp_addresses
from udsoncan.client import Client
from udsoncan.connections import BaseConnection
from udsoncan.exceptions import TimeoutException

if TYPE_CHECKING:
    from etv_hil.tools.testing.loop import HilLoop

SEND_TIMEOUT_S = 1.0
"""Simulated time a multi-frame request may take to go out (the ECU's flow control)."""


class LoopConnection(BaseConnection):
    def __init__(self, loop: HilLoop, functional: bool = False) -> None:
        super().__init__("etv-hil loop")
        self.loop = loop
        physical, functional_address = isotp_addresses()
        address = functional_address if functional else physical
        self._response_id = physical.get_rx_arbitration_id()
        self._received: deque[can.Message] = deque()
        self._layer = isotp.TransportLayerLogic(
            rxfn=lambda _timeout: self._next(),
            txfn=self._send_frame,
            address=address,
            params=ISOTP_PARAMS | {"wait_func": lambda _s: None},
        )
        self._opened = False

    def _next(self) -> isotp.CanMessage | None:
        if not self._received:
            return None
        frame = self._received.popleft()
        return isotp.CanMessage(
            arbitration_id=frame.arbitration_id, dlc=frame.dlc, data=bytes(frame.data), extended_id=False
        )

    def _send_frame(self, message: isotp.CanMessage) -> None:
        self.loop.bench.send_next_step(
            can.Message(arbitration_id=message.arbitration_id, data=bytes(message.data), is_extended_id=False)
        )

    def _on_frame(self, frame: can.Message) -> None:
        if frame.arbitration_id == self._response_id and not frame.is_extended_id:
            self._received.append(frame)

    def open(self) -> LoopConnection:
        self.loop.bench.on_frame_received = self._on_frame
        self._opened = True
        return self

    def close(self) -> None:
        if self.loop.bench.on_frame_received == self._on_frame:
            self.loop.bench.on_frame_received = None
        self._opened = False

    def is_open(self) -> bool:
        return self._opened

    def empty_rxqueue(self) -> None:
        self._received.clear()
        self._layer.clear_rx_queue()

    def _period(self) -> None:
        self._layer.process()
        self.loop.advance(self.loop.period_s)
        self._layer.process()

    def specific_send(self, payload: bytes, timeout: float | None = None) -> None:
        self._layer.send(payload)
        deadline = self.loop.time_s + (timeout or SEND_TIMEOUT_S)
        self._layer.process()
        while self._layer.transmitting():
            if self.loop.time_s >= deadline:
                self._layer.stop_sending()
                raise TimeoutException(f"the request did not go out within {timeout or SEND_TIMEOUT_S:g} s")
            self._period()

    def specific_wait_frame(self, timeout: float | None = None) -> bytes | None:
        deadline = self.loop.time_s + (timeout if timeout is not None else 1.0)
        while (data := self._layer.recv()) is None:
            if self.loop.time_s >= deadline:
                raise TimeoutException(f"no response within {timeout:g} s of simulated time")
            self._period()
        return bytes(data)


def loop_client(loop: HilLoop, functional: bool = False) -> Client:
    """udsoncan's client on the loop, opened (close it, or use it in a ``with``)."""
    client = Client(LoopConnection(loop, functional), config=client_config())
    client.open()
    return client
