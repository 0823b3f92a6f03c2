"""Shared fixtures: short scenarios and in-process nodes on python-can's virtual bus."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import pytest

from tools.scenario import Scenario, parse_scenario

STEP_SCENARIO = """
name = "step"
duration_s = {duration}
control_period_s = 0.001
seed = 7

[reference]
kind = "step"
initial_rad = 0.3
final_rad = {final}
time_s = 0.0

[plant]
profile = "loh2013"
initial_angle_rad = 0.3
"""


def step_scenario(final_rad: float = 0.8, duration_s: float = 1.0, extra: str = "") -> Scenario:
    return parse_scenario(STEP_SCENARIO.format(duration=duration_s, final=final_rad) + extra, "step.toml")


@pytest.fixture
def virtual_channel() -> str:
    return f"test-{uuid.uuid4().hex}"


@pytest.fixture
def bus_pair(virtual_channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    first = can.Bus(interface="virtual", channel=virtual_channel)
    second = can.Bus(interface="virtual", channel=virtual_channel)
    yield first, second
    first.shutdown()
    second.shutdown()
