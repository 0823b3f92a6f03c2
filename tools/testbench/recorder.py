"""The test bench's recorder: every frame to a BLF log, every valid signal to a per-step table.

The BLF file (``can.blf``) holds the raw bus as seen by the bench plus the frames the bench sent,
readable by python-can and decodable with the DBC by cantools. The table puts the signals of all
messages on one time base, one row per control step:

* lockstep: a node sends a step's frames in ID order, starting with its every-period message of the
  lowest ID (``dbc.leading_message``: ``ECU_Command``, ``TB_Sensors``), so a frame belongs to the
  step of the latest leading frame of its sender; the bench's own frames to the step that sent them.
  This holds for frames sent on change as for cyclic ones, over any transport that keeps each
  sender's order;
* real time: a frame belongs to the last ground-truth step received before it.

Slower messages are held until their next frame, as a measurement tool would show them.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import can
import numpy as np
from etv_hil.dbc import leading_message, position_sensor_characteristics
from etv_hil.dbc.com import Com

BASE_MESSAGE = "TB_Truth"
COMMAND_MESSAGE = "ECU_Command"

COLUMNS: dict[str, tuple[str, str]] = {
    # column: (message, signal)
    "reference_rad": ("Bench_Setpoint", "TargetAngle"),
    "target_rad": ("ECU_Estimates", "TargetAngle"),
    "true_angle_rad": ("TB_Truth", "TrueAngle"),
    "true_speed_rad_s": ("TB_Truth", "TrueSpeed"),
    "true_current_a": ("TB_Truth", "TrueCurrent"),
    "applied_fault_v": ("TB_Truth", "AppliedFaultVoltage"),
    "tps1_counts": ("TB_Sensors", "TPS1_Raw"),
    "tps2_counts": ("TB_Sensors", "TPS2_Raw"),
    "measured_current_a": ("TB_Sensors", "MotorCurrent"),
    "supply_voltage_v": ("TB_Sensors", "SupplyVoltage"),
    "duty_pct": ("ECU_Command", "DutyCycle"),
    "bridge_enabled": ("ECU_Command", "HBridgeEnable"),
    "est_angle_rad": ("ECU_Estimates", "EstAngle"),
    "est_speed_rad_s": ("ECU_Estimates", "EstSpeed"),
    "est_fault_v": ("ECU_Estimates", "EstFault"),
    "mode": ("ECU_Status", "OperatingMode"),
    "est_additive_fault_v": ("ECU_FaultEstimates", "EstAdditiveFault"),
    "est_effectiveness": ("ECU_FaultEstimates", "EstEffectiveness"),
    "est_disturbance_v": ("ECU_FaultEstimates", "EstDisturbance"),
    "fault_residual_v": ("ECU_FaultEstimates", "FaultResidual"),
    "fault_kind": ("ECU_Status", "ActuatorFaultKind"),
    "effectiveness_loss": ("TB_FaultTruth", "EffectivenessLoss"),
    "fault_voltage_active": ("TB_Truth", "FaultActuatorVoltage"),
    "fault_effectiveness_active": ("TB_Truth", "FaultActuatorEffectiveness"),
    "fault_stuck_active": ("TB_Truth", "FaultStuckPlate"),
    "fault_sensor_active": ("TB_Truth", "FaultSensor"),
}


SENDER_ORDER = ("ThrottleBody", "TestBench", "ECU")
"""Within one lockstep step the nodes send in this order (the plant samples, the bench sets the
target, the ECU answers both): the order of the simulated-time log."""
FRAME_SPACING_S = 1e-6
"""Simulated-time log: the frames of one step lie this far apart from the step's start, in order."""


