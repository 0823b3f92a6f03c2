"""The compiled loop's parts give what the Python reference gives, bit for bit: the plant period
(``CompiledEmulator`` against ``ThrottleEmulator``) and the COM layer (``compile_com`` against
``dbc.com``), over every fault kind, both friction models, backlash and payloads good and bad."""

from __future__ import annotations

import json
import math
import random
import shutil

import can
import pytest
from e2e.p01 import e2e_p01_protect
from etv_hil.dbc.com import Com
from etv_hil.plant_emulator import faults
from etv_hil.plant_emulator.emulator import ThrottleEmulator
from etv_hil.plant_emulator.faults import ScheduledFault, StuckPlate
from etv_hil.plant_emulator.profiles import get_profile, with_overrides
from etv_hil.tools.runs.compiled import CompiledEmulator, compile_com, compiled_emulator

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)

EVERY_KIND = [
    ScheduledFault("ActuatorVoltage", 0.1, 0.3, 1.2),
    ScheduledFault("ActuatorVoltage", 0.2, 0.4, -0.7),
    ScheduledFault("ActuatorEffectiveness", 0.2, 0.5, 0.3),
    ScheduledFault("StuckPlate", 0.6, 0.7),
    ScheduledFault("TPS1Offset", 0.75, 0.8, 0.2),
    ScheduledFault("TPS2Offset", 0.1, 0.9, -0.3),
    ScheduledFault("TPS2Open", 0.85, 0.9),
    ScheduledFault("TPS1Open", 0.95, 1.0),
]


def _emulator(friction: str, backlash: bool, schedule: list[ScheduledFault]) -> ThrottleEmulator:
    parameters = get_profile("loh2013")
    if backlash:
        parameters = with_overrides(parameters, {"backlash_rad": 0.01})
    return ThrottleEmulator(
        parameters, 0.001, friction=friction, seed=3, schedule=schedule, initial_angle_rad=0.3
    )


@pytest.mark.parametrize("friction", ["stiction", "smooth"])
@pytest.mark.parametrize("backlash", [False, True])
def test_the_compiled_plant_period_reads_and_moves_as_the_python_emulator_bit_for_bit(friction, backlash):
    python = _emulator(friction, backlash, EVERY_KIND)
    compiled = CompiledEmulator(_emulator(friction, backlash, EVERY_KIND))
    commands = random.Random(5)
    kinds = faults.fault_kinds()
    for step in range(1500):
        python_readings, python_truth = python.sample()
        compiled_readings, compiled_truth = compiled.sample()
        assert compiled_readings == python_readings, step
        assert compiled_truth == python_truth, step
        # large duties, an open bridge now and then (the current freewheels), a duty on a rounding edge
        duty = commands.uniform(-120.0, 120.0) if commands.random() < 0.9 else 0.05
        enabled = commands.random() < 0.85
        if step == 300:  # a fault commanded over CAN adds to the schedule
            for emulator in (python, compiled):
                emulator.faults.command(kinds["ActuatorEffectiveness"], True, 0.5)
        for emulator in (python, compiled):
            emulator.advance(duty, enabled)
    assert compiled.step_index == python.step_index


def test_a_fault_kind_the_c_does_not_model_keeps_the_python_plant(monkeypatch):
    class Frozen(StuckPlate):  # a user's kind: its effects are its own methods, unknown to the C
        kind = "Frozen"

    monkeypatch.setitem(faults.FAULTS, "Frozen", Frozen())
    emulator = _emulator("stiction", False, [])
    assert compiled_emulator(emulator) is emulator


def _values(message, rng: random.Random) -> dict[str, float]:
    """Signals in range, beyond it, NaN, integers, on half steps of the resolution."""
    values = {}
    for signal in message.signals:
        if signal.name in ("CRC", "AliveCounter"):
            continue
        low = signal.minimum if signal.minimum is not None else -1e3
        high = signal.maximum if signal.maximum is not None else 1e3
        pick = rng.random()
        if pick < 0.05:
            value = math.nan
        elif pick < 0.15:
            value = rng.uniform(low - 5, high + 5)
        elif pick < 0.3:
            value = rng.randint(int(low), int(min(high, 2**40)))
        elif pick < 0.4:
            value = round(rng.uniform(low, high) / signal.scale) * signal.scale + signal.scale / 2
        else:
            value = rng.uniform(low, high)
        values[signal.name] = value
    return values


@pytest.mark.parametrize("node", ["ECU", "ThrottleBody", "TestBench"])
def test_the_compiled_com_layer_packs_checks_and_counts_as_the_python_one(node):
    rng = random.Random(2)
    python, compiled = Com(node, 0.001), compile_com(Com(node, 0.001))
    assert any(channel.compiled is not None for channel in compiled.tx.values())
    for name, channel in python.tx.items():
        for _ in range(1000):
            values = _values(channel.message, rng)
            assert compiled.encode(name, values).data == python.encode(name, values).data, (name, values)
    step = 0
    for name, channel in python.rx.items():
        for _ in range(1000):
            data = bytearray(rng.randbytes(channel.message.length))
            if channel.protected and rng.random() < 0.7:
                e2e_p01_protect(data, channel.data_id, length=len(data), increment_counter=False)
            if rng.random() < 0.02:
                data = data[:-1]
            frame = can.Message(arbitration_id=channel.message.frame_id, data=data, is_extended_id=False)
            step += 1
            assert compiled.receive(frame, step) == python.receive(frame, step)
            signals = compiled.rx[name].signals
            assert signals == channel.signals
            assert [type(v) for v in (signals or {}).values()] == [
                type(v) for v in (channel.signals or {}).values()
            ]
    # the statistics, in the order metrics.json writes them
    assert json.dumps(compiled.statistics()) == json.dumps(python.statistics())
