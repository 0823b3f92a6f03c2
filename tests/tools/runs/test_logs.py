"""Logs a CAN engineer can trust: MF4 with the DBC attached, a BLF that replays into the ECU."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys

import can
import numpy as np
import pytest
from etv_hil.dbc import DBC_PATH, load_database
from etv_hil.tools.cli import main

from tests.conftest import STEP_SCENARIO, etv_hil_process

SCENARIO = STEP_SCENARIO.format(duration=0.3, final=0.8)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    (folder / "step.toml").write_text(SCENARIO)
    assert (
        main(["run", str(folder / "step.toml"), "--in-process", "--log", "mf4", "--out", str(folder / "run")])
        == 0
    )
    return folder / "run"


@pytest.mark.slow
def test_the_mf4_log_decodes_with_its_attached_dbc_on_simulated_time(recorded):
    asammdf = pytest.importorskip("asammdf")
    mdf = asammdf.MDF(str(recorded / "can.mf4"))
    assert [attachment.file_name for attachment in mdf.attachments] == ["etv.dbc"]
    decoded = mdf.extract_bus_logging({"CAN": [(str(DBC_PATH), 0)]})
    duty = decoded.get("CAN0.ECU_Command.DutyCycle")
    assert len(duty.samples) == 300
    assert duty.timestamps[0] < 1e-4 and np.median(np.diff(duty.timestamps)) == pytest.approx(0.001)
    with (recorded / "signals.csv").open() as handle:
        recorded_duty = [float(row["duty_pct"]) for row in csv.DictReader(handle)]
    assert np.allclose(duty.samples, recorded_duty, atol=0.01)


@pytest.mark.slow
def test_a_replay_of_the_blf_inputs_into_the_ecu_reproduces_its_commands(recorded, tmp_path):
    """``python -m can.player`` of the run's inputs (plant and bench frames) into ``etv-hil ecu`` in
    lockstep: the ECU answers with the commands it sent in the run."""
    database = load_database()
    ecu_ids = {m.frame_id for m in database.messages if "ECU" in m.senders}
    command_id = database.get_message_by_name("ECU_Command").frame_id
    with can.BLFReader(str(recorded / "can.blf")) as log:
        frames = list(log)
    inputs = tmp_path / "inputs.blf"
    with can.BLFWriter(str(inputs)) as writer:
        for frame in frames:
            if frame.arbitration_id not in ecu_ids:
                writer.on_message_received(frame)
    expected = [bytes(f.data) for f in frames if f.arbitration_id == command_id]

    hub = etv_hil_process("hub", "--port", "0")
    ecu = None
    try:
        channel = json.loads(hub.stdout.readline())["channel"]
        listener = can.Bus(interface="etvhub", channel=channel)
        ecu = etv_hil_process(
            "ecu", "--controller", "pid", "--mode", "lockstep", "--interface", "etvhub", "--channel", channel
        )
        assert '"ready"' in ecu.stdout.readline()
        player = [sys.executable, "-m", "can.player", "-i", "etvhub", "-c", channel, str(inputs)]
        subprocess.run(player, check=True, capture_output=True, timeout=120)
        commands = []
        # Until every command is in (a condition), not until a silence: on a loaded machine the ECU
        # may pause longer than any fixed quiet time.
        while len(commands) < len(expected) and (frame := listener.recv(timeout=60.0)) is not None:
            if frame.arbitration_id == command_id:
                commands.append(bytes(frame.data))
        listener.shutdown()
    finally:
        for process in (ecu, hub):
            if process is not None:
                process.terminate()
                process.wait(timeout=10)
    assert commands[: len(expected)] == expected


def test_a_real_time_log_drops_frames_it_cannot_stamp_and_counts_them(tmp_path):
    """In real time a frame keeps its sender's stamp: a NaN or an infinity from any client on the
    bus is not logged (the BLF writer raised on it and the run lost everything), and is counted."""
    from etv_hil.tools.testbench.can_log import CanLog

    log = CanLog(tmp_path / "can.blf", load_database(), 0.001, simulated_time=False, max_steps=None)
    for timestamp in (1.7e9, float("nan"), float("inf"), -1.0, 1e300, 1.7e9 + 0.001):
        log.log(can.Message(timestamp=timestamp, arbitration_id=0x100, data=bytes(8)), None, sent=False)
    log.close(0)
    assert log.dropped_invalid == 4
    with can.BLFReader(str(tmp_path / "can.blf")) as reader:
        assert [round(frame.timestamp, 3) for frame in reader] == [1.7e9, 1.7e9 + 0.001]


def test_logs_by_extension_hold_the_frames_of_the_blf_on_canoes_first_channel(tmp_path):
    (tmp_path / "step.toml").write_text(SCENARIO)
    folder = tmp_path / "run"
    logs = ["--log", "asc", "--log", "trace.trc", "--log", str(tmp_path / "candump.log"), "--log", "x.csv"]
    assert main(["run", str(tmp_path / "step.toml"), "--in-process", *logs, "--out", str(folder)]) == 0
    with can.BLFReader(str(folder / "can.blf")) as log:
        frames = [(f.arbitration_id, bytes(f.data)) for f in log]
    for path in (folder / "can.asc", folder / "trace.trc", tmp_path / "candump.log"):
        with can.LogReader(str(path)) as log:
            assert [(f.arbitration_id, bytes(f.data)) for f in log] == frames, path
    assert len((folder / "x.csv").read_text().splitlines()) == 1 + len(frames)
    # Vector's and PEAK's formats number channels from 1, as CANoe and PCAN-View do.
    first = next(line for line in (folder / "can.asc").read_text().splitlines() if " Rx " in line)
    assert first.split()[1] == "1"


@pytest.mark.slow
def test_the_mf4_decodes_from_the_file_alone(recorded, tmp_path):
    asammdf = pytest.importorskip("asammdf")
    from etv_hil.tools.testbench.can_log import mf4_database

    alone = tmp_path / "copied.mf4"  # no DBC beside it
    alone.write_bytes((recorded / "can.mf4").read_bytes())
    mdf = asammdf.MDF(str(alone))
    decoded = mdf.extract_bus_logging({"CAN": [(mf4_database(mdf), 0)]})
    assert len(decoded.get("CAN0.ECU_Command.DutyCycle").samples) == 300


@pytest.mark.slow
def test_replay_plays_a_runs_inputs_into_its_own_ecu_and_every_command_matches(recorded, capsys):
    assert main(["replay", str(recorded)]) == 0
    out = capsys.readouterr().out
    assert "controller pid, arith fixed" in out and "300 of 300 commands match the run's (0 differ)" in out


@pytest.mark.slow
def test_replay_reports_the_commands_that_differ(recorded, tmp_path, capsys):
    """A run folder whose ECU is said to be the FFTC: the PID's commands are not the FFTC's."""
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "can.blf").write_bytes((recorded / "can.blf").read_bytes())
    metrics = json.loads((recorded / "metrics.json").read_text()) | {"controller": "fftc"}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    assert main(["replay", str(folder), "--show", "2"]) == 1
    out = capsys.readouterr().out
    assert re.search(r"(\d+) of 300 commands match the run's \((\d+) differ\)", out)
    assert len(re.findall(r"  command \d+: the run's", out)) == 2


@pytest.mark.slow
def test_replay_onto_a_bus_drives_the_ecu_there_step_by_step(recorded):
    metrics = json.loads((recorded / "metrics.json").read_text())
    hub = etv_hil_process("hub", "--port", "0")
    ecu = None
    try:
        channel = json.loads(hub.stdout.readline())["channel"]
        ecu = etv_hil_process(
            "ecu", "--controller", metrics["controller"], "--mode", "lockstep", "--calibration",
            metrics["ecu"]["calibration"], "--channel", channel,
        )  # fmt: skip
        assert '"ready"' in ecu.stdout.readline()
        done = subprocess.run(
            [sys.executable, "-m", "etv_hil.tools", "replay", str(recorded), "--channel", channel],
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        for process in (ecu, hub):
            if process is not None:
                process.terminate()
                process.wait(timeout=10)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "300 of 300 commands match" in done.stdout


@pytest.mark.parametrize("simulated_time", [True, False])
def test_a_log_drops_frames_no_can_bus_carries_and_counts_them(tmp_path, simulated_time):
    """A client of an in-process bus can send what no bus carries: an ID beyond 11 or 29 bits, a
    DLC beyond a byte (python-can's BLF writer raised on it), 20 bytes in a classic frame (it cut
    them to 8). None is logged, each is counted, the good frames around them are all in the file."""
    from etv_hil.tools.testbench.can_log import CanLog

    log = CanLog(tmp_path / "can.blf", load_database(), 0.001, simulated_time, max_steps=None)
    good = [can.Message(arbitration_id=0x100, data=bytes(8)), can.Message(arbitration_id=0x7FF, data=b"\x01")]
    bad = [
        can.Message(arbitration_id=0x800, is_extended_id=False, data=bytes(8)),
        can.Message(arbitration_id=1 << 29, is_extended_id=True, data=bytes(8)),
        can.Message(arbitration_id=0x100, dlc=300, data=b"\x01"),
        can.Message(arbitration_id=0x100, data=bytes(20)),
        can.Message(arbitration_id=0x100, is_fd=True, data=bytes(80)),
    ]
    for step, frame in enumerate([good[0], *bad, good[1]]):
        frame.timestamp = 1.7e9 + step
        log.log(frame, step, sent=False)
    log.close(len(bad) + 2)
    assert log.dropped_invalid == len(bad)
    with can.BLFReader(str(tmp_path / "can.blf")) as reader:
        assert [(f.arbitration_id, bytes(f.data)) for f in reader] == [(0x100, bytes(8)), (0x7FF, b"\x01")]
