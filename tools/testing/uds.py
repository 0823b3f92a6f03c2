"""A UDS tester on a test's HIL loop: udsoncan's ``Client`` over an ISO-TP connection whose frames
go through the loop's test bench, in simulated time.

The connection (``LoopConnection``, a udsoncan connection) runs can-isotp's transport logic in the
test's thread: sending a request or waiting for a response advances the loop a control period at a
time until the transport is done or the timeout (simulated time) passes. So the client's P2 is
checked against the ECU's own periods, and a lockstep run stays deterministic.

Helpers for the common checks: ``dtc_status``, ``check_dtc`` (bits set and clear, by their ISO
14229-1 names), ``dtc_snapshot`` (the snapshot record by DID name).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING

import can
import isotp
from etv_hil.ecu.diagnostics.description import dtc_number, load_description
from etv_hil.ecu.diagnostics.dtc_memory import STATUS_BIT_NAMES
from etv_hil.tools.diagnostics.tester import ISOTP_PARAMS, client_config, isotp_addresses
from etv_hil.tools.testbench.diagnostics import can_frame, pop_isotp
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
            rxfn=lambda _timeout: pop_isotp(self._received),
            txfn=self._send_frame,
            address=address,
            params=ISOTP_PARAMS | {"wait_func": lambda _s: None},
        )
        self._opened = False

    def _send_frame(self, message: isotp.CanMessage) -> None:
        self.loop.bench.send_next_step(can_frame(message))

    def _on_frame(self, frame: can.Message) -> None:
        if frame.arbitration_id == self._response_id and not frame.is_extended_id:
            self._received.append(frame)

    def open(self) -> LoopConnection:
        self.loop.listen(self._on_frame)
        self._opened = True
        return self

    def close(self) -> None:
        self.loop.unlisten(self._on_frame)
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


# --- helpers for the common checks -------------------------------------------------------------


def dtc_status(client: Client, code: str) -> int:
    """A DTC's status byte (``P0120-1C``), as ReadDTCInformation 0x02 reports it: 0 if the ECU does
    not list it (no bit set)."""
    number = dtc_number(code)
    dtcs = client.get_dtc_by_status_mask(0xFF).service_data.dtcs
    return next((dtc.status.get_byte_as_int() for dtc in dtcs if dtc.id == number), 0)


def check_dtc(client: Client, code: str, set: Sequence[str] = (), clear: Sequence[str] = ()) -> int:
    """Fail (``AssertionError``) unless the DTC's status has the bits ``set`` and none of ``clear``
    (ISO 14229-1 names: ``testFailed``, ``pendingDTC``, ``confirmedDTC`` ...); the status."""
    status = dtc_status(client, code)
    have = {name for bit, name in enumerate(STATUS_BIT_NAMES) if status >> bit & 1}
    missing, extra = [n for n in set if n not in have], [n for n in clear if n in have]
    if missing or extra:
        problems = ([f"not set: {', '.join(missing)}"] if missing else []) + (
            [f"set: {', '.join(extra)}"] if extra else []
        )
        bits = ", ".join(sorted(have)) or "no bit"
        raise AssertionError(f"DTC {code} status 0x{status:02X} ({bits}); " + "; ".join(problems))
    return status


def dtc_snapshot(client: Client, code: str) -> dict[str, object]:
    """The DTC's snapshot record (its first failure since the clear), by DID name; empty if none."""
    description = load_description()
    records = client.get_dtc_snapshot_by_dtc_number(dtc_number(code), 0xFF).service_data.dtcs
    values: dict[str, object] = {}
    for record in records:
        for snapshot in record.snapshots:
            did = description.did(snapshot.did)
            values[did.name if did is not None else f"0x{snapshot.did:04X}"] = snapshot.data
    return values
