"""pytest plugin for HIL tests of the throttle loop (entry point ``pytest11``: ``etv_hil``).

Installed with the package, it gives every test session two fixtures:

* ``hil``: a ``HilLoop`` (``tools.testing.loop``) on the defaults: the ``loh2013`` throttle, the
  fixed-point FFTC on its shipped calibration, 1 ms, plate at 0.3 rad, in one process in lockstep;
* ``hil_factory``: ``hil_factory(scenario=None, **options)`` makes loops of other settings
  (a scenario file, ``controller``, ``arith``, ``calibration``, ``profile``, ``period_s`` ...);
* ``uds``: udsoncan's ``Client`` on the ``hil`` loop (``tools.testing.uds``): each request
  advances the loop until the ECU answers; ``uds_factory(loop, functional=False)`` makes more;
* ``xcp``: pyxcp's master on a loop of its own (``tools.testing.xcp.XcpLoop``), the plant and the
  ECU as processes on an embedded hub the fixture starts, connected and unlocked; the loop runs
  inside ``with xcp.running():`` (pyxcp waits on the host's clock), ``xcp.loop`` is the loop;
  ``xcp_factory(**options)`` makes others (``controller``, ``calibration`` ...).

Each loop records its run (``can.blf``, ``signals.csv``) in the test's temporary folder and is
closed after the test; when the test fails, the report names the run folder.

Where the loop runs is an option of the session, so the same tests run either way:
``--etv-hil-processes`` puts the plant and the ECU in processes of their own on the embedded hub,
``--etv-hil-interface`` (with ``--etv-hil-channel``, ``--etv-hil-bitrate``, ``--etv-hil-bus-config``,
``--etv-hil-bus-context``) on that python-can bus: ``virtual`` keeps every node in the test's
process, each on its own ``can.Bus(interface="virtual", channel=NAME)``, where the test's own
python-can code joins them. A test may still pass ``processes`` or ``bus`` to ``hil_factory`` itself.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # the loop (numpy, the ECU, the plant) is imported by the tests that use it only
    from etv_hil.tools.testing.loop import HilLoop

FOLDERS_KEY = pytest.StashKey[list[Path]]()
WHERE_KEY = pytest.StashKey[dict[str, Any]]()
BUS_OPTIONS = ("interface", "channel", "bitrate", "bus_config", "bus_context")


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("etv-hil", "etv-hil HIL loop (fixtures hil, hil_factory)")
    group.addoption(
        "--etv-hil-processes",
        action="store_true",
        help="run the loop's plant and ECU as processes on the embedded hub (default: in this process)",
    )
    group.addoption("--etv-hil-interface", help="run the loop's nodes on this python-can interface")
    group.addoption("--etv-hil-channel", help="the python-can channel for --etv-hil-interface")
    group.addoption("--etv-hil-bitrate", type=int, help="bit rate in bit/s for --etv-hil-interface")
    group.addoption("--etv-hil-bus-config", help="python-can configuration file naming the loop's bus")
    group.addoption("--etv-hil-bus-context", help="section of the python-can configuration file")


def pytest_configure(config: pytest.Config) -> None:
    # Checked once, before any test: a bad option is one usage line, not an error per test.
    config.stash[WHERE_KEY] = _where(config)


def _where(config: pytest.Config) -> dict[str, Any]:
    """The session's choice of where loops run, as ``HilLoop`` options."""
    values = {name: config.getoption(f"etv_hil_{name}") for name in BUS_OPTIONS}
    if all(value is None for value in values.values()):
        return {"processes": bool(config.getoption("etv_hil_processes"))}
    from etv_hil.tools.runtime.bus import (
        BusSettings,
        BusSettingsError,
        check_across_processes,
        check_settings,
        is_in_process,
    )

    settings = BusSettings(
        values["interface"], values["channel"], values["bitrate"], values["bus_config"], values["bus_context"]
    )
    try:
        check_settings(settings)
    except BusSettingsError as exc:
        raise pytest.UsageError(str(exc).replace("--", "--etv-hil-", 1)) from exc
    if config.getoption("etv_hil_processes"):
        try:
            check_across_processes(settings)
        except BusSettingsError as exc:
            raise pytest.UsageError(str(exc).replace("--", "--etv-hil-", 1)) from exc
    return {"bus": settings, "in_process_bus": is_in_process(settings)}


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
    folders = request.node.stash.setdefault(FOLDERS_KEY, [])
    where = request.config.stash[WHERE_KEY]
    with contextlib.ExitStack() as opened:

        def make(scenario: Any = None, **options: Any) -> HilLoop:
            from etv_hil.tools.testing.loop import HilLoop

            folder = tmp_path / f"etv-hil-run-{len(folders) + 1}"
            folders.append(folder)  # before the loop: a loop that fails to start is reported with its logs
            chosen = dict(where)
            if options.get("processes") and "bus" not in options and chosen.get("in_process_bus"):
                chosen.pop("bus")  # a test that asks for processes gets them, on their embedded hub
            chosen.pop("in_process_bus", None)
            return opened.enter_context(
                contextlib.closing(HilLoop(scenario, folder=folder, **{**chosen, **options}))
            )

        yield make


@pytest.fixture
def hil(hil_factory: Callable[..., HilLoop]) -> HilLoop:
    """A HIL loop on the defaults (see the module docstring)."""
    return hil_factory()


@pytest.fixture
def uds_factory() -> Iterator[Callable[..., Any]]:
    """Make udsoncan clients on loops (``uds_factory(loop, functional=False)``), closed after the test."""
    with contextlib.ExitStack() as opened:

        def make(loop: HilLoop, functional: bool = False) -> Any:
            from etv_hil.tools.testing.uds import loop_client

            return opened.enter_context(contextlib.closing(loop_client(loop, functional)))

        yield make


@pytest.fixture
def uds(hil: HilLoop, uds_factory: Callable[..., Any]) -> Any:
    """udsoncan's ``Client`` on the ``hil`` loop (the physical request ID)."""
    return uds_factory(hil)


@pytest.fixture
def xcp_factory(hil_factory: Callable[..., HilLoop], tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """Make pyxcp masters on loops of their own (``xcp_factory(**loop_options)``), connected and
    unlocked, each loop on an embedded hub of its own; all closed after the test."""
    with contextlib.ExitStack() as stack:
        made: list[Any] = []

        def make(**options: Any) -> Any:
            from etv_hil.tools.testing.xcp import XcpLoop, embedded_hub

            folder = tmp_path / f"xcp-hub-{len(made) + 1}"
            folder.mkdir()
            bus = stack.enter_context(embedded_hub(folder))
            loop = hil_factory(bus=bus, **options)
            stack.callback(loop.close)  # before its hub stops
            session = XcpLoop(loop, str(bus.interface), bus.channel)
            stack.callback(session.close)
            with session.running():
                session.connect(unlock=True)
            made.append(session)
            return session

        yield make


@pytest.fixture
def xcp(xcp_factory: Callable[..., Any]) -> Any:
    """pyxcp's master on a loop of its own on the defaults (see the module docstring)."""
    return xcp_factory()
