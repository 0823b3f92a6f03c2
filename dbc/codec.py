"""Frame packing compiled once per message, with cantools' own signal conversions.

cantools validates, sorts and builds dictionaries on every ``encode``/``decode``; a node packs and
unpacks several frames every millisecond. For messages of little-endian integer signals (all of
``etv.dbc``) this codec precomputes each signal's bit position and mask and does one integer
shift-and-mask per signal, while the physical <-> raw conversion is cantools' own (same rounding,
same types). Other messages (big-endian, float or multiplexed signals) use cantools itself.
"""

from __future__ import annotations

from cantools.database.can import Message


class MessageCodec:
    def __init__(self, message: Message) -> None:
        self.message = message
        self.length = message.length
        self.compiled = not message.is_multiplexed() and all(
            signal.byte_order == "little_endian" and not signal.is_float for signal in message.signals
        )
        self._fields = [
            (
                signal.name,
                signal.start,
                (1 << signal.length) - 1,
                signal.is_signed,
                1 << (signal.length - 1),
                signal.conversion,
            )
            for signal in message.signals
        ]

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """Physical values of every signal (``data`` must have the message's length)."""
        if not self.compiled:
            return self.message.decode(bytes(data), decode_choices=False, scaling=True)  # type: ignore[return-value]
        word = int.from_bytes(data, "little")
        values = {}
        for name, start, mask, signed, sign_bit, conversion in self._fields:
            raw = (word >> start) & mask
            if signed and raw & sign_bit:
                raw -= mask + 1
            values[name] = conversion.raw_to_scaled(raw, False)
        return values

    def encode(self, values: dict[str, float]) -> bytes:
        """The payload for physical values already within their signals' ranges."""
        if not self.compiled:
            return self.message.encode(values, scaling=True, strict=False)
        word = 0
        for name, start, mask, _signed, _sign_bit, conversion in self._fields:
            word |= (int(conversion.numeric_scaled_to_raw(values[name])) & mask) << start
        return word.to_bytes(self.length, "little")
