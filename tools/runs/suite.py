"""Every controller on every scenario: the runs of ``etv-hil compare``, their table and figures.

Each (scenario, controller) pair is one in-process lockstep run (``run_in_process``, single-run
figures off) into ``out/<scenario>/<controller>/``; ``workers`` > 1 spreads the runs over a process
pool. Lockstep is deterministic and every run builds its own nodes, bus and calibration from the
same inputs, so the results do not depend on the pool: the pool only changes the wall time.

``out/comparison.md`` holds the table (``tools.analysis.comparison``) and the suite's verdict,
``out/comparison.csv`` and ``out/verdict.csv`` the same as CSV, ``out/<scenario>.png`` the figure
of each scenario.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from etv_hil.ecu.calibration import load_calibration
from etv_hil.tools.analysis.comparison import (
    LABEL_COLUMN,
    SCENARIO_COLUMN,
    SUITE_COLUMNS,
    Check,
    comparison_csv,
    comparison_markdown,
    comparison_row,
    controller_label,
    run_arith,
    suite_verdict,
    verdict_csv,
    verdict_markdown,
)
from etv_hil.tools.analysis.figures import COMPARISON_TRACE_COLUMNS, write_comparison_figure
from etv_hil.tools.design.store import scenario_calibration
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.runs.pool import run_unordered
from etv_hil.tools.testbench.scenario import SCENARIO_DIR, Scenario, ScenarioError, load_scenario

VERDICT_CONTROLLERS = ("fftc", "pid")
"""The suite's targets are the FFTC's, against the PID."""


def suite_names() -> list[str]:
    """The built-in scenarios: every file of the shipped suite, by name."""
    return sorted(path.stem for path in SCENARIO_DIR.glob("*.toml"))


def resolve_scenario(argument: str) -> Scenario:
    """A scenario file, or a built-in scenario by name. A file wins over a built-in of the same name;
    an argument that looks like a path is read as one, so its error names the file."""
    path = Path(argument)
    if path.is_file() or path.suffix or len(path.parts) > 1:
        return load_scenario(path)
    if argument in suite_names():
        return load_scenario(SCENARIO_DIR / f"{argument}.toml")
    raise ScenarioError(
        f"{argument}: no such scenario file and no built-in scenario of that name "
        f"(built-in: {', '.join(suite_names())})"
    )


@dataclass(frozen=True)
class PlannedRun:
    scenario: Scenario
    controller: str
    arith: str
    calibration_path: Path
    folder: Path


@dataclass
class SuiteRun:
    scenario: str
    controller: str
    arith: str
    folder: Path
    metrics: dict[str, object]
    trace: dict[str, np.ndarray]
    """The columns of the run's table the scenario's figure needs: the whole table of every run
    would be held until its scenario's figure is drawn (some 6 MB a run of 25 s)."""


def execute(run: PlannedRun) -> SuiteRun:
    """One run; a pool worker's whole job (module level, so the pool can pickle it by name)."""
    result = run_in_process(
        run.scenario,
        run.folder,
        run.controller,
        None,
        figures=False,
        arith=run.arith,
        calibration=load_calibration(run.calibration_path),
    )
    trace = {column: result.table[column] for column in COMPARISON_TRACE_COLUMNS}
    return SuiteRun(run.scenario.name, run.controller, run.arith, result.folder, result.metrics, trace)


@dataclass
class SuiteResult:
    folder: Path
    runs: list[SuiteRun]
    rows: list[dict[str, object]]
    verdicts: dict[str, list[Check]]
    markdown: str
    figures: list[Path]
    wall_time_s: float


