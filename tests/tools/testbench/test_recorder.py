"""The recorder's rows against their definition: each column holds its message's latest values at
the row's step (held before the message's first frame), whatever the chunks."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from etv_hil.dbc.com import Com
from etv_hil.tools.testbench import recorder as recorder_module
from etv_hil.tools.testbench.recorder import COLUMNS, SETPOINT_MESSAGE, Recorder

SENDERS = (
    # in causal order: each sender's messages of every step first (its leading one, by which the
    # recorder places its frames, and the ground truth, which the rows follow), then the others
    ("ThrottleBody", ("TB_Sensors", "TB_Truth"), ("TB_FaultTruth",)),
    ("TestBench", (), ("Bench_Setpoint",)),
    ("ECU", ("ECU_Command",), ("ECU_Status", "ECU_Estimates", "ECU_FaultEstimates")),
)


def _signals(com: Com, name: str, rng: random.Random) -> dict[str, float]:
    return {s.name: rng.uniform(-1, 1) for s in com.database.get_message_by_name(name).signals}


def _expected(frames: list[tuple[str, int, dict[str, float]]], rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The definition, one row at a time: values held from the latest frame placed at or before the
    step (the step ``add`` returned); ``setpoint_fresh`` where a setpoint frame is of that step."""
    table = np.full((rows, len(COLUMNS)), math.nan)
    fresh = np.zeros(rows)
    for row in range(rows):
        for index, (message, signal) in enumerate(COLUMNS.values()):
            latest = [s for n, st, s in frames if n == message and st <= row]
            if latest:
                table[row, index] = latest[-1][signal]
        fresh[row] = float(any(n == SETPOINT_MESSAGE and st == row for n, st, _ in frames))
    return table, fresh


def _table(recorder: Recorder) -> np.ndarray:
    table = recorder.table()
    return np.column_stack([table[column] for column in COLUMNS])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_rows_hold_each_messages_latest_values_across_chunks(monkeypatch, seed):
    """Frames skipped, repeated (the latest counts) and of slow messages; chunks of 7 rows, one cut
    short by a look at the table mid-run."""
    monkeypatch.setattr(recorder_module, "CHUNK_ROWS", 7)
    rng = random.Random(seed)
    com = Com("TestBench", 0.001)
    steps = 40
    recorder = Recorder(com, lockstep=True, max_steps=steps)
    frames: list[tuple[str, int, dict[str, float]]] = []
    for step in range(steps + 1):
        for sender, every_step, others in SENDERS:
            sends = [*every_step, *(name for name in others for _ in range(rng.choice([0, 0, 1, 2])))]
            for name in sends:
                signals = _signals(com, name, rng)
                placed = recorder.add(name, 0.0, signals, step if sender == "TestBench" else None)
                assert placed == step
                frames.append((name, placed, signals))
        if step == 25:
            recorder.table()
    recorder.close()
    expected, fresh = _expected(frames, steps)
    np.testing.assert_array_equal(_table(recorder), expected)
    np.testing.assert_array_equal(recorder.table()["setpoint_fresh"], fresh)
    assert recorder.rows_emitted == steps


def test_a_frame_of_a_step_already_complete_shows_from_the_next_row(monkeypatch):
    """A bench frame placed at a step the ECU has moved past: its row is final, so the value shows
    from the next row on, and a late setpoint is not a fresh one."""
    com = Com("TestBench", 0.001)
    recorder = Recorder(com, lockstep=True, max_steps=4)
    rng = random.Random(0)
    for _ in range(3):  # steps 0 and 1 complete
        recorder.add("TB_Sensors", 0.0, _signals(com, "TB_Sensors", rng))
        recorder.add("TB_Truth", 0.0, _signals(com, "TB_Truth", rng))
        recorder.add("ECU_Command", 0.0, _signals(com, "ECU_Command", rng))
    recorder.add(SETPOINT_MESSAGE, 0.0, {"TargetAngle": 0.5, "AliveCounter": 0, "CRC": 0}, step=0)
    for _ in range(2):
        recorder.add("TB_Sensors", 0.0, _signals(com, "TB_Sensors", rng))
        recorder.add("TB_Truth", 0.0, _signals(com, "TB_Truth", rng))
        recorder.add("ECU_Command", 0.0, _signals(com, "ECU_Command", rng))
    recorder.close()
    table = recorder.table()
    np.testing.assert_array_equal(table["reference_rad"], [math.nan, math.nan, 0.5, 0.5])
    np.testing.assert_array_equal(table["setpoint_fresh"], [0.0, 0.0, 0.0, 0.0])
