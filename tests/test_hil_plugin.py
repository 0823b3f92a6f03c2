"""The pytest plugin users write their HIL tests with: the README's example, a failure's report."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import can
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _pytest_in(folder: Path) -> subprocess.CompletedProcess[str]:
    """pytest in a folder of its own, as a user runs it: the plugin comes from the installed package."""
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(folder)],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_readme_example_passes_in_an_empty_folder(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    examples = [block for block in blocks if "def test_" in block]
    assert examples, "the README shows an example test"
    (tmp_path / "test_example.py").write_text(examples[0])
    done = _pytest_in(tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2 passed" in done.stdout


def test_a_failing_hil_test_reports_the_state_and_its_run_folder(tmp_path):
    (tmp_path / "test_fails.py").write_text(
        "def test_the_plate_never_gets_there(hil):\n"
        "    hil.set_target(0.9)\n"
        "    hil.wait_for(lambda loop: loop.angle_rad > 1.5, timeout_s=0.05, what='plate past 1.5 rad')\n"
    )
    done = _pytest_in(tmp_path)
    assert done.returncode == 1
    assert "plate past 1.5 rad did not hold within 0.05 s" in done.stdout
    folder = re.search(r"etv-hil run folders.*?\n(\S+etv-hil-run-1)", done.stdout, flags=re.S)
    assert folder is not None, done.stdout
    assert (Path(folder.group(1)) / "can.blf").stat().st_size > 0


def test_the_loop_advances_in_simulated_time_and_records_every_step(hil):
    hil.set_target(0.5)
    hil.advance(0.05)
    assert hil.time_s == pytest.approx(0.05)
    hil.advance(0.0)
    assert hil.time_s == pytest.approx(0.05)
    hil.close()
    with can.BLFReader(str(hil.folder / "can.blf")) as log:
        commands = [frame for frame in log if frame.arbitration_id == 0x100]
    assert len(commands) == 50
    rows = (hil.folder / "signals.csv").read_text().splitlines()
    assert len(rows) == 1 + 50


def test_a_stuck_plate_takes_the_ecu_to_limp_home(hil):
    hil.set_target(0.4)
    hil.advance(0.2)
    hil.inject_fault("StuckPlate")
    hil.set_target(0.9)
    took_s = hil.wait_for(lambda loop: loop.mode == "LimpHome", timeout_s=1.5)
    # The jam monitor waits 1 s of an error beyond 10 % of the travel before it acts.
    assert hil.limp_home_cause == "Jam" and 1.0 <= took_s < 1.1
    with pytest.raises(ValueError, match="fault kind 'Stuck'"):
        hil.inject_fault("Stuck")
