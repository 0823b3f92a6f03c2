"""Running a campaign's runs: one task function (``execute``) wherever it runs (in this process, a
local process pool, a Dask cluster), the table appended to as each run finishes, then the report.

A run that raises or exceeds its timeout is a row with its error, and the campaign goes on; a
signal stops the campaign, which still writes the table and the report of what finished and then
raises ``RunInterruptedError``: the runs in flight that finish within ``pool.GRACE_S`` are kept,
the others stopped (and run again by ``--resume``).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import math
import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from etv_hil.ecu.calibration import EcuCalibration
from etv_hil.ecu.firmware import native
from etv_hil.ecu.firmware.native import CompilerMissingError, c_compiler
from etv_hil.tools.campaigns.requirements import BASELINE_SUFFIX, Requirement
from etv_hil.tools.campaigns.results import (
    TABLE_CSV,
    TABLE_PARQUET,
    TableWriter,
    columns,
    read_header,
    read_rows,
    scalar_metrics,
    write_csv,
    write_parquet,
)
from etv_hil.tools.campaigns.sampling import CampaignRun, draw_index
from etv_hil.tools.campaigns.spec import Campaign, CampaignError
from etv_hil.tools.design.store import scenario_calibration
from etv_hil.tools.runs.folder import RunError, RunTimeoutError, terminal_bar
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.runs.pool import GRACE_S, run_unordered
from etv_hil.tools.runtime.interruption import RunInterruptedError

CAMPAIGN_COPY = "campaign.toml"
"""The campaign file as it ran, beside its table: ``--resume`` continues only the same campaign."""
RUNS_FOLDER = "runs"
REPORT_MODULE = "etv_hil.tools.campaigns.report"
CHUNK_SIMULATED_S = 0.5
"""A pool's workers get runs in chunks of about this much simulated time (one run at least):
short runs share the cost of a task. 200 runs of 0.05 s on a Dask LocalCluster of 2: 9.9-10.7 s
one run a task, 8.4-8.7 s ten a task; on the local pool the cost of a task is below the noise."""
CHUNKS_PER_WORKER = 8
"""At least this many chunks a worker: the last ones are short, so no worker idles long at the
end (chunks of 25 of those 200 runs, 4 a worker, made the local pool 8.8 s against 7.6-8.3 s)."""
BAR_FORMAT = "{percentage:3.0f}%|{bar}| {n}/{total} runs{postfix} [{elapsed}<{remaining}]"
"""tqdm puts ", " before the postfix (the failures)."""


@dataclass(frozen=True)
class RunTask:
    """All a worker needs for one run (pickled to it: no path it might not see but ``folder``)."""

    run: CampaignRun
    calibration: EcuCalibration
    folder: Path
    requirements: tuple[Requirement, ...]
    timeout_s: float | None
    keep_folder: bool
    baseline: bool = False
    """A baseline run: the yardstick of the others, judged by no requirement."""


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def execute(task: RunTask) -> dict[str, object]:
    """One run, its row of the table; a run's own failure is in the row, never raised (module level,
    so a pool or Dask pickles it by name)."""
    started = time.perf_counter()
    row: dict[str, object] = {"index": task.run.index, "seed": task.run.seed, **task.run.parameters}
    row.update(_outcome(task, row))
    row["wall_time_s"] = time.perf_counter() - started
    # a run judged against its baseline later keeps its folder until then (pair_with_baseline)
    awaits_baseline = row["status"] == "pass" and any(r.paired for r in task.requirements)
    keep = task.keep_folder or awaits_baseline or row["status"] not in ("pass", "baseline")
    if not keep:
        shutil.rmtree(task.folder, ignore_errors=True)
    row["folder"] = str(task.folder) if keep and task.folder.exists() else None
    return row


def warm_worker(calibrations: tuple[EcuCalibration, ...]) -> None:
    """Before a pool worker's first run: the compiled loop's libraries and the generated C law of
    each of ``calibrations`` loaded (built at first use), once per worker, not at its first run.
    What fails to build or load here is left to the runs that need it: each says why in its row
    (raised here, it broke the pool and stopped the campaign)."""
    from etv_hil.tools.runs.compiled import load_loop_libraries

    with contextlib.suppress(Exception):
        load_loop_libraries()
    for calibration in calibrations:
        with contextlib.suppress(Exception):
            native.load(native.library_for(calibration))


def chunk_size(tasks: Sequence[RunTask], workers: int) -> int:
    """How many runs a pool's task holds: ``CHUNK_SIMULATED_S`` of the longest run's simulated
    time, at most ``1 / CHUNKS_PER_WORKER`` of a worker's share, one at least."""
    if not tasks:
        return 1
    longest_s = max(task.run.scenario.duration_s for task in tasks)
    by_time = int(CHUNK_SIMULATED_S / longest_s + 1e-9)  # 0.5 // 0.05 is 9.0 in binary floating point
    by_balance = len(tasks) // (CHUNKS_PER_WORKER * max(workers, 1))
    return max(1, min(by_time, by_balance))


