"""The DBC's message layouts as C tables for the compiled COM layer (``c/etv_com.c``).

As ``cantools generate_c_source`` turns a DBC into pack/unpack code, this turns it into the tables
that one fixed C interpreter runs; the DBC is data, so nothing of it is written into the C but
numbers, each checked before it is written (an integer within its type, a double written exactly
as a hexadecimal float, an infinite limit as ``INFINITY``): no name, comment or text of the file.

A message is in the tables when every signal is one ``dbc.codec`` packs with integer arithmetic
(little endian, not float, not multiplexed, at most 53 bits so that its raw value is exact in a
double) with an identity or linear conversion, and an E2E Profile 1 message has its CRC in byte 0
and its alive counter in the low nibble of byte 1 (the header ``autosar-e2e`` protects with
offset 0). Any other message stays with ``dbc.com``'s Python path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources

from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion
from etv_hil.dbc import ContractError, e2e_profile, message_attribute
from etv_hil.dbc.com import signal_ranges

SOURCE = "etv_com.c"
HEADER = "etv_com_tables.h"
TABLES = "etv_com_tables.c"
MAX_EXACT_BITS = 53
INT32 = (-(2**31), 2**31 - 1)
INT64 = (-(2**63), 2**63 - 1)


class CTableError(ContractError):
    """A number of the DBC that the C tables cannot hold as it is."""


@dataclass(frozen=True)
class CompiledMessage:
    """A message in the tables: its index there and its signals in table order."""

    index: int
    signals: tuple[str, ...]
    integer: tuple[bool, ...]
    """Which signals Python decodes to an ``int`` (an identity or integer conversion)."""
    protected: bool


def _conversion(signal: Signal) -> LinearConversion | LinearIntegerConversion | IdentityConversion | None:
    conversion = signal.conversion
    inner = getattr(conversion, "_conversion", conversion)  # a value table wraps its numeric one
    if isinstance(inner, (IdentityConversion, LinearIntegerConversion, LinearConversion)):
        return inner
    return None


def compilable(message: Message) -> bool:
    """Whether the tables can hold the message (see the module docstring)."""
    if message.is_multiplexed() or not 1 <= message.length <= 8:
        return False
    for signal in message.signals:
        if signal.byte_order != "little_endian" or signal.is_float or _conversion(signal) is None:
            return False
        if not 1 <= signal.length <= MAX_EXACT_BITS or signal.start + signal.length > 8 * message.length:
            return False
    if e2e_profile(message) == "P01":
        names = {s.name: s for s in message.signals}
        crc, counter = names.get("CRC"), names.get("AliveCounter")
        if (
            crc is None
            or counter is None
            or (crc.start, crc.length, counter.start, counter.length) != (0, 8, 8, 4)
        ):
            return False
    return True


def _integer(value: object, bounds: tuple[int, int], where: str) -> str:
    if isinstance(value, bool) or not isinstance(value, int) or not bounds[0] <= value <= bounds[1]:
        raise CTableError(f"{where}: {value!r} is not an integer the C tables can hold")
    return str(value)


def _double(value: object, where: str, infinite: bool = False) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CTableError(f"{where}: {value!r} is not a number")
    number = float(value)
    if math.isnan(number) or (math.isinf(number) and not infinite):
        raise CTableError(f"{where}: {value!r} is not a finite number")
    if math.isinf(number):
        return "INFINITY" if number > 0 else "-INFINITY"
    return number.hex()


def _signal_row(message: Message, signal: Signal, minimum: float, maximum: float) -> tuple[str, bool]:
    where = f"DBC message {message.name}, signal {signal.name}"
    conversion = _conversion(signal)
    linear = isinstance(conversion, LinearConversion)
    if linear:
        integer_scale, integer_offset = 1, 0
        scale, offset = conversion.scale, conversion.offset  # type: ignore[union-attr]
    else:
        integer_scale, integer_offset = conversion.scale, conversion.offset  # type: ignore[union-attr]
        scale, offset = 1.0, 0.0
    fields = (
        _integer(signal.start, (0, 63), where),
        _integer(signal.length, (1, MAX_EXACT_BITS), where),
        _integer(int(signal.is_signed), (0, 1), where),
        "ETV_COM_LINEAR" if linear else "ETV_COM_INTEGER",
        _integer(integer_scale, INT32, where),
        _integer(integer_offset, INT32, where),
        _double(scale, where),
        _double(offset, where),
        _double(minimum, where, infinite=True),
        _double(maximum, where, infinite=True),
    )
    if not linear and integer_scale == 0:
        raise CTableError(f"{where}: a scale of 0")
    if linear and float(scale) == 0.0:
        raise CTableError(f"{where}: a scale of 0")
    return "    {" + ", ".join(fields) + "},", not linear


def com_tables(database: Database) -> tuple[str, dict[str, CompiledMessage]]:
    """The C of the tables, and the messages they hold by name."""
    signal_rows: list[str] = []
    message_rows: list[str] = []
    compiled: dict[str, CompiledMessage] = {}
    for message in database.messages:
        if not compilable(message):
            continue
        where = f"DBC message {message.name}"
        names = [s.name for s in message.signals]
        protected = e2e_profile(message) == "P01"
        data_id = int(message_attribute(message, "E2EDataID"))
        first = len(signal_rows)
        integer = []
        for signal, limits in zip(message.signals, signal_ranges(message), strict=True):
            row, is_integer = _signal_row(message, signal, limits.minimum, limits.maximum)
            signal_rows.append(row)
            integer.append(is_integer)
        fields = (
            _integer(message.length, (1, 8), where),
            _integer(int(protected), (0, 1), where),
            _integer(data_id, (0, 0xFFFF), where),
            _integer(first, INT32, where),
            _integer(len(names), (1, 64), where),
            _integer(names.index("CRC") if protected else 0, (0, 63), where),
            _integer(names.index("AliveCounter") if protected else 0, (0, 63), where),
        )
        message_rows.append("    {" + ", ".join(fields) + "},")
        compiled[message.name] = CompiledMessage(
            len(message_rows) - 1, tuple(names), tuple(integer), protected
        )
    if not message_rows:
        raise CTableError("the DBC has no message the compiled COM layer can hold")
    text = "\n".join(
        [
            "/* Generated from the DBC by etv_hil.dbc.c_tables; do not edit. */",
            "#include <math.h>",
            f'#include "{HEADER}"',
            "",
            "const etv_com_signal etv_com_signal_table[] = {",
            *signal_rows,
            "};",
            "",
            "const etv_com_message etv_com_message_table[] = {",
            *message_rows,
            "};",
            "",
            f"const int32_t etv_com_message_count = {len(message_rows)};",
            "",
        ]
    )
    return text, compiled


def com_sources(database: Database) -> tuple[dict[str, str], dict[str, CompiledMessage]]:
    """The compiled COM layer's C sources for ``database``, and the messages the tables hold."""
    folder = resources.files("etv_hil.dbc").joinpath("c")
    tables, compiled = com_tables(database)
    sources = {name: folder.joinpath(name).read_text() for name in (SOURCE, HEADER)}
    return sources | {TABLES: tables}, compiled
