"""A signal stops a run on a full step: children stopped, the run folder written, exit 128 + signal."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import STEP_SCENARIO

LONG_STEP = STEP_SCENARIO.format(duration=60.0, final=0.8)


def _orchestrated_children(parent_pid: int) -> list[int]:
    """Processes started by ``parent_pid`` as orchestrated children (they carry its pid)."""
    marker = f"ETV_HIL_PARENT_PID={parent_pid}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker in (entry / "environ").read_bytes().split(b"\0"):
                found.append(int(entry.name))
        except OSError:
            continue
    return found


class Command:
    """``etv-hil ARGUMENTS`` in a fresh interpreter; its stderr read as it comes."""

    def __init__(self, *arguments: str) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "etv_hil.tools", *arguments],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(text in line for line in self.lines):
            assert self.process.poll() is None, "\n".join(self.lines)
            assert time.monotonic() < deadline, f"no {text!r} in {self.lines}"
            time.sleep(0.05)

    def finish(self, timeout_s: float = 60.0) -> int:
        status = self.process.wait(timeout=timeout_s)
        self._reader.join(timeout=5)
        return status


def _kill_and_list_survivors(command: Command, children: list[int]) -> list[int]:
    """SIGKILL the command; the children still there 15 s later (killed then, for the next test)."""
    command.process.kill()
    command.finish()
    deadline = time.monotonic() + 15
    while any(Path(f"/proc/{pid}").exists() for pid in children) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [pid for pid in children if Path(f"/proc/{pid}").exists()]
    for pid in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return left


def _assert_complete_interrupted_folder(folder: Path, signal_name: str) -> dict[str, object]:
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["interrupted"] == signal_name
    with (folder / "signals.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    # Up to the last full step: as many rows as steps recorded, each with the ECU's command.
    assert 0 < metrics["steps_recorded"] == len(rows) < 60_000
    assert all(row["duty_pct"] != "" for row in rows[1:])
    assert (folder / "can.blf").stat().st_size > 0 and (folder / "figures" / "tracking.png").exists()
    return metrics


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_stops_a_run_across_processes_writes_its_folder_and_leaves_no_process(tmp_path, signum):
    (tmp_path / "long.toml").write_text(LONG_STEP)
    command = Command("run", str(tmp_path / "long.toml"), "--out", str(tmp_path / "run"))
    command.wait_for("% of 60 s")
    children = _orchestrated_children(command.process.pid)
    assert len(children) == 3  # hub, ECU, plant
    command.process.send_signal(signum)
    assert command.finish() == 128 + signum
    name = signal.Signals(signum).name
    assert command.lines[-1].startswith(f"etv-hil: interrupted by {name}; the run up to ")
    metrics = _assert_complete_interrupted_folder(tmp_path / "run", name)
    assert metrics["exit_status"] == {"plant": 0, "ECU": 0, "hub": 0}
    assert _orchestrated_children(command.process.pid) == []


@pytest.mark.slow
def test_a_killed_orchestrator_takes_its_children_with_it(tmp_path):
    (tmp_path / "long.toml").write_text(LONG_STEP)
    command = Command("run", str(tmp_path / "long.toml"), "--out", str(tmp_path / "run"))
    command.wait_for("% of 60 s")
    children = _orchestrated_children(command.process.pid)
    assert len(children) == 3
    assert _kill_and_list_survivors(command, children) == []


@pytest.mark.slow
def test_a_signal_stops_an_in_process_run_on_a_full_step(tmp_path):
    (tmp_path / "long.toml").write_text(LONG_STEP)
    command = Command("run", str(tmp_path / "long.toml"), "--in-process", "--out", str(tmp_path / "run"))
    command.wait_for("% of 60 s")
    command.process.send_signal(signal.SIGTERM)
    assert command.finish() == 143
    _assert_complete_interrupted_folder(tmp_path / "run", "SIGTERM")


@pytest.mark.slow
def test_a_signal_ends_a_soak_with_its_report(tmp_path):
    report = tmp_path / "soak.json"
    command = Command("soak", "--frames", "100000000", "--flood-seconds", "0", "--json", str(report))
    command.wait_for("etv-hil soak: 100000000 hostile frames")  # handlers in, ECU stepping
    assert command.process.poll() is None
    command.process.send_signal(signal.SIGHUP)
    assert command.finish() == 129
    written = json.loads(report.read_text())
    assert written["interrupted"] == "SIGHUP" and written["ecu_steps"] > 0 and written["crashes"] == 0


@pytest.fixture
def hub_channel() -> Iterator[str]:
    hub = subprocess.Popen(
        [sys.executable, "-m", "etv_hil.tools", "hub", "--port", "0", "--announce"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        yield json.loads(hub.stdout.readline())["channel"]
    finally:
        hub.terminate()
        hub.wait(timeout=10)


@pytest.mark.slow
@pytest.mark.parametrize("node", ["hub", "ecu"])
def test_a_burst_of_signals_stops_a_node_and_never_hangs_it(node, request):
    """A signal handler that set a threading.Event deadlocked on the Event's own lock when the main
    thread held it (inside its wait, or a first signal's set): the hub hung in 8 of 10 bursts."""
    # The ECU alone on a hub of its own (python-can's virtual bus is refused across processes).
    arguments = (
        ("hub", "--port", "0")
        if node == "hub"
        else ("ecu", "--channel", request.getfixturevalue("hub_channel"))
    )
    for _ in range(3):
        process = subprocess.Popen(
            [sys.executable, "-m", "etv_hil.tools", *arguments, "--announce"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        try:
            assert '"ready"' in process.stdout.readline()
            for _ in range(200):
                with contextlib.suppress(ProcessLookupError):
                    process.send_signal(signal.SIGTERM)
            assert process.wait(timeout=10) in (0, -signal.SIGTERM)
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def _descendants_of(pid: int) -> list[int]:
    children = _children_of(pid)
    return children + [grandchild for child in children for grandchild in _descendants_of(child)]


def _children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                # the parent pid is the 4th field, after the parenthesised command name
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


@pytest.mark.slow
def test_a_killed_campaign_takes_its_pool_workers_with_it(tmp_path):
    """SIGKILL of `campaign` or `compare --workers 2` left 3 processes behind."""
    (tmp_path / "c.toml").write_text(
        'seed = 1\nruns = 2\n[scenario]\nduration_s = 60.0\n[scenario.reference]\nkind = "step"\n'
        'final_rad = 0.6\n[vary]\n"plant.initial_angle_rad" = { uniform = [0.2, 0.3] }\n'
    )
    command = Command("campaign", str(tmp_path / "c.toml"), "--workers", "2", "--out", str(tmp_path / "out"))
    deadline = time.monotonic() + 120
    started = [tmp_path / "out" / "runs" / f"{index:06d}" / "scenario.toml" for index in (0, 1)]
    while not all(path.exists() for path in started):  # both workers are in their runs
        assert command.process.poll() is None and time.monotonic() < deadline, command.lines
        time.sleep(0.1)
    # the workers and what starts them (a fork server, whose children they are, where there is one)
    descendants = _descendants_of(command.process.pid)
    assert len(descendants) >= 2
    assert _kill_and_list_survivors(command, descendants) == []


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["starting", "drawing"])
def test_an_interruption_in_any_phase_leaves_metrics_saying_interrupted(tmp_path, phase):
    """Interrupted during the hub's start or while drawing the figures, a run left no metrics.json or
    "interrupted": null."""
    duration = 60.0 if phase == "starting" else 0.3
    (tmp_path / "s.toml").write_text(STEP_SCENARIO.format(duration=duration, final=0.8))
    command = Command("run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "run"))
    if phase == "starting":
        deadline = time.monotonic() + 60
        while not _orchestrated_children(command.process.pid):  # the hub is starting
            assert command.process.poll() is None and time.monotonic() < deadline, command.lines
            time.sleep(0.02)
    else:
        deadline = time.monotonic() + 120
        while not (tmp_path / "run" / "metrics.json").exists():  # written just before the figures
            assert command.process.poll() is None and time.monotonic() < deadline, command.lines
            time.sleep(0.005)
    command.process.send_signal(signal.SIGTERM)
    status = command.finish()
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    if status == 143:
        assert metrics["interrupted"] == "SIGTERM", metrics
    else:  # the run ended before the signal came: nothing interrupted it
        assert status == 0 and metrics["interrupted"] is None
    assert _orchestrated_children(command.process.pid) == []


def test_a_signal_during_the_imports_is_one_line_and_128_plus_its_number():
    """Ctrl-C while the command line's modules were imported gave a KeyboardInterrupt traceback."""
    process = subprocess.Popen(
        [sys.executable, "-m", "etv_hil.tools", "run", "nope.toml"], stderr=subprocess.PIPE, text=True
    )
    time.sleep(
        0.5
    )  # the interpreter is up (a signal before that is the interpreter's), the imports under way
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert "Traceback" not in err
    assert process.returncode == 130 and err.strip() == "etv-hil: interrupted by SIGINT", err


@pytest.mark.slow
def test_two_sigterms_end_in_143_not_in_a_death_by_signal(tmp_path):
    (tmp_path / "long.toml").write_text(LONG_STEP)
    command = Command("run", str(tmp_path / "long.toml"), "--out", str(tmp_path / "run"))
    command.wait_for("% of 60 s")
    command.process.send_signal(signal.SIGTERM)
    time.sleep(0.05)
    command.process.send_signal(signal.SIGTERM)
    assert command.finish() == 143
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["interrupted"] == "SIGTERM"


@pytest.mark.slow
def test_after_a_signal_a_pool_keeps_the_runs_that_finish_within_its_grace():
    """SIGINT to a campaign took 60 s and threw the runs in flight away."""
    from etv_hil.tools.runs.pool import run_unordered
    from etv_hil.tools.runtime import interruption

    done: list[int] = []
    started = time.monotonic()
    timer = threading.Timer(4.0, os.kill, (os.getpid(), signal.SIGINT))
    with interruption.handling_signals():
        timer.start()
        with pytest.raises(interruption.RunInterruptedError):
            run_unordered(time.sleep, [6.0, 120.0], 2, lambda index, _: done.append(index), grace_s=10.0)
    timer.cancel()
    interruption.forget()  # the signal was this test's: later runs in this process run
    assert done == [0]  # the short one finished in the grace; the long one was stopped
    assert time.monotonic() - started < 30