def _warm(tasks: Sequence[RunTask]) -> Callable[[], None] | None:
    """What a local pool's worker loads once: the compiled loop, for a campaign with C runs."""
    compiled = {task.calibration.sha256: task.calibration for task in tasks if task.run.scenario.arith == "c"}
    return functools.partial(warm_worker, tuple(compiled.values())) if compiled else None


def _outcome(task: RunTask, row: dict[str, object]) -> dict[str, object]:
    """The run's metrics, checks, status and error, to add to its ``row`` (its draw)."""
    try:
        result = run_in_process(
            task.run.scenario,
            task.folder,
            figures=False,
            calibration=task.calibration,
            timeout_s=task.timeout_s,
        )
    except RunInterruptedError:
        raise  # the campaign is stopping: this run did not fail, it is run again on --resume
    except RunTimeoutError as exc:
        return {"status": "timeout", "error": _one_line(exc)}
    except Exception as exc:
        return {"status": "error", "error": _one_line(exc)}
    outcome: dict[str, object] = scalar_metrics(result.metrics, result.table)
    if task.baseline:
        return outcome | {"status": "baseline", "error": None}
    # a paired requirement is judged once the baseline has run too (pair_with_baseline)
    checks = {r.column: r.passed(row | outcome) for r in task.requirements if not r.paired}
    return outcome | checks | {"status": "pass" if all(checks.values()) else "fail", "error": None}


def table_columns(campaign: Campaign) -> list[str]:
    paired = list(dict.fromkeys(r.metric for r in campaign.requirements if r.paired))
    return columns(campaign.parameters, [r.column for r in campaign.requirements], paired)


def _ratio(value: object, baseline: object) -> float | None:
    if not isinstance(value, int | float) or not isinstance(baseline, int | float):
        return None
    if not (math.isfinite(value) and math.isfinite(baseline)):
        return None
    if baseline == 0:
        return 1.0 if value == 0 else None
    return value / baseline


def pair_with_baseline(campaign: Campaign, rows: list[dict[str, object]]) -> None:
    """Judge each run's ``metric_vs_baseline`` requirements against the baseline's run on the same
    draw and with the same other grid values; a run whose baseline did not complete has no ratio
    (and fails those requirements: it passes on what it showed)."""
    paired = [r for r in campaign.requirements if r.paired]
    if not campaign.baseline:
        return
    others = [key for key in campaign.grid if key not in campaign.baseline]

    def pairing(row: dict[str, object]) -> tuple[object, ...]:
        return (draw_index(campaign, int(row["index"])), *(row.get(key) for key in others))  # type: ignore[arg-type]

    baselines = {pairing(row): row for row in rows if row["status"] == "baseline"}
    for row in rows:
        if row["status"] not in ("pass", "fail"):
            continue
        baseline = baselines.get(pairing(row), {})
        for requirement in paired:
            metric = requirement.metric.removesuffix(BASELINE_SUFFIX)
            row[requirement.metric] = _ratio(row.get(metric), baseline.get(metric))
            row[requirement.column] = requirement.passed(row)
        judged = all(row.get(requirement.column) is True for requirement in campaign.requirements)
        row["status"] = "pass" if judged else "fail"


def _drop_passed_folders(rows: list[dict[str, object]]) -> None:
    """The folders of the runs that passed, kept for their pairing with the baseline."""
    for row in rows:
        if row["status"] == "pass" and row.get("folder"):
            shutil.rmtree(str(row["folder"]), ignore_errors=True)
            row["folder"] = None


