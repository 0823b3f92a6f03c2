"""The bench as a diagnostic tester: it reads the ECU's DTC memory over ISO-TP at the steps a
scenario's ``[[expect_dtc]]`` name, and judges each expectation against the status read.

The request (ReadDTCInformation 0x02, status mask 0xFF) goes out with the bench's step; the
response, several frames with the bench's flow control, comes back within a few periods. One
request is outstanding at a time; a read whose answer has not come by the end of the run is
judged not read.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import can
import isotp
from etv_hil.ecu.diagnostics.dtc_memory import STATUS_BIT_NAMES

READ_DTCS_BY_STATUS = bytes((0x19, 0x02, 0xFF))


@dataclass(frozen=True)
class DtcExpectation:
    """A scenario's ``[[expect_dtc]]``: the DTC's status read at ``at_s`` has every bit of
    ``set_mask`` and none of ``clear_mask``."""

    code: str
    number: int
    at_s: float
    set_mask: int
    clear_mask: int


def status_mask(names: Sequence[str]) -> int:
    return sum(1 << STATUS_BIT_NAMES.index(name) for name in names)


class DtcReader:
    def __init__(self, steps: Sequence[int]) -> None:
        # udsoncan (which the tester module brings) only for a run that reads DTCs.
        from etv_hil.tools.diagnostics.tester import ISOTP_PARAMS, isotp_addresses

        physical, _ = isotp_addresses()
        self._response_id = physical.get_rx_arbitration_id()
        self._inbox: deque[can.Message] = deque()
        self._outbox: list[can.Message] = []
        self._layer = isotp.TransportLayerLogic(
            rxfn=lambda _timeout: pop_isotp(self._inbox),
            txfn=self._send,
            address=physical,
            params=ISOTP_PARAMS | {"wait_func": lambda _s: None},
        )
        self._due = sorted(set(steps))
        self._waiting: int | None = None
        self.reads: dict[int, dict[int, int] | None] = {}
        """Requested step -> DTC number -> status (None: the ECU refused)."""

    def receive(self, frame: can.Message) -> None:
        if frame.arbitration_id == self._response_id and not frame.is_extended_id:
            self._inbox.append(frame)

    def step(self, step_index: int) -> list[can.Message]:
        self._layer.process()
        data = self._layer.recv()
        if data is not None and self._waiting is not None:
            if data[:2] == b"\x59\x02":
                self.reads[self._waiting] = {
                    int.from_bytes(data[i : i + 3], "big"): data[i + 3] for i in range(3, len(data) - 3, 4)
                }
                self._waiting = None
            elif data[:1] == b"\x7f" and (len(data) < 3 or data[2] != 0x78):
                self.reads[self._waiting] = None
                self._waiting = None
        if self._waiting is None and self._due and self._due[0] <= step_index:
            self._waiting = self._due.pop(0)
            self._layer.send(READ_DTCS_BY_STATUS)
        self._layer.process()
        frames, self._outbox = self._outbox, []
        return frames

    def _send(self, message: isotp.CanMessage) -> None:
        self._outbox.append(can_frame(message))


def pop_isotp(received: deque[can.Message]) -> isotp.CanMessage | None:
    """The oldest of the ``received`` frames as python-can-isotp's layer takes it (its ``rxfn``), or
    None: a lockstep link has no timeout to wait."""
    if not received:
        return None
    frame = received.popleft()
    return isotp.CanMessage(
        arbitration_id=frame.arbitration_id, dlc=frame.dlc, data=bytes(frame.data), extended_id=False
    )


def can_frame(message: isotp.CanMessage) -> can.Message:
    """A frame python-can-isotp's layer sends, as a python-can message (standard ID)."""
    return can.Message(arbitration_id=message.arbitration_id, data=bytes(message.data), is_extended_id=False)


def judge(
    expectations: Sequence[DtcExpectation], reads: dict[int, dict[int, int] | None], period_s: float
) -> list[dict[str, object]]:
    """Each expectation with the status read and its verdict."""
    verdicts = []
    for expectation in expectations:
        read = reads.get(round(expectation.at_s / period_s))
        # The ECU lists the DTCs with a bit of the mask (0xFF): one it does not list has none.
        status = None if read is None else read.get(expectation.number, 0)
        passed = (
            status is not None
            and status & expectation.set_mask == expectation.set_mask
            and not status & expectation.clear_mask
        )
        verdicts.append(
            {
                "code": expectation.code,
                "at_s": expectation.at_s,
                "set": [n for i, n in enumerate(STATUS_BIT_NAMES) if expectation.set_mask >> i & 1],
                "clear": [n for i, n in enumerate(STATUS_BIT_NAMES) if expectation.clear_mask >> i & 1],
                "status": status,
                "passed": passed,
            }
        )
    return verdicts
