"""The test bench's recorder: every frame to a BLF log, every valid signal to a per-step table.

The BLF file (``can.blf``) holds the raw bus as seen by the bench plus the frames the bench sent,
readable by python-can and decodable with the DBC by cantools. The table puts the signals of all
messages on one time base, one row per control step:

* lockstep: frame ``j`` of a message sent every ``n`` steps belongs to step ``j * n`` (each node
  sends exactly one frame per cycle, so counting is exact);
* real time: a frame belongs to the last ground-truth step received before it.

Slower messages are held until their next frame, as a measurement tool would show them.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import can
import numpy as np
from etv_hil.dbc import position_sensor_characteristics, steps_per_transmission
from etv_hil.dbc.com import Com

BASE_MESSAGE = "TB_Truth"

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
}


class Recorder:
    def __init__(self, com: Com, blf_path: Path | None = None) -> None:
        self.com = com
        self._writer = can.BLFWriter(str(blf_path)) if blf_path is not None else None
        self.timestamps: dict[str, list[float]] = defaultdict(list)
        self.values: dict[str, list[dict[str, float]]] = defaultdict(list)

    def log_frame(self, frame: can.Message) -> None:
        if self._writer is not None:
            # BLF numbers channels; a backend's channel name (a hub URL, a virtual channel) is no number.
            frame.channel = None
            self._writer.on_message_received(frame)

    def add(self, name: str, timestamp: float, signals: dict[str, float]) -> None:
        self.timestamps[name].append(timestamp)
        self.values[name].append(dict(signals))

    def count(self, name: str) -> int:
        return len(self.values[name])

    def close(self) -> None:
        if self._writer is not None:
            self._writer.stop()
            self._writer = None

    def _frame_steps(self, name: str, lockstep: bool, base_times: np.ndarray) -> np.ndarray:
        if lockstep:
            every = steps_per_transmission(self.com.database.get_message_by_name(name), self.com.period_s)
            return np.arange(self.count(name)) * max(every, 1)
        return np.searchsorted(base_times, np.asarray(self.timestamps[name]), side="right") - 1

    def table(self, lockstep: bool, max_steps: int | None = None) -> dict[str, np.ndarray]:
        """The recorded signals on the ground-truth time base; NaN before a message's first frame."""
        steps = self.count(BASE_MESSAGE) if max_steps is None else min(max_steps, self.count(BASE_MESSAGE))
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
        return table


def write_csv(table: dict[str, np.ndarray], path: Path) -> None:
    columns = list(table)
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in zip(*(table[c] for c in columns), strict=True):
            writer.writerow(["" if np.isnan(v) else f"{v:.6g}" for v in row])