def plan_runs(
    scenarios: Sequence[Scenario],
    controllers: Sequence[str],
    arith: str,
    out: Path,
    log: Callable[[str], None] | None = None,
) -> list[PlannedRun]:
    """The runs in table order: scenario by scenario, the controllers in the order given. Each
    scenario's calibration is resolved here, once, so that one designed on first use is designed
    by this process alone and not by several workers at once."""
    names = [scenario.name for scenario in scenarios]
    for name in names:
        if names.count(name) > 1:
            sources = [s.source for s in scenarios if s.name == name]
            raise ScenarioError(f"two scenarios are named {name!r} ({', '.join(sources)}): give each its own")
    planned = []
    for scenario in scenarios:
        calibration_path, _ = scenario_calibration(scenario, None, log)
        for controller in controllers:
            planned.append(
                PlannedRun(
                    scenario,
                    controller,
                    run_arith(controller, arith),
                    calibration_path,
                    out / scenario.name / controller,
                )
            )
    return planned


def _run_all(planned: Sequence[PlannedRun], workers: int, log: Callable[[str], None]) -> list[SuiteRun]:
    ordered: list[SuiteRun | None] = [None] * len(planned)
    finished = 0

    def done(index: int, run: SuiteRun) -> None:
        nonlocal finished
        finished += 1
        ordered[index] = run
        label = controller_label(run.controller, run.arith)
        log(
            f"[{finished}/{len(planned)}] {run.scenario} / {label}: {run.metrics['duration_s']:g} s "
            f"simulated in {run.metrics['wall_time_s']:.1f} s"
        )

    run_unordered(execute, planned, workers, done)
    return [run for run in ordered if run is not None]


def run_suite(
    scenarios: Sequence[Scenario],
    controllers: Sequence[str],
    arith: str,
    out: Path,
    workers: int = 1,
    log: Callable[[str], None] = print,
) -> SuiteResult:
    """Run every controller on every scenario and write the table, the verdict and the figures."""
    started = time.perf_counter()
    planned = plan_runs(scenarios, controllers, arith, out, log)
    out.mkdir(parents=True, exist_ok=True)
    workers = max(1, min(workers, len(planned)))
    log(
        f"{len(planned)} runs ({len(scenarios)} scenarios x {len(controllers)} controllers), "
        f"{workers} worker(s)"
    )
    runs = _run_all(planned, workers, log)
    rows = [comparison_row(run.metrics) for run in runs]
    by_scenario: dict[str, dict[str, SuiteRun]] = {}
    for run in runs:
        by_scenario.setdefault(run.scenario, {})[run.controller] = run
    figures = [
        write_comparison_figure(
            {controller_label(r.controller, r.arith): r.trace for r in scenario_runs.values()},
            out / f"{name}.png",
            name,
        )
        for name, scenario_runs in by_scenario.items()
    ]
    verdicts = {
        name: suite_verdict(scenario_runs["fftc"].metrics, scenario_runs["pid"].metrics)
        for name, scenario_runs in by_scenario.items()
        if all(controller in scenario_runs for controller in VERDICT_CONTROLLERS)
    }
    markdown = (
        f"# Controller comparison: {len(by_scenario)} scenarios, {', '.join(controllers)}\n\n"
        "Each run in one process, lockstep; the same scenario gives every controller the same plant, "
        "faults and sensor noise.\n\n"
        + comparison_markdown(rows, (SCENARIO_COLUMN, LABEL_COLUMN, *SUITE_COLUMNS))
    )
    if verdicts:
        markdown += "\n" + verdict_markdown(verdicts, controller_label("fftc", run_arith("fftc", arith)))
        (out / "verdict.csv").write_text(verdict_csv(verdicts))
    else:
        markdown += f"\nNo verdict: the suite's targets compare {' and '.join(VERDICT_CONTROLLERS)}.\n"
        (out / "verdict.csv").unlink(missing_ok=True)  # not a previous run's verdict beside this table
    (out / "comparison.md").write_text(markdown)
    (out / "comparison.csv").write_text(comparison_csv(rows))
    return SuiteResult(out, runs, rows, verdicts, markdown, figures, time.perf_counter() - started)
