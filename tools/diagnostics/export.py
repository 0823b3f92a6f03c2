"""The ECU's diagnostic description exported for a user's tester: one JSON document (in the spirit
of a CANdela/ODX data set, not either format) with the transport (the DBC's diagnostic frame IDs,
ISO-TP padding), sessions and timing, the security algorithm, the DTCs with their J2012 codes,
the DIDs with their layouts, the snapshot and extended data records, the services.

``tester_config`` reads such a document back into udsoncan's client configuration, so a tester
with nothing but the export (and this function, or its own reading of the JSON) talks to the ECU.
"""

from __future__ import annotations

from typing import Any

from etv_hil.dbc import load_database
from etv_hil.ecu.diagnostics.description import (
    Description,
    DidDescription,
    DtcDescription,
    load_description,
    security_key,
)
from etv_hil.tools.diagnostics.tester import PADDING_BYTE, client_config

EXPORT_FORMAT = "etv-hil-diagnostics/1"
SERVICES = {
    "0x10": "DiagnosticSessionControl (0x01 default, 0x03 extended)",
    "0x11": "ECUReset (0x01 hard, 0x03 soft)",
    "0x14": "ClearDiagnosticInformation (0xFFFFFF or one DTC)",
    "0x19": "ReadDTCInformation (0x01, 0x02, 0x04, 0x06, 0x0A)",
    "0x22": "ReadDataByIdentifier",
    "0x27": "SecurityAccess (level 1: 0x01 requestSeed, 0x02 sendKey; extended session)",
    "0x2E": "WriteDataByIdentifier (extended session, security unlocked)",
    "0x3E": "TesterPresent (0x00)",
    "0x85": "ControlDTCSetting (0x01 on, 0x02 off; extended session)",
    "0x31": "RoutineControl (0x01 start: 0x78 then the result, 0x02 stop, 0x03 results; extended session)",
}


def export_document(description: Description | None = None) -> dict[str, Any]:
    d = description or load_description()
    database = load_database()

    def frame(name: str) -> dict[str, Any]:
        message = database.get_message_by_name(name)
        return {"message": name, "id": f"0x{message.frame_id:03X}", "extended_id": message.is_extended_frame}

    return {
        "format": EXPORT_FORMAT,
        "ecu": "ECU",
        "transport": {
            "protocol": "ISO 15765-2, normal 11-bit addressing, classic CAN",
            "physical_request": frame("Diag_PhysicalRequest"),
            "functional_request": frame("Diag_FunctionalRequest"),
            "response": frame("Diag_Response"),
            "padding_byte": f"0x{PADDING_BYTE:02X}",
        },
        "sessions": {"0x01": "default", "0x03": "extended"},
        "timing": {"p2_ms": d.p2_ms, "p2_star_ms": d.p2_star_ms, "s3_ms": d.s3_ms, "reset_ms": d.reset_ms},
        "security": {
            "level": 1,
            "seed_bytes": 4,
            "algorithm": "key = rotate_left_32(seed, 7) XOR key_constant, big-endian",
            "key_constant": f"0x{d.key_constant:08X}",
            "attempts": d.security_attempts,
            "lockout_ms": d.security_lockout_ms,
        },
        "memory": {
            "aging_cycles": d.aging_cycles,
            "healing_cycles": d.healing_cycles,
            "status_availability_mask": "0xFF",
        },
        "services": SERVICES,
        "dtcs": [_dtc(dtc) for dtc in d.dtcs],
        "dids": [_did(did) for did in d.dids],
        "snapshot": {
            "record": d.snapshot_record,
            "dids": [f"0x{did.identifier:04X}" for did in d.snapshot_dids],
        },
        "routine": {
            "id": f"0x{d.routine.identifier:04X}",
            "name": d.routine.name,
            "status_record": "status (0 passed, 1 failed, 2 stopped, 3 running), max error uint16 0.0001 rad",
        },
        "extended_data": {
            "records": {str(d.occurrence_record): "occurrence_counter", str(d.aging_record): "aging_counter"},
            "record_bytes": 1,
        },
    }


def _dtc(dtc: DtcDescription) -> dict[str, Any]:
    return {
        "code": dtc.code,
        "number": f"0x{dtc.number:06X}",
        "name": dtc.name,
        "text": dtc.text,
        "confirmation_cycles": dtc.confirmation_cycles,
        "warning_indicator": dtc.warning_indicator,
    }


def _did(did: DidDescription) -> dict[str, Any]:
    return {
        "id": f"0x{did.identifier:04X}",
        "name": did.name,
        "type": did.type,
        "length": did.length,
        "scale": did.scale,
        "unit": did.unit,
        "writable": did.writable,
    }


class ExportError(ValueError):
    """An export document that does not read back; the message names the entry."""


def tester_config(document: dict[str, Any]) -> dict[str, Any]:
    """udsoncan's client configuration from an export document alone."""
    if not isinstance(document, dict) or document.get("format") != EXPORT_FORMAT:
        raise ExportError(f"not a diagnostic export of format {EXPORT_FORMAT}")
    from etv_hil.tools.diagnostics.tester import DidCodec

    config = client_config()  # udsoncan's defaults with this project's codecs, replaced below
    codecs = {}
    for entry in document["dids"]:
        did = DidDescription(
            identifier=int(entry["id"], 16),
            name=str(entry["name"]),
            type=str(entry["type"]),
            scale=float(entry["scale"]),
            unit=str(entry["unit"]),
            source="",
            length=int(entry["length"]),
            writable=bool(entry["writable"]),
        )
        codecs[did.identifier] = DidCodec(did)
    config["data_identifiers"] = codecs
    config["extended_data_size"] = int(document["extended_data"]["record_bytes"])
    constant = int(document["security"]["key_constant"], 16)

    def key(level: int, seed: bytes, params: object = None) -> bytes:
        return security_key(bytes(seed), constant)

    config["security_algo"] = key
    return config
