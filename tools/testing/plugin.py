"""pytest plugin for HIL tests of the throttle loop (entry point ``pytest11``: ``etv_hil``).

Installed with the package, it gives every test session two fixtures:

* ``hil``: a ``HilLoop`` (``tools.testing.loop``) on the defaults: the ``loh2013`` throttle, the
  fixed-point FFTC on its shipped calibration, 1 ms, plate at 0.3 rad, in one process in lockstep;
* ``hil_factory``: ``hil_factory(scenario=None, **options)`` makes loops of other settings
  (a scenario file, ``controller``, ``arith``, ``calibration``, ``profile``, ``period_s`` ...).

Each loop records its run (``can.blf``, ``signals.csv``) in the test's temporary folder and is
closed after the test; when the test fails, the report names the run folder.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # the loop (numpy, the ECU, the plant) is imported by the tests that use it only
    from etv_hil.tools.testing.loop import HilLoop

FOLDERS_KEY = pytest.StashKey[list[Path]]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()
    folders = item.stash.get(FOLDERS_KEY, [])
    if report.when == "call" and report.failed and folders:
        listing = "\n".join(str(folder) for folder in folders)
        report.sections.append(("etv-hil run folders (can.blf, signals.csv)", listing))


@pytest.fixture
def hil_factory(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., HilLoop]]:
    """Make HIL loops for this test; each is recorded under the test's ``tmp_path`` and closed after."""
    loops: list[HilLoop] = []
    folders = request.node.stash.setdefault(FOLDERS_KEY, [])

    def make(scenario: Any = None, **options: Any) -> HilLoop:
        from etv_hil.tools.testing.loop import HilLoop

        folder = tmp_path / f"etv-hil-run-{len(loops) + 1}"
        loop = HilLoop(scenario, folder=folder, **options)
        loops.append(loop)
        folders.append(folder)
        return loop

    yield make
    for loop in loops:
        loop.close()


@pytest.fixture
def hil(hil_factory: Callable[..., HilLoop]) -> HilLoop:
    """A HIL loop on the defaults (see the module docstring)."""
    return hil_factory()
