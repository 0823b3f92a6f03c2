"""What each run of a campaign must meet: ``metric OP number`` on a scalar metric of the results
table (``rms_error_rad < 0.02``, ``t90_vs_limit < 1.3``), or ``no limp-home``. In a campaign with a
``baseline``, ``metric_vs_baseline OP number`` compares a run with the baseline's run on the same
draw (``rms_error_rad_vs_baseline <= 1.1``: at most 10 % above the PID's on the same part).

A metric a run did not measure (None: a step never reached 90 %, no hold to judge a fault
estimate on) fails its requirement: a run passes on what it showed, not on what it could not.
``... when measured`` says otherwise for one requirement: ``additive_detection_delay_s <= 0.02 when
measured`` judges only the runs with an additive fault (``undetected_additive_faults < 1`` judges
that each was seen).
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
_COMPARISON = re.compile(r"\s*([a-z_][a-z0-9_]*)\s*(<=|>=|<|>)\s*([-+0-9.eE]+)(\s+when\s+measured)?\s*")
_NO_LIMP_HOME = re.compile(r"\s*no\s+limp[-_ ]home\s*")
BASELINE_SUFFIX = "_vs_baseline"


@dataclass(frozen=True)
class Requirement:
    text: str
    """As written in the campaign, normalised (``rms_error_rad < 0.02``): the column's name."""
    metric: str
    operator: str
    bound: float
    when_measured: bool = False
    """A run that did not measure the metric passes this requirement."""

    @property
    def column(self) -> str:
        return f"pass: {self.text}"

    @property
    def paired(self) -> bool:
        """Judged against the baseline's run on the same draw, once both have run."""
        return self.metric.endswith(BASELINE_SUFFIX)

    def margin(self, value: float) -> float:
        """How far ``value`` is on the passing side (negative: failing), in the metric's unit."""
        return self.bound - value if self.operator.startswith("<") else value - self.bound

    def passed(self, metrics: Mapping[str, object]) -> bool:
        value = metrics.get(self.metric)
        if value is None or value == "":
            return self.when_measured
        if isinstance(value, str):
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
    metric, op, number, when = match.groups()
    if metric.removesuffix(BASELINE_SUFFIX) not in METRIC_COLUMNS:
        raise ValueError(
            f"unknown metric {metric!r} (known: {', '.join(METRIC_COLUMNS)}, each also with "
            f"{BASELINE_SUFFIX} in a campaign with a baseline)"
        )
    try:
        bound = float(number)
    except ValueError:
        raise ValueError(f"expected a number after {op!r}, got {number!r}") from None
    if not math.isfinite(bound):
        raise ValueError(f"expected a finite bound, got {number!r}")
    text = f"{metric} {op} {number}" + (" when measured" if when else "")
    return Requirement(text, metric, op, bound, when_measured=bool(when))
