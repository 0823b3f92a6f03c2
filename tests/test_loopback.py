"""The etvhub loopback transport: a python-can interface, relaying to all but the sender."""

from __future__ import annotations

import can
import pytest
from etv_hil.tools.runtime.transports.etvhub import RECORD, EtvHub


@pytest.fixture
def hub():
    with EtvHub() as running:
        yield running


def _bus(hub: EtvHub) -> can.BusABC:
    return can.Bus(interface="etvhub", channel=hub.channel)


def test_a_frame_reaches_every_other_client_and_not_its_sender(hub):
    a, b, c = (_bus(hub) for _ in range(3))
    try:
        a.send(can.Message(arbitration_id=0x110, data=b"\x01\x02\x03", is_extended_id=False))
        for receiver in (b, c):
            frame = receiver.recv(2.0)
            assert frame.arbitration_id == 0x110 and bytes(frame.data) == b"\x01\x02\x03" and frame.dlc == 3
        assert a.recv(0.1) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_flags_and_order_survive_the_relay(hub):
    a, b = _bus(hub), _bus(hub)
    try:
        sent = [
            can.Message(arbitration_id=0x1ABCDE, data=bytes(8), is_extended_id=True),
            can.Message(arbitration_id=0x120, is_remote_frame=True, dlc=4, is_extended_id=False),
            can.Message(arbitration_id=0x0, is_error_frame=True, is_extended_id=False),
        ] + [
            can.Message(arbitration_id=n, data=bytes([n % 256]) * 8, is_extended_id=False) for n in range(500)
        ]
        for frame in sent:
            a.send(frame)
        received = [b.recv(2.0) for _ in sent]
        assert [
            (f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.is_error_frame) for f in received
        ] == [(f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.is_error_frame) for f in sent]
        assert received[1].dlc == 4 and bytes(received[-1].data) == bytes([499 % 256]) * 8
    finally:
        a.shutdown()
        b.shutdown()


def test_the_hub_binds_the_loopback_address_and_reports_a_dead_one(hub):
    assert hub.host == "127.0.0.1" and RECORD.size == 22
    with pytest.raises(can.CanInitializationError, match="cannot reach the etvhub"):
        can.Bus(interface="etvhub", channel="127.0.0.1:1")


def test_a_client_that_dies_mid_relay_does_not_stop_the_hub(hub):
    a, b, dying = _bus(hub), _bus(hub), _bus(hub)
    try:
        dying._socket.close()  # gone without a goodbye, as a killed process
        for n in range(200):  # relays to the dead client fail while others go on
            a.send(can.Message(arbitration_id=n, data=bytes(8), is_extended_id=False))
        assert [b.recv(2.0).arbitration_id for _ in range(200)] == list(range(200))
        late = _bus(hub)
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert late.recv(2.0).arbitration_id == 0x123
        late.shutdown()
    finally:
        a.shutdown()
        b.shutdown()