def check_out(campaign: Campaign, out: Path, resume: bool) -> None:
    """Before anything runs: a folder that holds a table is continued (``--resume``) only if it is
    this campaign's, and never overwritten without it."""
    table, copy = out / TABLE_CSV, out / CAMPAIGN_COPY
    if not table.exists():
        return
    if not resume:
        raise CampaignError(
            f"--out {out}: holds a campaign's {TABLE_CSV}: --resume to continue it, or another --out"
        )
    if not copy.is_file() or copy.read_text(encoding="utf-8") != campaign.text:
        raise CampaignError(
            f"--resume: {out} holds another campaign than {campaign.source} ({copy} differs or is missing)"
        )
    if read_header(table) != table_columns(campaign):
        raise CampaignError(f"--resume: the columns of {table} are not this campaign's")


class CampaignProgress:
    """Runs done, failed and the ETA on stderr: a tqdm bar on a terminal, a line per 10 % of the
    runs when stderr is not one (a log, CI), as the single-run progress does."""

    def __init__(self, total: int, stream: TextIO | None = None) -> None:
        self.total, self.done, self.failed, self.errors = total, 0, 0, 0
        self.stream = stream or sys.stderr
        self.interactive = self.stream.isatty()
        self.started = time.perf_counter()
        self.shown = 0
        # made now, not at the first run's end, so that its elapsed time and ETA count from the start
        self._bar = terminal_bar(self.total, self.stream, BAR_FORMAT) if self.interactive else None

    def counts(self) -> str:
        return f"{self.failed} failed, {self.errors} errors or timeouts"

    def line(self) -> str:
        elapsed = time.perf_counter() - self.started
        left = (self.total - self.done) * elapsed / self.done if self.done else None
        eta = "?" if left is None else time.strftime("%H:%M:%S", time.gmtime(left))
        return f"  {self.done}/{self.total} runs, {self.counts()}, ETA {eta}"

    def __call__(self, row: dict[str, object]) -> None:
        self.done += 1
        self.failed += row["status"] == "fail"
        self.errors += row["status"] in ("error", "timeout")
        if self._bar is not None:
            self._bar.set_postfix_str(self.counts(), refresh=False)
            self._bar.update(1)
        elif self.total and 10 * self.done // self.total > self.shown:
            self.shown = 10 * self.done // self.total
            print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


@dataclass
class CampaignResult:
    folder: Path
    rows: list[dict[str, object]]
    """Every run in the table (those of an earlier session too, with ``--resume``), in run order."""
    ran: int
    """Runs this session ran."""
    wall_time_s: float
    outputs: list[Path] = field(default_factory=list)


def run_campaign(
    campaign: Campaign,
    runs: Sequence[CampaignRun],
    out: Path,
    workers: int = 1,
    executor: Executor | None = None,
    resume: bool = False,
    keep_all: bool = False,
    timeout_s: float | None = None,
    log: Callable[[str], None] = print,
    progress: Callable[[dict[str, object]], None] | None = None,
) -> CampaignResult:
    """Run ``runs`` (those not yet in the table with ``resume``) and write the table and the report.
    ``timeout_s`` (else the campaign's ``run_timeout_s``) bounds each run's wall time."""
    started = time.perf_counter()
    check_out(campaign, out, resume)
    out.mkdir(parents=True, exist_ok=True)
    (out / CAMPAIGN_COPY).write_text(campaign.text, encoding="utf-8")
    header = table_columns(campaign)
    table = out / TABLE_CSV
    rows, todo = _resumed(runs, table, header, resume, log)
    _check_compiler(campaign, todo)
    tasks = _tasks(campaign, todo, out, timeout_s or campaign.run_timeout_s, keep_all, log)
    progress = progress or CampaignProgress(len(tasks))
    writer = TableWriter(table, header)
    new_rows: list[dict[str, object]] = []

    def done(_: int, row: dict[str, object]) -> None:
        writer.append(row)
        new_rows.append(row)
        progress(row)

    report_imports = _import_report_early(workers > 1 or executor is not None)
    try:
        run_unordered(
            execute, tasks, workers, done, executor, chunk_size=chunk_size(tasks, workers), warm=_warm(tasks)
        )
    except RunInterruptedError:
        log(
            f"the runs that finished within {GRACE_S:g} s of the signal are kept; those still in flight "
            "were stopped and are not in the table (--resume runs them)"
        )
        raise
    except Exception as exc:
        # ``execute`` records a run's own failures, so this is the pool's: a worker process that
        # died, a Dask worker lost. The runs that finished are kept; --resume runs the others.
        raise RunError(
            f"the campaign stopped: {_one_line(exc)}; the {len(new_rows)} runs that finished are in "
            f"{table} (--resume to run the others)"
        ) from exc
    finally:
        # what finished is written even when a signal or a broken pool stops the campaign
        if isinstance(progress, CampaignProgress):
            progress.close()
        writer.close()
        rows = sorted(rows + new_rows, key=lambda row: row["index"])  # type: ignore[arg-type,return-value]
        if report_imports is not None:
            report_imports.join()
        outputs = _write_results(campaign, rows, out, header, keep_all)
    return CampaignResult(out, rows, len(new_rows), time.perf_counter() - started, outputs)


