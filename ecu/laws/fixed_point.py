"""Fixed-point arithmetic as a 32-bit ECU does it: Q formats, round to nearest, saturate, 64-bit MACs.

A value ``v`` in format ``Q(frac)`` is the integer ``round(v * 2**frac)`` held in 32 bits
(``[-2**31, 2**31 - 1]``, saturating). A product of two 32-bit values is exact in a 64-bit
accumulator; ``shift_round`` brings it back to a target format rounding to nearest (halves away
from zero, MATLAB's ``Round``) and ``saturate32`` clamps it: round to nearest and saturate on
overflow, as MATLAB's ``fimath`` convention for embedded code.

``coefficient`` picks each constant's format by range analysis: the most fractional bits that
keep ``|c| * 2**frac`` inside 31 bits (one guard bit), so a small coefficient such as
``Ts = 0.001`` keeps its 30 significant bits instead of rounding to zero (ecu/DESIGN.md, "Fixed point").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1


def saturate32(value: int) -> int:
    return INT32_MIN if value < INT32_MIN else INT32_MAX if value > INT32_MAX else value


def saturate64(value: int) -> int:
    return INT64_MIN if value < INT64_MIN else INT64_MAX if value > INT64_MAX else value


def shift_round(value: int, shift: int) -> int:
    """``value / 2**shift`` rounded to nearest, halves away from zero (``shift`` may be <= 0)."""
    if shift <= 0:
        return value << -shift
    half = 1 << (shift - 1)
    return (value + half) >> shift if value >= 0 else -((-value + half) >> shift)


def to_fixed(value: float, frac: int) -> int:
    """Quantise a real number to ``Q(frac)`` in 32 bits, rounding to nearest and saturating."""
    scaled = value * (1 << frac) if frac >= 0 else value / (1 << -frac)
    return saturate32(math.floor(scaled + 0.5) if scaled >= 0 else -math.floor(-scaled + 0.5))


def to_float(raw: int, frac: int) -> float:
    return raw / (1 << frac) if frac >= 0 else raw * (1 << -frac)


@dataclass(frozen=True)
class Coefficient:
    """A constant with its own Q format."""

    raw: int
    frac: int

    @property
    def value(self) -> float:
        return to_float(self.raw, self.frac)


def coefficient(value: float, guard_bits: int = 1) -> Coefficient:
    """The format with the most fractional bits in which ``value`` fits 32 bits with guard bits."""
    if value == 0.0:
        return Coefficient(0, 0)
    integer_bits = max(math.frexp(abs(value))[1], -60)  # |value| < 2**integer_bits
    frac = 31 - guard_bits - integer_bits
    return Coefficient(to_fixed(value, frac), frac)


def product(a_raw: int, a_frac: int, b_raw: int, b_frac: int, out_frac: int) -> int:
    """``a * b`` in ``Q(out_frac)``: exact 64-bit product, one rounding, saturated to 32 bits."""
    return saturate32(shift_round(a_raw * b_raw, a_frac + b_frac - out_frac))


def mac(terms: list[tuple[int, int, int, int]], out_frac: int, accumulator_frac: int = 40) -> int:
    """``sum a_i * b_i`` for ``(a_raw, a_frac, b_raw, b_frac)`` terms, accumulated in 64 bits at
    ``Q(accumulator_frac)`` and rounded once into ``Q(out_frac)``."""
    total = 0
    for a_raw, a_frac, b_raw, b_frac in terms:
        total = saturate64(total + shift_round(a_raw * b_raw, a_frac + b_frac - accumulator_frac))
    return saturate32(shift_round(total, accumulator_frac - out_frac))


def divide(numerator: int, denominator: int) -> int:
    """Integer division rounded to nearest, halves away from zero."""
    quotient, remainder = divmod(abs(numerator), abs(denominator))
    if 2 * remainder >= abs(denominator):
        quotient += 1
    return quotient if (numerator >= 0) == (denominator > 0) else -quotient
