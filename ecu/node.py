"""The virtual ECU as a node of the HIL schedulers: COM + the control task, no clock and no bus.

The scheduler that runs it (lockstep, real time, or locked to the sensor frame) hands it frames,
asks whether its next step may run (``ready``) and sends what the step returns; it also owns the
clock and measures the latencies. ``on_frame`` says which frame triggers a step: a valid
``TB_Sensors``, as a throttle task is triggered by its ADC conversion.
"""

from __future__ import annotations

import can
from etv_hil.ecu.application import EcuOutputs, ThrottleControlTask
from etv_hil.ecu.com import EcuCom


class EcuNode:
    def __init__(self, task: ThrottleControlTask, wait_for_setpoint: bool = True) -> None:
        """``wait_for_setpoint``: in lockstep, a step on a setpoint cycle also waits for the setpoint."""
        self.task = task
        self.com = EcuCom(task.period_s, task.law.controller_type)
        self.wait_for_setpoint = wait_for_setpoint
        self.step_index = 0
        self.deadline_misses = 0
        self.last_outputs: EcuOutputs | None = None

    @property
    def finished(self) -> bool:
        return False

    @property
    def in_limp_home(self) -> bool:
        return self.task.in_limp_home

    def start(self) -> list[can.Message]:
        return []

    def on_frame(self, frame: can.Message) -> bool:
        return self.com.receive(frame, self.step_index) == "TB_Sensors"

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
        return frames

    def statistics(self) -> dict[str, object]:
        return self.com.com.statistics()

    def skip(self, periods: int) -> None:
        """Control periods that passed without a step (the ECU's time goes on)."""
        self.step_index += periods

    def deadline_missed(self, periods: int) -> None:
        """The scheduler's count of missed deadlines, which ``ECU_Status.DeadlineMisses`` reports:
        one count, so the status frame says what the ECU's statistics say."""
        self.deadline_misses += periods