def _import_report_early(pool: bool) -> threading.Thread | None:
    """With a pool, the report's imports (matplotlib, 0.5 s) in a thread while its workers start:
    this process waits on them, a core is free while the fork server imports, and the report
    after the last run no longer waits for them. Joined before the report is written."""
    if not pool:
        return None
    thread = threading.Thread(target=importlib.import_module, args=(REPORT_MODULE,), name="report imports")
    thread.start()
    return thread


def _resumed(
    runs: Sequence[CampaignRun], table: Path, header: list[str], resume: bool, log: Callable[[str], None]
) -> tuple[list[dict[str, object]], list[CampaignRun]]:
    """The rows already in the table (with ``resume``) and the runs still to run."""
    rows: list[dict[str, object]] = []
    if resume and table.exists():
        rows = read_rows(table, {run.index: run.parameters for run in runs})
        write_csv(table, header, rows)  # without a last line a kill may have cut short
    finished = {row["index"] for row in rows}
    todo = [run for run in runs if run.index not in finished]
    if finished:
        log(f"--resume: {len(finished)} runs already in {table}, {len(todo)} to run")
    return rows, todo


def _check_compiler(campaign: Campaign, todo: Sequence[CampaignRun]) -> None:
    """A C compiler for runs of the generated C: checked before the first run, not as an error row
    per run."""
    if any(run.scenario.arith == "c" for run in todo):
        try:
            c_compiler()
        except CompilerMissingError as exc:
            reason = str(exc).removeprefix("--arith c: ")
            raise CampaignError(f'{campaign.source}: controller.arith = "c": {reason}') from None


def _tasks(
    campaign: Campaign,
    todo: Sequence[CampaignRun],
    out: Path,
    timeout_s: float | None,
    keep_all: bool,
    log: Callable[[str], None],
) -> list[RunTask]:
    """A task per run. The calibrations are resolved here, once each: one designed on first use is
    designed by this process alone, and a worker on another machine gets the calibration itself,
    not a path it cannot read."""
    calibrations: dict[tuple[object, ...], EcuCalibration] = {}
    tasks = []
    for run in todo:
        scenario = run.scenario
        key = (scenario.ecu_file, scenario.ecu_profile or scenario.profile, scenario.control_period_s)
        if key not in calibrations:
            calibrations[key] = scenario_calibration(scenario, None, log)[1]
        folder = out / RUNS_FOLDER / f"{run.index:06d}"
        baseline = campaign.is_baseline(run.parameters)
        tasks.append(
            RunTask(run, calibrations[key], folder, campaign.requirements, timeout_s, keep_all, baseline)
        )
    return tasks


def _write_results(
    campaign: Campaign, rows: list[dict[str, object]], out: Path, header: list[str], keep_all: bool
) -> list[Path]:
    """The rows paired with their baselines, as the table (CSV, and Parquet where it can) and the
    report; the files written."""
    pair_with_baseline(campaign, rows)
    if campaign.baseline and not keep_all:
        _drop_passed_folders(rows)
    table = out / TABLE_CSV
    write_csv(table, header, rows)
    outputs = [table]
    if write_parquet(out / TABLE_PARQUET, header, rows):
        outputs.append(out / TABLE_PARQUET)
    # imported here (or early by ``_import_report_early``): a worker process, which imports this
    # module for ``execute``, draws no figure
    report = importlib.import_module(REPORT_MODULE)
    return outputs + report.write_report(campaign, rows, out)
