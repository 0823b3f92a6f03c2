"""What each run of a campaign must meet: ``metric OP number`` on a scalar metric of the results
table (``rms_error_rad < 0.02``, ``t90_vs_limit < 1.3``), or ``no limp-home``.

A metric a run did not measure (None: a step never reached 90 %, no hold to judge a fault
estimate on) fails its requirement: a run passes on what it showed, not on what it could not.
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from etv_hil.tools.campaigns.results import LIMP_HOME_COLUMN, METRIC_COLUMNS

_OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
}
_COMPARISON = re.compile(r"\s*([a-z_][a-z0-9_]*)\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*")
_NO_LIMP_HOME = re.compile(r"\s*no\s+limp[-_ ]home\s*")


@dataclass(frozen=True)
class Requirement:
    text: str
    """As written in the campaign, normalised (``rms_error_rad < 0.02``): the column's name."""
    metric: str
    operator: str
    bound: float

    @property
    def column(self) -> str:
        return f"pass: {self.text}"

    def margin(self, value: float) -> float:
        """How far ``value`` is on the passing side (negative: failing), in the metric's unit."""
        return self.bound - value if self.operator.startswith("<") else value - self.bound

    def passed(self, metrics: Mapping[str, object]) -> bool:
        value = metrics.get(self.metric)
        if value is None or isinstance(value, str):
            return False
        number = float(value)  # type: ignore[arg-type]
        return math.isfinite(number) and _OPERATORS[self.operator](number, self.bound)


def parse_requirement(text: str) -> Requirement:
    if _NO_LIMP_HOME.fullmatch(text):
        # limp_home is 1 in a run whose ECU entered limp-home: "no limp-home" is limp_home < 0.5
        return Requirement("no limp-home", LIMP_HOME_COLUMN, "<", 0.5)
    match = _COMPARISON.fullmatch(text)
    if match is None:
        raise ValueError(f"expected 'METRIC < NUMBER' (or <=, >, >=) or 'no limp-home', got {text!r}")
    metric, op, number = match.groups()
    if metric not in METRIC_COLUMNS:
        raise ValueError(f"unknown metric {metric!r} (known: {', '.join(METRIC_COLUMNS)})")
    try:
        bound = float(number)
    except ValueError:
        raise ValueError(f"expected a number after {op!r}, got {number!r}") from None
    if not math.isfinite(bound):
        raise ValueError(f"expected a finite bound, got {number!r}")
    return Requirement(f"{metric} {op} {number}", metric, op, bound)
