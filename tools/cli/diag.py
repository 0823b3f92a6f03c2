"""``etv-hil diag``: a UDS tester for the virtual ECU (or any ECU of this description) on a
python-can bus, in the style of python-can's tools: read and clear the DTCs, read and write data
identifiers, reset the ECU, export the diagnostic description.

udsoncan's ``Client`` does the talking (``tools.diagnostics.tester``), so what this command shows is
what any udsoncan tester gets.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from etv_hil.dbc import choice_names, load_database
from etv_hil.ecu.diagnostics.description import (
    Description,
    DidDescription,
    dtc_code,
    dtc_number,
    load_description,
)
from etv_hil.ecu.diagnostics.dtc_memory import STATUS_BIT_NAMES
from etv_hil.tools.cli import COMMANDS
from etv_hil.tools.cli.common import EXIT_FAILURE, UsageError
from etv_hil.tools.runtime.bus import add_bus_arguments, bus_name, open_bus, settings_from_args

DEFAULT_MASK = 0x2F
"""The DTCs that failed: now, this cycle, pending, confirmed, or since the last clear."""


def _byte(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a byte, e.g. 0x2F") from None
    if not 0 <= value <= 0xFF:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a byte 0..0xFF")
    return value


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected seconds") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive time in s")
    return value


def register(commands: argparse._SubParsersAction) -> None:
    diag = commands.add_parser("diag", help=COMMANDS["diag"])
    diag.add_argument("--timeout", type=_positive_seconds, default=2.0, help="per request, in s (default 2)")
    add_bus_arguments(diag, from_config=True)
    actions = diag.add_subparsers(dest="action", required=True, metavar="ACTION")
    read_dtc = actions.add_parser(
        "read-dtc", help="the DTCs whose status has a bit of --mask, and their bits"
    )
    read_dtc.add_argument(
        "--mask", type=_byte, default=DEFAULT_MASK, help=f"status mask (default 0x{DEFAULT_MASK:02X})"
    )
    read_dtc.add_argument("--all", action="store_true", help="every supported DTC (ReadDTCInformation 0x0A)")
    read_dtc.add_argument("--snapshot", action="store_true", help="with each DTC's snapshot record")
    read_dtc.add_argument(
        "--extended", action="store_true", help="with each DTC's occurrence and aging counters"
    )
    read_dtc.add_argument("--json", action="store_true", help="print JSON instead of text")
    clear = actions.add_parser("clear-dtc", help="ClearDiagnosticInformation (every DTC, or --dtc)")
    clear.add_argument("--dtc", help="one DTC, e.g. P0120-1C (default: all)")
    read = actions.add_parser("read", help="ReadDataByIdentifier: DIDs by name or number")
    read.add_argument("dids", nargs="+", metavar="DID", help="e.g. PlateAngle or 0x0101")
    write = actions.add_parser(
        "write", help="WriteDataByIdentifier (extended session, SecurityAccess with the documented key)"
    )
    write.add_argument("did", metavar="DID")
    write.add_argument("value")
    reset = actions.add_parser("reset", help="ECUReset (hard, or --soft)")
    reset.add_argument("--soft", action="store_true")
    export = actions.add_parser("export", help="write the diagnostic description as JSON (no bus needed)")
    export.add_argument("--out", type=Path, help="file to write (default: standard output)")
    diag.set_defaults(handler=run)


def _did(text: str) -> DidDescription:
    description = load_description()
    try:
        did = description.did(int(text, 0))
    except ValueError:
        did = next((d for d in description.dids if d.name.lower() == text.lower()), None)
    if did is None:
        names = ", ".join(d.name for d in description.dids)
        raise UsageError(f"DID {text!r}: not an identifier of the ECU's description ({names})")
    return did


def _status_text(status: int) -> str:
    return " ".join(name for bit, name in enumerate(STATUS_BIT_NAMES) if status & (1 << bit)) or "-"


def _checked_action(args: argparse.Namespace) -> tuple[list[DidDescription], int]:
    """The DIDs and the DTC group the action names, checked before a bus is opened: a bad DID or
    DTC is a usage error, whatever the bus."""
    dids = [_did(text) for text in args.dids] if args.action == "read" else []
    if args.action == "write":
        dids = [_did(args.did)]
        if not dids[0].writable:
            raise UsageError(f"DID {dids[0].name}: not writable")
        value = args.value
        if not (value.isascii() and value.isprintable() and len(value) <= dids[0].length):
            raise UsageError(
                f"{args.value!r}: not a value of {dids[0].name} ({dids[0].length} printable ASCII)"
            )
    group = 0xFFFFFF
    if args.action == "clear-dtc" and args.dtc:
        try:
            group = dtc_number(args.dtc)
        except ValueError as exc:
            raise UsageError(f"--dtc: {exc}") from None
    return dids, group


def _export(args: argparse.Namespace) -> int:
    from etv_hil.tools.diagnostics.export import export_document

    text = json.dumps(export_document(), indent=1)
    if args.out is None:
        print(text)
    else:
        args.out.write_text(text + "\n")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.action == "export":
        return _export(args)
    dids, group = _checked_action(args)
    settings = settings_from_args(args)
    # udsoncan logs each timeout and negative response as a warning; this command says it once.
    for name in ("UdsClient", "Connection", "isotp"):
        logging.getLogger(name).addHandler(logging.NullHandler())
        logging.getLogger(name).propagate = False
    from etv_hil.tools.diagnostics.tester import bus_client, client_config
    from udsoncan.exceptions import NegativeResponseException, TimeoutException

    actions: dict[str, Callable[[Any], int]] = {
        "read-dtc": lambda c: _read_dtc(c, args),
        "clear-dtc": lambda c: _clear(c, group),
        "read": lambda c: _read(c, dids),
        "write": lambda c: _write(c, dids[0], args.value),
        "reset": lambda c: _reset(c, args.soft),
    }
    config = client_config()  # before the bus: frames pile up in its buffer while this reads files
    bus = open_bus(settings)
    try:
        with bus_client(bus, timeout_s=args.timeout, config=config) as client:
            return actions[args.action](client)
    except TimeoutException:
        where = bus_name(settings)
        print(
            f"etv-hil: error: no response from the ECU on {where} within {args.timeout:g} s", file=sys.stderr
        )
        return EXIT_FAILURE
    except NegativeResponseException as exc:
        response = exc.response
        print(
            f"etv-hil: error: the ECU refused {response.service.get_name()}: "
            f"NRC 0x{response.code:02X} {response.code_name}",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()


def _did_name(description: Description, identifier: int) -> str:
    did = description.did(identifier)
    return did.name if did else f"0x{identifier:04X}"


def _snapshot(client: Any, description: Description, dtc_id: int) -> dict[str, Any]:
    records = client.get_dtc_snapshot_by_dtc_number(dtc_id, 0xFF).service_data.dtcs
    return {_did_name(description, r.did): r.data for record in records for r in record.snapshots}


def _extended(client: Any, description: Description, dtc_id: int) -> dict[str, int]:
    records = client.get_dtc_extended_data_by_dtc_number(dtc_id, 0xFF).service_data.dtcs
    names = {description.occurrence_record: "occurrence_counter", description.aging_record: "aging_counter"}
    return {
        names.get(r.record_number, str(r.record_number)): r.raw_data[0]
        for record in records
        for r in record.extended_data
    }


def _dtc_entry(client: Any, description: Description, dtc: Any, args: argparse.Namespace) -> dict[str, Any]:
    known = description.dtc(dtc.id)
    status = dtc.status.get_byte_as_int()
    entry: dict[str, Any] = {
        "dtc": dtc_code(dtc.id),
        "status": status,
        "bits": [name for bit, name in enumerate(STATUS_BIT_NAMES) if status & (1 << bit)],
        "name": known.name if known else "",
        "text": known.text if known else "",
    }
    if args.snapshot:
        entry["snapshot"] = _snapshot(client, description, dtc.id)
    if args.extended:
        entry["extended"] = _extended(client, description, dtc.id)
    return entry


def _print_entries(entries: list[dict[str, Any]], mask: int) -> None:
    if not entries:
        print(f"no DTC with a status bit of 0x{mask:02X}")
    for entry in entries:
        print(f"{entry['dtc']}  0x{entry['status']:02X}  {entry['name']:<28} {_status_text(entry['status'])}")
        for label in ("snapshot", "extended"):
            if label in entry:
                values = ", ".join(
                    f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in entry[label].items()
                )
                print(f"    {label}: {values or 'none'}")


def _read_dtc(client: Any, args: argparse.Namespace) -> int:
    description = load_description()
    response = client.get_supported_dtc() if args.all else client.get_dtc_by_status_mask(args.mask)
    entries = [_dtc_entry(client, description, dtc, args) for dtc in response.service_data.dtcs]
    if args.json:
        print(json.dumps(entries, indent=1))
    else:
        _print_entries(entries, args.mask)
    return 0


def _clear(client: Any, group: int) -> int:
    client.clear_dtc(group)
    print("cleared every DTC" if group == 0xFFFFFF else f"cleared {dtc_code(group)}")
    return 0


def _value_names(unit: str) -> dict[int, str]:
    """A DID whose unit is a DBC signal (``ECU_Status.OperatingMode``) reads as its value table."""
    message, _, signal = unit.partition(".")
    if not signal:
        return {}
    try:
        return {value: name for name, value in choice_names(load_database(), message, signal).items()}
    except KeyError:
        return {}


def _read(client: Any, dids: list[DidDescription]) -> int:
    values = client.read_data_by_identifier([did.identifier for did in dids]).service_data.values
    for did in dids:
        value = values[did.identifier]
        names = _value_names(did.unit)
        if names:
            print(f"0x{did.identifier:04X} {did.name} = {names.get(int(value), value)}")
            continue
        shown = (
            value.hex() if isinstance(value, bytes) else f"{value:.6g}" if isinstance(value, float) else value
        )
        print(f"0x{did.identifier:04X} {did.name} = {shown} {did.unit}".rstrip())
    return 0


def _write(client: Any, did: DidDescription, value: str) -> int:
    client.change_session(3)
    client.unlock_security_access(1)
    client.write_data_by_identifier(did.identifier, value)
    print(f"0x{did.identifier:04X} {did.name} written")
    return 0


def _reset(client: Any, soft: bool) -> int:
    client.ecu_reset(3 if soft else 1)
    print("the ECU resets")
    return 0
