"""The virtual ECU as a node of the schedulers in ``tools.runtime``: COM + the control task."""

from __future__ import annotations

import time

import can

from ecu.application import EcuOutputs, ThrottleControlTask
from ecu.com import EcuCom
from tools.runtime import LatencyLog


class EcuNode:
    def __init__(self, task: ThrottleControlTask, wait_for_setpoint: bool = True) -> None:
        """``wait_for_setpoint``: in lockstep, a step on a setpoint cycle also waits for the setpoint."""
        self.task = task
        self.com = EcuCom(task.period_s, task.law.controller_type)
        self.wait_for_setpoint = wait_for_setpoint
        self.step_index = 0
        self.deadline_misses = 0
        self.last_outputs: EcuOutputs | None = None
        self.loop_latency = LatencyLog()
        """Position frame received -> its command frame ready to send."""
        self._position_received_s: float | None = None

    @property
    def finished(self) -> bool:
        return False

    def start(self) -> list[can.Message]:
        return []

    def on_frame(self, frame: can.Message) -> None:
        if self.com.receive(frame, self.step_index) == "TB_Sensors":
            self._position_received_s = time.perf_counter()

    def ready(self) -> bool:
        rx = self.com.com
        if not rx.is_fresh("TB_Sensors"):
            return False
        return not (self.wait_for_setpoint and self.com.setpoint_due(self.step_index)) or rx.is_fresh(
            "Bench_Setpoint"
        )

    def step(self) -> list[can.Message]:
        outputs = self.task.step(self.com.inputs(self.step_index))
        self.last_outputs = outputs
        frames = self.com.frames(outputs, self.step_index, self.deadline_misses)
        self.step_index += 1
        if self._position_received_s is not None:
            self.loop_latency.add(time.perf_counter() - self._position_received_s)
            self._position_received_s = None
        return frames

    def statistics(self) -> dict[str, object]:
        return self.com.com.statistics() | {"loop_latency": self.loop_latency.summary()}

    def skip(self, periods: int) -> None:
        self.deadline_misses += periods
        self.step_index += periods
