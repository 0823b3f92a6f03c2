"""udsoncan's ``Client`` as a tester of this ECU: its configuration built from the ECU's diagnostic
description (each DID's codec, the snapshot's and extended data's sizes, the documented security
key), and the ISO-TP transport (``can-isotp``) on a python-can bus with the DBC's IDs."""

from __future__ import annotations

import copy
from typing import Any

import can
import isotp
import udsoncan
import udsoncan.configs
from etv_hil.dbc import load_database
from etv_hil.ecu.diagnostics.description import Description, DidDescription, load_description, security_key
from etv_hil.tools.runtime.bus import discard_buffered
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

PADDING_BYTE = 0xCC
SECURITY_LEVEL = 1


class DidCodec(udsoncan.DidCodec):
    """One DID as the description declares it (physical value <-> bytes)."""

    def __init__(self, did: DidDescription) -> None:
        self.did = did

    def encode(self, value: Any) -> bytes:
        did = self.did
        if did.type == "ascii" and not (str(value).isascii() and len(str(value)) <= did.length):
            raise ValueError(f"{value!r}: {did.name} takes at most {did.length} ASCII characters")
        return did.encode(value)

    def decode(self, data: bytes) -> Any:
        return self.did.decode(bytes(data))

    def __len__(self) -> int:
        return self.did.length


def client_config(description: Description | None = None) -> dict[str, Any]:
    """udsoncan's client configuration for this ECU."""
    description = description or load_description()
    config = copy.deepcopy(dict(udsoncan.configs.default_client_config))
    config["data_identifiers"] = {did.identifier: DidCodec(did) for did in description.dids}
    config["extended_data_size"] = 1  # each extended data record is one counter byte
    key_constant = description.key_constant

    def key(level: int, seed: bytes, params: object = None) -> bytes:  # udsoncan passes keywords
        return security_key(bytes(seed), key_constant)

    config["security_algo"] = key
    return config


def isotp_addresses() -> tuple[isotp.Address, isotp.Address]:
    """The physical and the functional tester addresses, from the DBC's diagnostic frames."""
    database = load_database()
    physical = database.get_message_by_name("Diag_PhysicalRequest").frame_id
    functional = database.get_message_by_name("Diag_FunctionalRequest").frame_id
    response = database.get_message_by_name("Diag_Response").frame_id
    mode = isotp.AddressingMode.Normal_11bits
    return isotp.Address(mode, txid=physical, rxid=response), isotp.Address(
        mode, txid=functional, rxid=response
    )


ISOTP_PARAMS: dict[str, Any] = {"tx_padding": PADDING_BYTE, "stmin": 0, "blocksize": 8}


STALE_DRAIN_S = 0.5
"""How long the tester reads away what its bus buffered before it listened (``discard_buffered``):
far more than a full socket buffer takes to read.

A socket's receive buffer is bounded (about 270 udp_multicast datagrams at Linux's default
``rmem_default``), and the kernel drops a datagram that finds it full. A tester that opened its bus,
then spent half a second on its imports and its configuration, found that buffer full of the ECU's
cyclic frames; the ECU's answer to the first request, 2 ms later, was dropped: the multi-frame
answer's first frame was never seen, so no flow control was sent and the ECU waited. Those frames
are stale to a tester (it asked nothing yet)."""


class _BusConnection(PythonIsoTpConnection):
    """udsoncan's ISO-TP connection that starts listening on an empty receive buffer."""

    def __init__(self, stack: isotp.CanStack, bus: can.BusABC) -> None:
        super().__init__(stack)
        self._bus = bus

    def open(self) -> _BusConnection:
        discard_buffered(self._bus, STALE_DRAIN_S)
        super().open()
        return self


def bus_client(
    bus: can.BusABC,
    functional: bool = False,
    timeout_s: float = 2.0,
    config: dict[str, Any] | None = None,
) -> Client:
    """A client on a python-can bus (can-isotp's threaded stack); the caller opens and closes it.

    Build ``config`` (``client_config()``, which reads the description) before the bus is opened, so
    that little traffic piles up between the bus's opening and the stack's first read; what does
    is dropped when the client opens (``discard_buffered``)."""
    physical, functional_address = isotp_addresses()
    stack = isotp.CanStack(bus, address=functional_address if functional else physical, params=ISOTP_PARAMS)
    config = dict(config) if config is not None else client_config()
    config["request_timeout"] = timeout_s
    return Client(_BusConnection(stack, bus), config=config)
