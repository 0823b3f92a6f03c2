"""The test bench's recorder: every frame to the CAN log, every valid signal to a per-step table.

The CAN log (``can.blf``, ``tools.testbench.can_log``) holds the raw bus as seen by the bench plus
the frames the bench sent. The table puts the signals of all messages on one time base, one row per
control step:

* lockstep: a node sends a step's frames starting with its every-period message of the lowest ID
  (``dbc.leading_message``: ``ECU_Command``, ``TB_Sensors``), so a frame belongs to the step of the
  latest leading frame of its sender; the bench's own frames to the step that sent them. This holds
  for frames sent on change as for cyclic ones, over any transport that keeps each sender's order.
  A step is complete once the ECU has begun the next one;
* real time: a frame belongs to the last ground-truth step received before it; a step is complete
  once the next ground-truth frame is in.

Slower messages are held until their next frame, as a measurement tool would show them.

The table streams: the frames' values wait with their steps, and once ``CHUNK_ROWS`` steps are
complete they become rows in one piece (numpy, not a Python loop a row) and go to the recorder's
``sinks`` (``SignalsCsv`` writes ``signals.csv``, ``tools.analysis.metrics``
accumulates the metrics) and only a bounded share is kept (``table``: every row of a run up to
``RETAINED_ROWS`` steps, else every n-th), so that a run of any length records in bounded memory.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
from etv_hil.dbc import leading_message, position_sensor_characteristics
from etv_hil.dbc.com import Com
from etv_hil.tools.testbench.can_log import CanLog

BASE_MESSAGE = "TB_Truth"
COMMAND_MESSAGE = "ECU_Command"
SETPOINT_MESSAGE = "Bench_Setpoint"
CHUNK_ROWS = 1000
RETAINED_ROWS = 60_000
"""Rows the recorder keeps for figures and callers: a minute at 1 ms; longer runs keep every n-th."""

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
    "limp_home_cause": ("ECU_Status", "LimpHomeCause"),
    "effectiveness_loss": ("TB_FaultTruth", "EffectivenessLoss"),
    "fault_voltage_active": ("TB_Truth", "FaultActuatorVoltage"),
    "fault_effectiveness_active": ("TB_Truth", "FaultActuatorEffectiveness"),
    "fault_stuck_active": ("TB_Truth", "FaultStuckPlate"),
    "fault_sensor_active": ("TB_Truth", "FaultSensor"),
}

DERIVED_COLUMNS = (
    "tps1_angle_rad",
    "tps2_angle_rad",
    "equivalent_fault_v",
    "setpoint_fresh",
    "requested_rad",
)
TABLE_COLUMNS = ("time_s", *COLUMNS, *DERIVED_COLUMNS)
"""The columns of the table and of ``signals.csv``, in order."""

LINE_END = "\r\n"
"""signals.csv's line end: the csv module's (RFC 4180), which writes its header."""

Chunk = dict[str, np.ndarray]
Sink = Callable[[Chunk], None]


class Recorder:
    """The bench's recorder (see the module docstring).

    ``lockstep`` places frames by their senders' steps and logs on simulated time
    (``tools.testbench.can_log``); ``max_steps`` rows at most; ``reference`` (the bench's reference,
    a function of time) limited to ``target_limits_rad`` (the ECU's target clamp, where the run
    knows its calibration) is the ``requested_rad`` column, what the plate should follow (without
    limits: the target the ECU reports). Rows follow ``base_message``: the plant emulator's ground
    truth, or ``TB_Sensors`` against a real rig (which sends no ``TB_Truth``)."""

    def __init__(
        self,
        com: Com,
        blf_path: Path | None = None,
        lockstep: bool = False,
        max_steps: int | None = None,
        reference: Callable[[float], float] | None = None,
        target_limits_rad: tuple[float, float] | None = None,
        base_message: str = BASE_MESSAGE,
    ) -> None:
        self.com = com
        self.base_message = base_message
        self.lockstep = lockstep
        self.max_steps = max_steps
        self.reference = reference
        self.target_limits_rad = target_limits_rad
        database = com.database
        self._log = (
            CanLog(blf_path, database, com.period_s, lockstep, max_steps) if blf_path is not None else None
        )
        self._sender = {m.name: (m.senders or [""])[0] for m in database.messages}
        self._leading = {
            node.name: leading_message(database, node.name, com.period_s) for node in database.nodes
        }
        self._leading_seen: dict[str, int] = defaultdict(int)
        self._counts: dict[str, int] = defaultdict(int)
        # Each message's signals of the table and their columns: a frame is reduced to those values
        # when it comes, and a row is the values held, updated only by the frames of its step.
        self._fields: dict[str, tuple[tuple[str, ...], tuple[int, ...]]] = {}
        for index, (message, signal) in enumerate(COLUMNS.values()):
            names, indices = self._fields.get(message, ((), ()))
            self._fields[message] = ((*names, signal), (*indices, index))
        # Each message's frames not yet in a row: their steps and values, in arrival order (a
        # sender's steps never go back). Rows are built from them a chunk at a time (``_build``).
        self._entries: dict[str, tuple[list[int], list[list[float]]]] = {m: ([], []) for m in self._fields}
        self._held = np.full(len(COLUMNS), math.nan)
        self._fresh_steps: list[int] = []
        """Steps of the setpoint frames that came in time (``setpoint_fresh``), not yet in a row."""
        self._complete_rows = 0
        """Steps complete so far: their rows are final, whether built yet or not (``_build``)."""
        self.rows_emitted = 0
        self.sinks: list[Sink] = []
        self.decimation = max(1, math.ceil(max_steps / RETAINED_ROWS)) if max_steps else 1
        """The recorder keeps every ``decimation``-th row (``table``)."""
        # The kept rows in one array allocated once at its final size, not joined again at every
        # chunk. (Suspected of the 1 h run's excess memory, it was not: that was the figures'
        # rendering, tools.analysis.figures.)
        capacity = math.ceil(max_steps / self.decimation) + 1 if max_steps else CHUNK_ROWS
        self._kept = np.empty((capacity, len(TABLE_COLUMNS)))
        self._kept_rows = 0
        tps1, tps2 = position_sensor_characteristics(database)
        self._tps = (tps1, tps2)
        self._dropped_invalid = 0
        # The messages whose count moves the complete steps (``_complete``): rows are emitted on them.
        self._completing = frozenset({base_message, COMMAND_MESSAGE} if lockstep else {base_message})

    # --- frames -------------------------------------------------------------------------------

    def log_frame(self, frame: can.Message, step: int | None = None, sent: bool = False) -> None:
        """Log a frame the bench saw (or ``sent``) to ``can.blf``; ``step`` as ``add`` returned it,
        None for a frame the bench could not decode."""
        if self._log is not None:
            self._log.log(frame, step, sent)

    @property
    def frames_dropped_invalid(self) -> int:
        """Frames the CAN log refused (a non-finite or impossible timestamp)."""
        return self._dropped_invalid + (self._log.dropped_invalid if self._log is not None else 0)

    def add(self, name: str, timestamp: float, signals: dict[str, float], step: int | None = None) -> int:
        """Record a message's signals; ``step`` for the bench's own frames (lockstep), else counted
        from the sender's leading message (lockstep) or the ground-truth frames (real time).
        Returns the step (the table row) the frame belongs to."""
        self._counts[name] += 1
        if not self.lockstep:
            step = self._counts[self.base_message] - 1
        elif step is None:
            sender = self._sender.get(name, "")
            if self._leading.get(sender) == name:
                self._leading_seen[sender] += 1
            step = max(self._leading_seen[sender] - 1, 0)
        entries = self._entries.get(name)
        if entries is not None:
            # A frame of a step already complete (it came late) shows from the next row on; a late
            # setpoint is no fresh one.
            late = step < self._complete_rows
            entries[0].append(self._complete_rows if late else step)
            entries[1].append([signals[signal] for signal in self._fields[name][0]])
            if name == SETPOINT_MESSAGE and not late:
                self._fresh_steps.append(step)
        if name in self._completing:
            self._emit(self._complete(final=False))
        return step

    def count(self, name: str) -> int:
        return self._counts[name]

    def complete_steps(self) -> int:
        """Steps recorded in full (see the module docstring), at most ``max_steps``: a finished,
        interrupted or failed run ends on the same rule."""
        return self._complete(final=True)

    def _complete(self, final: bool) -> int:
        steps = self._counts[self.base_message]
        if self.lockstep:
            steps = min(steps, self._counts[COMMAND_MESSAGE] - 1)
        elif not final:
            steps -= 1  # the latest ground-truth step may still get frames
        if self.max_steps is not None:
            steps = min(steps, self.max_steps)
        return max(steps, 0)

    # --- rows ---------------------------------------------------------------------------------

    def _emit(self, complete: int) -> None:
        """The steps up to ``complete`` are complete: whole chunks of them go to the sinks now."""
        self._complete_rows = max(self._complete_rows, complete)
        while self._complete_rows - self.rows_emitted >= CHUNK_ROWS:
            self._build(self.rows_emitted + CHUNK_ROWS)

    def _flush(self) -> None:
        """The complete steps not yet in a chunk, as one (shorter) chunk."""
        if self._complete_rows > self.rows_emitted:
            self._build(self._complete_rows)

    def _build(self, end: int) -> None:
        """Rows ``rows_emitted`` to ``end`` to the sinks: each row holds every message's latest
        values at its step (an as-of join of the frames' steps on the rows' steps), the values
        held before these rows where a message has no frame yet."""
        first = self.rows_emitted
        steps = np.arange(first, end)
        values = np.tile(self._held, (end - first, 1))
        fresh = np.zeros(end - first)
        for message, (entry_steps, entry_values) in self._entries.items():
            taken = bisect.bisect_right(entry_steps, end - 1)
            if not taken:
                continue
            at = np.asarray(entry_steps[:taken])
            rows = np.asarray(entry_values[:taken], dtype=float)
            del entry_steps[:taken], entry_values[:taken]
            latest = np.searchsorted(at, steps, side="right") - 1
            seen = latest >= 0
            columns = list(self._fields[message][1])
            values[np.ix_(seen, columns)] = rows[latest[seen]]
            self._held[columns] = rows[-1]
        fresh_taken = bisect.bisect_right(self._fresh_steps, end - 1)
        fresh[np.isin(steps, self._fresh_steps[:fresh_taken])] = 1.0
        del self._fresh_steps[:fresh_taken]
        self.rows_emitted = end
        chunk: Chunk = {"time_s": steps * self.com.period_s}
        chunk.update({column: values[:, index] for index, column in enumerate(COLUMNS)})
        chunk.update(self._derived(chunk, steps, fresh))
        for sink in self.sinks:
            sink(chunk)
        kept = steps % self.decimation == 0
        block = np.column_stack([chunk[column][kept] for column in TABLE_COLUMNS])
        end_kept = self._kept_rows + len(block)
        if end_kept > len(self._kept):  # an open-ended recording (a test's loop) grows by doubling
            self._kept = np.concatenate(
                [self._kept, np.empty((max(end_kept, 2 * len(self._kept)), block.shape[1]))]
            )
        self._kept[self._kept_rows : end_kept] = block
        self._kept_rows = end_kept

    def _derived(self, chunk: Chunk, steps: np.ndarray, fresh: np.ndarray) -> Chunk:
        tps1, tps2 = self._tps
        derived: Chunk = {
            "tps1_angle_rad": tps1.angle_from_counts(chunk["tps1_counts"]),
            "tps2_angle_rad": tps2.angle_from_counts(chunk["tps2_counts"]),
        }
        # What the FFTC's EstFault estimates: the terminal voltage error now, additive plus the loss
        # of effectiveness times the commanded voltage.
        loss = np.nan_to_num(chunk["effectiveness_loss"])
        commanded = np.where(
            chunk["bridge_enabled"] == 1, chunk["duty_pct"] / 100 * chunk["supply_voltage_v"], 0.0
        )
        derived["equivalent_fault_v"] = chunk["applied_fault_v"] - loss * commanded
        derived["setpoint_fresh"] = fresh
        if self.reference is None or self.target_limits_rad is None:
            derived["requested_rad"] = chunk["target_rad"].copy()
        else:
            reference = np.array([self.reference(step * self.com.period_s) for step in steps])
            derived["requested_rad"] = np.clip(reference, *self.target_limits_rad)
        return derived

    def close(self) -> None:
        """Emit the last complete rows to the sinks and close the CAN log."""
        complete = self._complete(final=True)
        self._emit(complete)
        self._flush()
        if self._log is not None:
            self._log.close(complete)
            self._dropped_invalid += self._log.dropped_invalid
            self._log = None

    def table(self) -> Chunk:
        """The rows kept (every ``decimation``-th), after ``close``'s flush of the last ones."""
        self._emit(self._complete(final=True))
        self._flush()
        kept = self._kept[: self._kept_rows]
        return {column: kept[:, index].copy() for index, column in enumerate(TABLE_COLUMNS)}


class SignalsCsv:
    """A sink that writes the rows to ``signals.csv`` as they come (6 significant digits, an empty
    field for a missing value), a chunk at a time: the rows of a chunk are formatted by one format
    string each and written in one piece."""

    def __init__(self, path: Path, columns: tuple[str, ...] = TABLE_COLUMNS) -> None:
        self._handle = path.open("w", newline="")
        self._columns = columns
        csv.writer(self._handle).writerow(columns)
        self._row_format = ",".join(["%.6g"] * len(columns)) + LINE_END

    def __call__(self, chunk: Chunk) -> None:
        rows = np.column_stack([np.asarray(chunk[c], dtype=float) for c in self._columns]).tolist()
        text = "".join([self._row_format % tuple(row) for row in rows])
        # "%.6g" writes a missing value (NaN, whatever its sign) as "nan" and no number as
        # anything containing it: the field is emptied.
        self._handle.write(text.replace("nan", ""))

    def close(self) -> None:
        self._handle.close()


def write_csv(table: Chunk, path: Path) -> None:
    """A whole table to a CSV file, as ``SignalsCsv`` writes a run's."""
    sink = SignalsCsv(path, tuple(table))
    try:
        sink(table)
    finally:
        sink.close()
