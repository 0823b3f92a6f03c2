"""Faults of the throttle body: scheduled by a scenario, or commanded by the fault-injection frame.

The fault kinds are the value table of ``Bench_FaultInject.FaultKind`` in the DBC; a scenario names
them in snake case (``actuator_voltage`` for ``ActuatorVoltage``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from etv_hil.dbc import choice_names, load_database, position_sensor_characteristics, signal_limits

CLEAR_ALL = "Clear"


def _snake(name: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()


def fault_kinds() -> dict[str, int]:
    """Fault kind (DBC name) to its raw FaultKind value, without ``Clear``."""
    names = choice_names(load_database(), "Bench_FaultInject", "FaultKind")
    return {name: value for name, value in names.items() if name != CLEAR_ALL}


def fault_kind(text: str) -> str:
    """The DBC fault kind for a scenario's name (``actuator_voltage``) or the DBC name itself."""
    for name in fault_kinds():
        if text in (name, _snake(name)):
            return name
    expected = ", ".join(_snake(name) for name in fault_kinds())
    raise ValueError(f"unknown fault kind {text!r}; expected one of {expected}")


def fault_value_range(kind: str) -> tuple[float, float, str]:
    """What a fault's value may be, by DBC kind: a loss of effectiveness is a share, a TPS offset
    stays within the ADC's input range, everything else within what ``Bench_FaultInject`` carries."""
    if kind == "ActuatorEffectiveness":
        return 0.0, 1.0, "share of the actuator's effectiveness lost"
    if kind in ("TPS1Offset", "TPS2Offset"):
        full_scale = position_sensor_characteristics()[0].adc_full_scale_v
        return -full_scale, full_scale, "V at the ADC input"
    low, high = signal_limits(load_database(), "Bench_FaultInject", "FaultValue")
    return low, high, "as Bench_FaultInject.FaultValue carries it"


@dataclass(frozen=True)
class ScheduledFault:
    kind: str
    start_s: float
    end_s: float = math.inf
    value: float = 0.0

    def active_at(self, time_s: float) -> bool:
        return self.start_s <= time_s < self.end_s


@dataclass
class ActiveFaults:
    """What is applied to the plant during one control period."""

    actuator_voltage_v: float = 0.0
    actuator_effectiveness_loss: float = 0.0
    stuck_plate: bool = False
    tps1_offset_v: float = 0.0
    tps2_offset_v: float = 0.0
    tps1_open: bool = False
    tps2_open: bool = False

    @property
    def sensor_fault(self) -> bool:
        return bool(self.tps1_offset_v or self.tps2_offset_v or self.tps1_open or self.tps2_open)

    def add(self, kind: str, value: float) -> None:
        """Superpose one fault of a DBC kind; additive faults add, switches switch on."""
        if kind == "ActuatorVoltage":
            self.actuator_voltage_v += value
        elif kind == "ActuatorEffectiveness":
            self.actuator_effectiveness_loss = min(max(self.actuator_effectiveness_loss + value, 0.0), 1.0)
        elif kind == "StuckPlate":
            self.stuck_plate = True
        elif kind == "TPS1Offset":
            self.tps1_offset_v += value
        elif kind == "TPS2Offset":
            self.tps2_offset_v += value
        elif kind == "TPS1Open":
            self.tps1_open = True
        elif kind == "TPS2Open":
            self.tps2_open = True
        else:
            raise ValueError(f"fault kind {kind!r} has no plant model")


@dataclass
class FaultManager:
    """Scheduled faults plus those commanded over CAN; both add up where they overlap."""

    schedule: list[ScheduledFault] = field(default_factory=list)
    commanded: dict[str, float] = field(default_factory=dict)

    def command(self, kind_value: int, active: bool, value: float) -> None:
        """Apply or remove one fault as the ``Bench_FaultInject`` frame says."""
        if kind_value == choice_names(load_database(), "Bench_FaultInject", "FaultKind")[CLEAR_ALL]:
            self.commanded.clear()
            return
        kind = {v: k for k, v in fault_kinds().items()}[kind_value]
        if active:
            self.commanded[kind] = value
        else:
            self.commanded.pop(kind, None)

    def active_at(self, time_s: float) -> ActiveFaults:
        faults = ActiveFaults()
        for scheduled in self.schedule:
            if scheduled.active_at(time_s):
                faults.add(scheduled.kind, scheduled.value)
        for kind, value in self.commanded.items():
            faults.add(kind, value)
        return faults
