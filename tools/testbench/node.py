"""The test bench node: sends the scenario's setpoints, diagnostic and fault frames; records the bus.

In lockstep it steps on each ``TB_Truth`` frame (one per plant period) and sends the setpoint on
the setpoint's DBC cycle, which is exactly when the ECU waits for it. In real time it steps on its
own clock. It is finished when the scenario's steps are done and, in lockstep, the ECU's frames of
the last step have been recorded (``finished``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import can
from etv_hil.dbc import choice_names, steps_per_transmission
from etv_hil.dbc.com import Com
from etv_hil.plant_emulator.faults import ScheduledFault
from etv_hil.tools.testbench.diagnostics import DtcReader
from etv_hil.tools.testbench.recorder import BASE_MESSAGE, Recorder
from etv_hil.tools.testbench.scenario import ScheduledDiagnostic

NODE_NAME = "TestBench"


class TestBench:
    __test__ = False  # not a pytest test class

    def __init__(
        self,
        reference: Callable[[float], float],
        period_s: float,
        total_steps: int,
        blf_path: Path | None = None,
        lockstep: bool = True,
        com: Com | None = None,
        target_limits_rad: tuple[float, float] | None = None,
        open_ended: bool = False,
        fault_frames: Sequence[ScheduledFault] = (),
        base_message: str = BASE_MESSAGE,
        diagnostics: Sequence[ScheduledDiagnostic] = (),
        dtc_read_steps: Sequence[int] = (),
    ) -> None:
        """``target_limits_rad``: the ECU's target clamp, for the table's ``requested_rad``
        (``tools.testbench.recorder``). ``open_ended``: ``total_steps`` moves as a test advances
        the loop (``tools.testing``), so every step is recorded, whatever it is now.
        ``fault_frames``: scheduled faults the bench applies by ``Bench_FaultInject`` frames at
        their start and end (when the plant is not the emulator run with the scenario, or is
        not this bench's). ``base_message``: the plant's frame the table's rows follow
        (``TB_Sensors`` for a real rig, which sends no ``TB_Truth``). ``diagnostics``: requests to
        the ECU, each sent ahead of the first setpoint at or after its time (where a lockstep loop
        across processes sends every frame of the bench's own, ``send_with_setpoint``).
        ``dtc_read_steps``: steps at which the bench reads the ECU's DTC memory over UDS
        (``tools.testbench.diagnostics``)."""
        self.com = com or Com(NODE_NAME, period_s)
        self.reference = reference
        self.period_s = period_s
        self.total_steps = total_steps
        self.lockstep = lockstep
        self.recorder = Recorder(
            self.com,
            blf_path,
            lockstep,
            None if open_ended else total_steps,
            reference,
            target_limits_rad,
            base_message,
        )
        self.base_message = base_message
        # (step, order, kind, active, value): sent at their step, or at the first step after it
        # that a real-time bench runs (a deadline miss skips steps, never a fault edge).
        edges = []
        for order, fault in enumerate(fault_frames):
            edges.append((round(fault.start_s / period_s), order, fault.kind, True, fault.value))
            if math.isfinite(fault.end_s):
                edges.append((round(fault.end_s / period_s), order, fault.kind, False, 0.0))
        self._fault_edges = sorted(edges)
        self._diagnostics = sorted((round(d.time_s / period_s), d.service) for d in diagnostics)
        self._with_setpoint: list[Callable[[], can.Message]] = []
        self.on_signals: Callable[[str, int, dict[str, float]], None] | None = None
        """Called with each received message's name, step and signals (a test's view of the loop)."""
        self.on_frame_received: Callable[[can.Message], None] | None = None
        """Called with every frame the bench receives but its own (a diagnostic tester's transport)."""
        self._next_step: list[can.Message] = []
        self.dtc_reader = DtcReader(dtc_read_steps) if dtc_read_steps else None
        self.step_index = 0
        setpoint = self.com.database.get_message_by_name("Bench_Setpoint")
        self._setpoint_every = steps_per_transmission(setpoint, period_s)
        self._target_limits = (
            setpoint.get_signal_by_name("TargetAngle").minimum,
            setpoint.get_signal_by_name("TargetAngle").maximum,
        )

    @property
    def finished(self) -> bool:
        """Real time: the scenario's steps are done. Lockstep: and the ECU has begun the step after
        the last, so every frame of the last step is in (``Recorder.complete_steps``): the run
        stops on simulated time, the same step in every run."""
        if not self.lockstep:
            return self.step_index >= self.total_steps
        return self.step_index > self.total_steps and self.recorder.complete_steps() >= self.total_steps

    def start(self) -> list[can.Message]:
        return []

    def on_frame(self, frame: can.Message) -> bool:
        if self.com.is_own(frame):
            return False  # an interface's echo of a frame the bench sent, and logged, itself
        if self.on_frame_received is not None:
            self.on_frame_received(frame)
        if self.dtc_reader is not None:
            self.dtc_reader.receive(frame)
        name = self.com.receive(frame, self.step_index)
        step = None
        if name is not None:
            signals = self.com.rx[name].signals
            assert signals is not None
            step = self.recorder.add(name, frame.timestamp, signals)
            if self.on_signals is not None:
                self.on_signals(name, step, signals)
        self.recorder.log_frame(frame, step)
        return name == self.base_message

    def ready(self) -> bool:
        # Lockstep runs one step more than the scenario's (sending the setpoint the ECU may wait
        # for), so that the ECU reaches the step after the last; that step is not recorded.
        last = self.total_steps + 1 if self.lockstep else self.total_steps
        return self.step_index < last and self.com.is_fresh(self.base_message)

    def step(self) -> list[can.Message]:
        self.com.take_fresh(self.base_message)
        frames = self._next_step
        self._next_step = []
        for frame in frames:
            frame.timestamp = time.time()
            self.recorder.log_frame(frame, self.step_index, sent=True)
        if self.com.scheduled("Bench_Setpoint", self.step_index):
            frames.extend(make() for make in self._with_setpoint)
            self._with_setpoint.clear()
            while self._diagnostics and self._diagnostics[0][0] <= self.step_index:
                frames.append(self.diagnostic_request(self._diagnostics.pop(0)[1]))
            low, high = self._target_limits
            target = min(max(self.reference(self.step_index * self.period_s), low), high)
            frames.append(self._sent("Bench_Setpoint", {"TargetAngle": target}))
        while self._fault_edges and self._fault_edges[0][0] <= self.step_index:
            _, _, kind, active, value = self._fault_edges.pop(0)
            frames.append(self.fault_injection(kind, active, value))
        if self.dtc_reader is not None:
            for frame in self.dtc_reader.step(self.step_index):
                frame.timestamp = time.time()
                self.recorder.log_frame(frame, self.step_index, sent=True)
                frames.append(frame)
        self.step_index += 1
        return frames

    def skip(self, periods: int) -> None:
        self.step_index += periods

    def send_with_setpoint(self, make: Callable[[], can.Message]) -> None:
        """Send the frame ``make`` builds at the next setpoint cycle, ahead of the setpoint: the one
        point of a lockstep loop across processes where the plant and the ECU both wait for the
        bench, so the plant applies it at the same step in every run (``tools.testing``)."""
        self._with_setpoint.append(make)

    def send_next_step(self, frame: can.Message) -> None:
        """Send a frame as it is with the bench's next step (a tester's ISO-TP frames: no E2E, and
        they do not wait for a setpoint cycle)."""
        self._next_step.append(frame)

    @property
    def sending(self) -> bool:
        """Frames wait for the next setpoint cycle (``send_with_setpoint``)."""
        return bool(self._with_setpoint)

    def _sent(self, name: str, signals: dict[str, float]) -> can.Message:
        frame = self.com.encode(name, signals)
        frame.timestamp = time.time()
        step = self.recorder.add(name, frame.timestamp, signals, self.step_index)
        self.recorder.log_frame(frame, step, sent=True)
        return frame

    def fault_injection(self, kind: str, active: bool, value: float = 0.0) -> can.Message:
        """A ``Bench_FaultInject`` frame; ``kind`` is a DBC FaultKind name (``Clear`` removes all)."""
        kinds = choice_names(self.com.database, "Bench_FaultInject", "FaultKind")
        return self._sent(
            "Bench_FaultInject", {"FaultKind": kinds[kind], "FaultActive": int(active), "FaultValue": value}
        )

    def clear_faults_request(self) -> can.Message:
        return self.diagnostic_request("ClearLatchedFaults")

    def diagnostic_request(self, service: str) -> can.Message:
        """A ``Bench_DiagRequest`` frame; ``service`` is a DBC DiagService name."""
        services = choice_names(self.com.database, "Bench_DiagRequest", "DiagService")
        return self._sent("Bench_DiagRequest", {"DiagService": services[service]})