class Recorder:
    """The bench's recorder (see the module docstring).

    ``simulated_time`` (lockstep): ``can.blf`` is stamped with simulated time, the frames of step
    ``k`` from ``k * period`` in the nodes' causal order (``SENDER_ORDER``, then each node's own),
    so that two runs of a scenario write the same file byte for byte, and a replay with
    ``python -m can.player`` keeps the run's timing. In real time the stamps are the wall clock's.
    Only the steps a lockstep run completed go to the log (``complete_steps``), at most ``max_steps``.
    """

    def __init__(
        self,
        com: Com,
        blf_path: Path | None = None,
        simulated_time: bool = False,
        max_steps: int | None = None,
    ) -> None:
        self.com = com
        self._writer = can.BLFWriter(str(blf_path)) if blf_path is not None else None
        self.simulated_time = simulated_time
        self.max_steps = max_steps
        self._pending: dict[int, list[tuple[int, int, can.Message]]] = defaultdict(list)
        self._arrivals = 0
        self._last_step = 0
        self.timestamps: dict[str, list[float]] = defaultdict(list)
        self.values: dict[str, list[dict[str, float]]] = defaultdict(list)
        self.steps: dict[str, list[int]] = defaultdict(list)
        """The lockstep step of every recorded frame."""
        database = com.database
        self._sender = {m.name: (m.senders or [""])[0] for m in database.messages}
        self._sender_of_id = {m.frame_id: (m.senders or [""])[0] for m in database.messages}
        self._leading = {
            node.name: leading_message(database, node.name, com.period_s) for node in database.nodes
        }
        self._leading_seen: dict[str, int] = defaultdict(int)
        self.references: dict[int, float] = {}
        """The bench's reference at each of its steps, exact (the setpoint frames hold it 10 ms)."""

    def log_frame(self, frame: can.Message, step: int | None = None, sent: bool = False) -> None:
        """Log a frame the bench saw (or ``sent``) to ``can.blf``; ``step`` is its lockstep step (as
        ``add`` returned it), else the latest step known (a frame the bench could not decode)."""
        if self._writer is None:
            return
        # BLF numbers channels; a backend's channel name (a hub URL, a virtual channel) is no number.
        frame.channel = None
        frame.is_rx = not sent
        if not self.simulated_time:
            self._writer.on_message_received(frame)
            return
        step = self._last_step if step is None else step
        self._last_step = max(self._last_step, step)
        try:
            sender = SENDER_ORDER.index(self._sender_of_id.get(frame.arbitration_id, ""))
        except ValueError:
            sender = len(SENDER_ORDER)
        self._arrivals += 1
        self._pending[step].append((sender, self._arrivals, frame))
        # A frame of step k + 2 is sent only after every frame of step k is in (lockstep causality).
        for done in sorted(k for k in self._pending if k <= step - 2):
            self._write_step(done)

    def _write_step(self, step: int) -> None:
        frames = sorted(self._pending.pop(step))
        if self.max_steps is not None and step >= self.max_steps:
            return
        assert self._writer is not None
        for index, (_, _, frame) in enumerate(frames):
            frame.timestamp = step * self.com.period_s + index * FRAME_SPACING_S
            self._writer.on_message_received(frame)

    def add(self, name: str, timestamp: float, signals: dict[str, float], step: int | None = None) -> int:
        """Record a message's signals; ``step`` for the bench's own frames, else counted from the
        sender's leading message. Returns the step."""
        if step is None:
            sender = self._sender.get(name, "")
            if self._leading.get(sender) == name:
                self._leading_seen[sender] += 1
            step = max(self._leading_seen[sender] - 1, 0)
        self.timestamps[name].append(timestamp)
        self.values[name].append(dict(signals))
        self.steps[name].append(step)
        return step

    def add_reference(self, step: int, reference_rad: float) -> None:
        self.references[step] = reference_rad

    def count(self, name: str) -> int:
        return len(self.values[name])

    def complete_steps(self, lockstep: bool) -> int:
        """Steps recorded in full: in lockstep a step is complete once the ECU has begun the next one
        (its frames of a step come in ID order, and some are sent only on change), so that an
        interrupted, failed or finished run ends on the same rule."""
        steps = self.count(BASE_MESSAGE)
        if lockstep:
            steps = min(steps, self.count(COMMAND_MESSAGE) - 1)
        if self.max_steps is not None:
            steps = min(steps, self.max_steps)
        return max(steps, 0)

    def close(self) -> None:
        if self._writer is not None:
            if self.simulated_time:
                complete = self.complete_steps(lockstep=True)
                for step in sorted(self._pending):
                    if step < complete:
                        self._write_step(step)
                self._pending.clear()
            self._writer.stop()
            self._writer = None

    def _frame_steps(self, name: str, lockstep: bool, base_times: np.ndarray) -> np.ndarray:
        if lockstep:
            return np.asarray(self.steps[name], dtype=int)
        return np.searchsorted(base_times, np.asarray(self.timestamps[name]), side="right") - 1

    def table(
        self,
        lockstep: bool,
        max_steps: int | None = None,
        target_limits_rad: tuple[float, float] | None = None,
    ) -> dict[str, np.ndarray]:
        """The recorded signals on the ground-truth time base; NaN before a message's first frame.

        ``requested_rad`` is the bench's reference at each step, limited to ``target_limits_rad``
        (the ECU's target clamp, where the run knows its calibration): what the plate should follow,
        the metrics' target. Without limits it is the target the ECU reports."""
        steps = self.complete_steps(lockstep)
        if max_steps is not None:
            steps = min(steps, max_steps)
        base_times = np.asarray(self.timestamps[BASE_MESSAGE][:steps])
        step_numbers = np.arange(steps)
        table: dict[str, np.ndarray] = {"time_s": step_numbers * self.com.period_s}
        for column, (message, signal) in COLUMNS.items():
            frame_steps = self._frame_steps(message, lockstep, base_times)
            samples = np.array([values[signal] for values in self.values[message]], dtype=float)
            index = np.searchsorted(frame_steps, step_numbers, side="right") - 1
            column_values = np.full(steps, np.nan)
            valid = index >= 0
            if samples.size:
                column_values[valid] = samples[index[valid]]
            table[column] = column_values
        tps1, tps2 = position_sensor_characteristics(self.com.database)
        table["tps1_angle_rad"] = tps1.angle_from_counts(table["tps1_counts"])
        table["tps2_angle_rad"] = tps2.angle_from_counts(table["tps2_counts"])
        # What the FFTC's EstFault estimates: the terminal voltage error now, additive plus the loss
        # of effectiveness times the commanded voltage.
        loss = np.nan_to_num(table["effectiveness_loss"])
        commanded = np.where(
            table["bridge_enabled"] == 1, table["duty_pct"] / 100 * table["supply_voltage_v"], 0.0
        )
        table["equivalent_fault_v"] = table["applied_fault_v"] - loss * commanded
        fresh = np.zeros(steps)
        setpoint_steps = self._frame_steps("Bench_Setpoint", lockstep, base_times)
        fresh[setpoint_steps[(setpoint_steps >= 0) & (setpoint_steps < steps)]] = 1.0
        table["setpoint_fresh"] = fresh
        reference = np.array([self.references.get(int(k), np.nan) for k in step_numbers])
        if target_limits_rad is None or not np.isfinite(reference).any():
            table["requested_rad"] = table["target_rad"].copy()
        else:
            table["requested_rad"] = np.clip(reference, *target_limits_rad)
        return table


def write_csv(table: dict[str, np.ndarray], path: Path) -> None:
    columns = list(table)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in zip(*(table[c] for c in columns), strict=True):
            writer.writerow(["" if np.isnan(v) else f"{v:.6g}" for v in row])
