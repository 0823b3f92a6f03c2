"""``etv-hil campaign``: runs made from a campaign file, run anywhere with the same numbers, each row
of the table judged by the requirements; failures, timeouts, interrupts and resuming."""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import io
import json
import math
import shutil
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from etv_hil.tools.campaigns import cluster, execution
from etv_hil.tools.campaigns.execution import run_campaign
from etv_hil.tools.campaigns.requirements import parse_requirement
from etv_hil.tools.campaigns.results import (
    INPUT_KEYS,
    METRIC_COLUMNS,
    TOP_METRICS,
    WALL_CLOCK_COLUMNS,
    read_rows,
)
from etv_hil.tools.campaigns.sampling import plan_campaign
from etv_hil.tools.campaigns.spec import CampaignError, load_campaign, parse_campaign
from etv_hil.tools.cli import main
from etv_hil.tools.runs.folder import RunError, RunResult
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.runtime.interruption import RunInterruptedError
from etv_hil.tools.testbench.scenario import Scenario, parse_scenario

from tests.conftest import REPOSITORY

# A 0.2 s step with a fault switched on in the hold: steps, a fault edge, a detection.
CAMPAIGN = """
seed = 11
runs = 2
requirements = ["rms_error_rad < {bound}", "no limp-home"]

[scenario]
duration_s = 0.2
[scenario.reference]
kind = "step"
initial_rad = 0.3
final_rad = 0.6
[scenario.plant]
initial_angle_rad = 0.3
[scenario.controller]
name = "fftc"
[[scenario.faults]]
kind = "actuator_voltage"
start_s = 0.12
end_s = 0.18
value = 1.0

[grid]
"controller.arith" = ["fixed", "float"]

[vary]
"plant.overrides.coulomb_friction_nm" = {{ uniform = [0.25, 0.32] }}
"faults[0].value" = {{ normal = [1.0, 0.5], low = 0.0, high = 2.0 }}
"sensors.tps_noise_counts" = {{ choice = [0.5, 1.0, 2.0] }}
"""


def campaign_text(bound: float = 1.0) -> str:
    return CAMPAIGN.format(bound=bound)


def write_campaign(folder: Path, bound: float = 1.0) -> Path:
    path = folder / "c.toml"
    path.write_text(campaign_text(bound))
    return path


def comparable(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    """Rows without what depends on the machine (wall time) or the output folder."""
    return [
        {k: v for k, v in row.items() if k not in (*WALL_CLOCK_COLUMNS, "folder")}
        for row in sorted(rows, key=lambda row: row["index"])  # type: ignore[arg-type,return-value]
    ]


def table(out: Path) -> list[dict[str, str]]:
    with (out / "runs.csv").open(newline="") as file:
        return list(csv.DictReader(file))


# --- the plan: seeds, values, checks at load --------------------------------------------------------


def test_the_grid_runs_each_point_runs_times_with_the_last_key_fastest():
    campaign = parse_campaign(campaign_text())
    runs = plan_campaign(campaign)
    assert campaign.runs == 4
    assert [run.parameters["controller.arith"] for run in runs] == ["fixed", "fixed", "float", "float"]
    assert len({run.seed for run in runs}) == 2


def test_every_grid_point_runs_on_the_same_draws_so_that_its_values_compare_on_equal_terms():
    campaign = parse_campaign(campaign_text())
    runs = plan_campaign(campaign)
    drawn = [{k: v for k, v in run.parameters.items() if k != "controller.arith"} for run in runs]
    assert (runs[0].seed, drawn[0]) == (runs[2].seed, drawn[2])
    assert (runs[1].seed, drawn[1]) == (runs[3].seed, drawn[3])
    assert drawn[0] != drawn[1] and runs[0].seed != runs[1].seed


def test_a_run_has_the_same_seed_and_values_alone_as_in_the_whole_campaign():
    campaign = parse_campaign(campaign_text())
    whole = plan_campaign(campaign)
    (alone,) = plan_campaign(campaign, {2})
    assert (alone.index, alone.seed, alone.parameters) == (2, whole[2].seed, whole[2].parameters)
    assert alone.scenario == whole[2].scenario


def test_every_draw_stays_within_its_bounds():
    campaign = parse_campaign(campaign_text().replace("runs = 2", "runs = 100"))
    for run in plan_campaign(campaign):
        assert 0.25 <= run.parameters["plant.overrides.coulomb_friction_nm"] <= 0.32  # type: ignore[operator]
        assert 0.0 <= run.parameters["faults[0].value"] <= 2.0  # type: ignore[operator]
        assert run.parameters["sensors.tps_noise_counts"] in (0.5, 1.0, 2.0)


def test_a_run_scenario_is_the_base_with_its_values_set():
    (run,) = plan_campaign(parse_campaign(campaign_text()), {3})
    scenario = run.scenario
    assert scenario.seed == run.seed
    assert scenario.arith == "float"
    assert scenario.plant_overrides == {
        "coulomb_friction_nm": run.parameters["plant.overrides.coulomb_friction_nm"]
    }
    assert scenario.faults[0].value == run.parameters["faults[0].value"]
    assert scenario.tps_noise_counts == run.parameters["sensors.tps_noise_counts"]


def test_a_run_folder_scenario_file_parses_back_to_the_same_scenario():
    (run,) = plan_campaign(parse_campaign(campaign_text()), {1})
    again = parse_scenario(run.scenario.text, run.scenario.source)
    assert again == run.scenario


def test_a_draw_that_can_leave_a_valid_range_is_refused_at_load_naming_the_key():
    text = campaign_text().replace("low = 0.0, high = 2.0", "low = 0.0, high = 1000.0")
    with pytest.raises(CampaignError, match=r"vary\.faults\[0\]\.value = 1000\.0.*faults\[0\]\.value"):
        plan_campaign(parse_campaign(text, "c.toml"))


def test_values_that_break_the_scenario_only_together_are_refused_at_load():
    # each end alone is valid against the base (start 0.05 s, end 0.18 s); a late start with an
    # early end is not
    text = campaign_text().replace("start_s = 0.12", "start_s = 0.05")
    text += (
        '"faults[0].start_s" = { uniform = [0.05, 0.15] }\n"faults[0].end_s" = { uniform = [0.1, 0.19] }\n'
    )
    with pytest.raises(CampaignError, match="together") as error:
        plan_campaign(parse_campaign(text, "c.toml"))
    assert "faults[0].start_s = 0.15, faults[0].end_s = 0.1" in str(error.value)


def test_a_key_the_base_scenario_does_not_have_is_refused_naming_it():
    text = campaign_text().replace('"faults[0].value"', '"faults[3].value"')
    with pytest.raises(CampaignError, match=r"vary\.faults\[3\]\.value: the base scenario's faults has 1"):
        plan_campaign(parse_campaign(text, "c.toml"))


def test_a_requirement_on_a_metric_the_run_did_not_measure_fails():
    requirement = parse_requirement("fault_estimate_error_v_max < 0.2")
    assert not requirement.passed({"fault_estimate_error_v_max": None})
    assert not parse_requirement("t90_s < 1").passed({"t90_s": math.inf})
    assert requirement.passed({"fault_estimate_error_v_max": 0.1})
    assert parse_requirement("no limp-home").passed({"limp_home": 0.0})


def test_the_shipped_campaign_loads_by_name_with_twenty_runs():
    campaign = load_campaign("tolerances")
    assert campaign.runs == 20
    assert len(plan_campaign(campaign)) == 20


# --- runs -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The test campaign run once through the command line, 2 workers; its file and output folder.
    Its bound on the RMS error fails some runs and passes others."""
    folder = tmp_path_factory.mktemp("campaign")
    bound = 0.0869
    path = write_campaign(folder, bound)
    assert main(["campaign", str(path), "--workers", "2", "--out", str(folder / "out")]) == 0
    return path, folder / "out"


@pytest.mark.slow
def test_the_campaign_writes_a_row_per_run_the_summary_and_the_figures(whole):
    _, out = whole
    rows = table(out)
    assert [row["index"] for row in rows] == ["0", "1", "2", "3"]
    for name in ("summary.md", "figures/histograms.png", "figures/scatter.png", "campaign.toml"):
        assert (out / name).is_file(), name
    if importlib.util.find_spec("pyarrow") is not None:
        import pyarrow.parquet as pq

        assert pq.read_table(out / "runs.parquet").num_rows == 4
    summary = (out / "summary.md").read_text()
    assert "`rms_error_rad < 0.0869`" in summary and "## Metric distributions" in summary
    assert {row["status"] for row in rows} == {"pass", "fail"}  # the bound splits these four runs
    for row in rows:
        passed = row["pass: rms_error_rad < 0.0869"] == "true" and row["pass: no limp-home"] == "true"
        assert row["status"] == ("pass" if passed else "fail")
        # failing runs keep their folder, passing ones do not (no --keep-all)
        assert bool(row["folder"]) == (row["status"] == "fail")
        assert (out / "runs" / f"{int(row['index']):06d}").exists() == (row["status"] == "fail")


@pytest.mark.slow
def test_the_table_holds_every_scalar_metric_of_a_run(whole, tmp_path):
    (run,) = plan_campaign(parse_campaign(campaign_text()), {0})
    metrics = run_in_process(run.scenario, tmp_path, figures=False).metrics
    scalars = {k for k, v in metrics.items() if isinstance(v, int | float) and not isinstance(v, bool)}
    assert scalars - set(INPUT_KEYS) <= set(TOP_METRICS)  # no scalar is left out of the table
    assert set(TOP_METRICS) <= set(metrics)  # nor is a column made up (None in a run without holds)
    assert set(TOP_METRICS) <= set(METRIC_COLUMNS) <= set(table(whole[1])[0])


@pytest.mark.slow
def test_a_run_rerun_alone_gives_the_same_row(whole, tmp_path):
    path, out = whole
    assert main(["campaign", str(path), "--workers", "1", "--only", "3", "--out", str(tmp_path)]) == 0
    campaign = load_campaign(path)
    parameters = {run.index: run.parameters for run in plan_campaign(campaign)}
    (alone,) = read_rows(tmp_path / "runs.csv", parameters)
    assert comparable([alone]) == comparable([read_rows(out / "runs.csv", parameters)[3]])


@pytest.mark.slow
def test_resume_runs_only_the_runs_missing_from_the_table(whole, tmp_path):
    path, out = whole
    campaign = load_campaign(path)
    runs = plan_campaign(campaign)
    parameters = {run.index: run.parameters for run in runs}
    # the first two runs, as a campaign killed after them leaves its table (a row cut short too)
    first = run_campaign(campaign, runs[:2], tmp_path, log=lambda _: None)
    with (tmp_path / "runs.csv").open("a") as file:
        file.write("3,12")
    resumed = run_campaign(campaign, runs, tmp_path, resume=True, log=lambda _: None)
    assert (first.ran, resumed.ran) == (2, 2)
    assert comparable(read_rows(tmp_path / "runs.csv", parameters)) == comparable(
        read_rows(out / "runs.csv", parameters)
    )


@pytest.mark.slow
def test_a_table_is_not_overwritten_nor_resumed_by_another_campaign(whole, tmp_path):
    path, out = whole
    other = write_campaign(tmp_path, bound=0.5)
    assert main(["campaign", str(path), "--out", str(out)]) == 2
    assert main(["campaign", str(other), "--out", str(out), "--resume"]) == 2


def raise_in_run_1(monkeypatch: pytest.MonkeyPatch, error: BaseException) -> None:
    """Run 1 of the campaign raises ``error`` (in this process: the tests run with one worker)."""
    real = execution.run_in_process

    def run_in_process(scenario: Scenario, folder: Path, **kwargs: object) -> RunResult:
        if folder.name == "000001":
            raise error
        return real(scenario, folder, **kwargs)

    monkeypatch.setattr(execution, "run_in_process", run_in_process)


@pytest.mark.slow
def test_a_run_that_raises_is_recorded_with_its_error_and_the_campaign_goes_on(monkeypatch, tmp_path):
    campaign = parse_campaign(campaign_text())
    runs = plan_campaign(campaign, {0, 1, 2})
    raise_in_run_1(monkeypatch, RuntimeError("the plant\nfell over"))
    result = run_campaign(campaign, runs, tmp_path, log=lambda _: None)
    statuses = [(row["index"], row["status"], row["error"]) for row in result.rows]
    assert statuses[1] == (1, "error", "RuntimeError: the plant fell over")
    assert [status for _, status, _ in statuses[::2]] != ["error", "error"]
    assert len(table(tmp_path)) == 3
    assert "## Errors and timeouts (1)" in (tmp_path / "summary.md").read_text()


def test_a_run_past_its_timeout_is_recorded_as_timed_out_with_its_folder(tmp_path):
    campaign = parse_campaign(campaign_text())
    runs = plan_campaign(campaign, {0})
    # a billionth of a second: no run of 200 steps ends within it, on any machine
    (row,) = run_campaign(campaign, runs, tmp_path, timeout_s=1e-9, log=lambda _: None).rows
    assert row["status"] == "timeout"
    assert "exceeded its 1e-09 s timeout" in str(row["error"])
    assert Path(str(row["folder"]), "metrics.json").is_file()


@pytest.mark.slow
def test_an_interrupt_writes_the_table_of_the_runs_that_finished(monkeypatch, tmp_path):
    campaign = parse_campaign(campaign_text())
    runs = plan_campaign(campaign, {0, 1, 2})
    raise_in_run_1(monkeypatch, RunInterruptedError(signal.SIGINT))
    with pytest.raises(RunInterruptedError):
        run_campaign(campaign, runs, tmp_path, log=lambda _: None)
    assert [row["index"] for row in table(tmp_path)] == ["0"]
    assert (tmp_path / "summary.md").is_file()


@pytest.mark.slow
def test_a_broken_pool_stops_the_campaign_keeping_the_rows_that_finished(monkeypatch, tmp_path):
    campaign = parse_campaign(campaign_text())
    runs = plan_campaign(campaign, {0, 1, 2})
    real = execution.execute

    def execute(task: execution.RunTask) -> dict[str, object]:
        if task.run.index == 1:
            raise OSError("worker process died")  # what a pool raises for a job whose worker died
        return real(task)

    monkeypatch.setattr(execution, "execute", execute)
    with pytest.raises(RunError, match=r"OSError: worker process died; the 1 runs that finished"):
        run_campaign(campaign, runs, tmp_path, log=lambda _: None)
    assert [row["index"] for row in table(tmp_path)] == ["0"]


def test_a_missing_dask_is_one_line_naming_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(cluster, "available", lambda: False)
    path = write_campaign(tmp_path)
    assert main(["campaign", str(path), "--scheduler", "local", "--out", str(tmp_path / "o")]) == 2
    assert "pip install 'etv-hil[dask]'" in capsys.readouterr().err
    assert not (tmp_path / "o" / "runs.csv").exists()


@pytest.mark.slow
@pytest.mark.skipif(not cluster.available(), reason="Dask distributed is not installed (etv-hil[dask])")
def test_a_dask_local_cluster_gives_the_same_rows_as_the_local_pool(whole, tmp_path):
    path, out = whole
    argv = ["campaign", str(path), "--scheduler", "local", "--workers", "1", "--only", "0", "--only", "2"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    parameters = {run.index: run.parameters for run in plan_campaign(load_campaign(path))}
    on_dask = read_rows(tmp_path / "runs.csv", parameters)
    local = [row for row in read_rows(out / "runs.csv", parameters) if row["index"] in (0, 2)]
    assert comparable(on_dask) == comparable(local)


def run_folder_files(out: Path) -> dict[str, object]:
    """Every file of the kept run folders by its path under ``out``: its bytes, metrics.json's
    content but for the wall-clock keys (the only ones a rerun may change)."""
    files: dict[str, object] = {}
    for path in sorted((out / "runs").rglob("*")):
        if path.is_file():
            name = str(path.relative_to(out))
            if path.name == "metrics.json":
                metrics = json.loads(path.read_text())
                files[name] = {
                    k: v for k, v in metrics.items() if k not in ("wall_time_s", "realtime_factor")
                }
            else:
                files[name] = path.read_bytes()
    return files


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
def test_a_campaign_gives_the_same_table_and_run_files_on_1_worker_2_and_in_chunks(monkeypatch, tmp_path):
    """Warm pool workers (forked from a server, the compiled loop loaded once each) running runs
    in chunks give what one run after the other in this process gives: the table and every file
    of every run folder, byte for byte (the generated C and the Python fixed point alike)."""
    text = campaign_text().replace("runs = 2", "runs = 3").replace('["fixed", "float"]', '["fixed", "c"]')
    campaign = parse_campaign(text)
    runs = plan_campaign(campaign)
    assert sorted(run.scenario.arith for run in runs) == ["c"] * 3 + ["fixed"] * 3
    parameters = {run.index: run.parameters for run in runs}
    outputs = {}
    for name, workers, chunk in (("one", 1, 1), ("two", 2, 1), ("chunks", 2, 3)):
        monkeypatch.setattr(execution, "chunk_size", lambda tasks, workers, chunk=chunk: chunk)
        result = run_campaign(campaign, runs, tmp_path / name, workers, keep_all=True, log=lambda _: None)
        assert {row["status"] for row in result.rows} <= {"pass", "fail"}
        rows = comparable(read_rows(tmp_path / name / "runs.csv", parameters))
        outputs[name] = (rows, run_folder_files(tmp_path / name))
    assert len(outputs["one"][0]) == 6 and len(outputs["one"][1]) >= 6 * 4  # signals, BLF, metrics, ...
    assert outputs["two"] == outputs["one"]
    assert outputs["chunks"] == outputs["one"]


@pytest.mark.slow
def test_a_c_law_that_does_not_build_is_an_error_row_per_run_on_a_warm_pool_too(monkeypatch, tmp_path):
    """A pool's worker loads the C libraries before its first run: one that fails to build there
    broke the pool (the campaign stopped) where each run says why in its row. The workers see
    this environment of now, not the one their fork server started with."""
    from etv_hil.ecu.files import CACHE_ENVIRONMENT
    from etv_hil.tools.runs.pool import run_unordered

    run_unordered(abs, [-1, -2], 2, lambda *_: None)  # a fork server up, with the environment of before
    monkeypatch.setenv(CACHE_ENVIRONMENT, str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "false")  # found on the PATH; it builds nothing
    text = (
        campaign_text()
        .replace('["fixed", "float"]', '["c"]')
        .replace("duration_s = 0.2", "duration_s = 0.05")
    )
    campaign = parse_campaign(text)
    result = run_campaign(campaign, plan_campaign(campaign), tmp_path / "out", 2, log=lambda _: None)
    assert [row["status"] for row in result.rows] == ["error", "error"]
    assert all("false failed on" in str(row["error"]) for row in result.rows), result.rows


def test_short_runs_go_to_the_workers_in_chunks_long_ones_one_by_one():
    def tasks(runs: int, duration_s: float) -> list[execution.RunTask]:
        text = (
            campaign_text()
            .replace("runs = 2", f"runs = {runs}")
            .replace("duration_s = 0.2", f"duration_s = {duration_s}")
        )
        planned = plan_campaign(parse_campaign(text.replace('"controller.arith" = ["fixed", "float"]', "")))
        return [execution.RunTask(run, None, Path(), (), None, False) for run in planned]  # type: ignore[arg-type]

    assert execution.chunk_size(tasks(40, 5.0), 2) == 1  # issue 23's campaign: a run a task
    assert execution.chunk_size(tasks(200, 0.05), 2) == 10  # 0.5 s of simulated time a task
    assert execution.chunk_size(tasks(20, 0.05), 2) == 1  # no fewer than 8 chunks a worker
    assert execution.chunk_size([], 2) == 1


def test_a_base_scenario_file_is_read_relative_to_the_campaign(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text(
        'duration_s = 0.1\n[reference]\nkind = "step"\nfinal_rad = 0.5\n'
    )
    path = tmp_path / "sub" / "c.toml"
    path.write_text(
        'scenario = "base.toml"\nruns = 2\n[vary]\n"reference.final_rad" = { uniform = [0.4, 0.6] }\n'
    )
    runs = plan_campaign(load_campaign(path))
    assert [run.scenario.duration_s for run in runs] == [0.1, 0.1]
    assert all(0.4 <= run.scenario.reference.angles_rad[-1] <= 0.6 for run in runs)


def test_a_run_folder_scenario_names_the_base_scenario_files_wherever_it_is_read(tmp_path):
    # the shipped pedal scenario reads its reference from pedal.csv beside it
    path = tmp_path / "c.toml"
    path.write_text('scenario = "pedal"\n[vary]\n"sensors.tps_noise_counts" = { uniform = [0.5, 1.0] }\n')
    (run,) = plan_campaign(load_campaign(path))
    assert parse_scenario(run.scenario.text, "elsewhere.toml", tmp_path / "elsewhere") == replace(
        run.scenario, source="elsewhere.toml"
    )


def test_the_docs_example_is_the_shipped_campaign():
    page = (REPOSITORY / "tools" / "docs" / "pages" / "campaigns.md").read_text()
    example = page[page.index("```toml\n") + len("```toml\n") : page.index("```\n")]
    shipped = load_campaign("tolerances")
    documented = parse_campaign(example, shipped.source, shipped.base_dir)
    assert replace(documented, text="") == replace(shipped, text="")


def test_the_progress_off_a_terminal_is_a_line_per_tenth_of_the_runs_with_the_failures():
    stream = io.StringIO()  # no terminal: plain lines
    progress = execution.CampaignProgress(20, stream)
    for index in range(20):
        progress({"status": "fail" if index == 3 else "error" if index == 7 else "pass"})
    lines = stream.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[1].startswith("  4/20 runs, 1 failed, 0 errors or timeouts, ETA ")
    assert lines[-1].startswith("  20/20 runs, 1 failed, 1 errors or timeouts, ETA 00:00:00")


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_on_a_terminal_is_a_bar_with_the_failures():
    stream = _Terminal()
    progress = execution.CampaignProgress(3, stream)
    for status in ("pass", "fail", "timeout"):
        progress({"status": status})
    progress.close()
    assert "3/3 runs, 1 failed, 1 errors or timeouts [" in stream.getvalue().split("\r")[-1]


# --- structured choices, a baseline, requirements judged when measured ------------------------------

PAIRED = """
seed = 3
runs = 2
baseline = {{ "controller.name" = "pid" }}
requirements = ["rms_error_rad_vs_baseline <= {ratio}", "additive_detection_delay_s <= 0.02 when measured"]

[scenario]
duration_s = 0.3
[scenario.reference]
kind = "step"
initial_rad = 0.3
final_rad = 0.6
[scenario.plant]
initial_angle_rad = 0.3

[grid]
"controller.name" = ["fftc", "pid"]

[vary.faults]
choice = [
    [],
    [{{ kind = "actuator_voltage", start_s = {{ uniform = [0.15, 0.2] }}, end_s = 0.28, value = 1.0 }}],
]
"""


def test_a_choice_picks_whole_tables_and_draws_the_numbers_inside_them():
    campaign = parse_campaign(PAIRED.format(ratio=1.1))
    for run in plan_campaign(campaign):
        option = run.parameters["faults"]
        assert option in (0, 1)
        faults = run.scenario.faults
        assert len(faults) == option
        if faults:
            assert 0.15 <= faults[0].start_s <= 0.2 and faults[0].value == 1.0


def test_a_structured_option_whose_draw_can_leave_a_range_is_refused_at_load():
    text = PAIRED.format(ratio=1.1).replace("uniform = [0.15, 0.2]", "uniform = [0.15, 0.4]")
    with pytest.raises(CampaignError, match=r"end_s: expected a finite number > 0\.4"):
        plan_campaign(parse_campaign(text, "p.toml"))


def test_a_requirement_against_the_baseline_needs_one():
    text = PAIRED.format(ratio=1.1).replace('baseline = { "controller.name" = "pid" }\n', "")
    with pytest.raises(
        CampaignError, match=r"requirements\[0\]: rms_error_rad_vs_baseline: the campaign has no baseline"
    ):
        parse_campaign(text, "p.toml")
    wrong = PAIRED.format(ratio=1.1).replace('"controller.name" = "pid" }', '"controller.name" = "pdc" }')
    with pytest.raises(CampaignError, match=r"baseline\.controller\.name: expected a value of \[grid\]"):
        parse_campaign(wrong, "p.toml")


@pytest.mark.slow
def test_each_run_is_judged_against_the_baselines_run_on_its_draw(tmp_path):
    campaign = parse_campaign(PAIRED.format(ratio=1.1))
    result = run_campaign(campaign, plan_campaign(campaign), tmp_path / "out", workers=1, log=lambda _: None)
    rows = {row["index"]: row for row in result.rows}
    assert [rows[i]["status"] for i in (2, 3)] == ["baseline", "baseline"]
    for index in (0, 1):
        row, baseline = rows[index], rows[index + 2]
        assert row["rms_error_rad_vs_baseline"] == pytest.approx(
            row["rms_error_rad"] / baseline["rms_error_rad"]
        )
        assert row["status"] == ("pass" if row["rms_error_rad_vs_baseline"] <= 1.1 else "fail")
    strict = parse_campaign(PAIRED.format(ratio=0.01))
    failed = run_campaign(strict, plan_campaign(strict), tmp_path / "strict", workers=1, log=lambda _: None)
    judged = [row for row in failed.rows if row["status"] != "baseline"]
    assert all(row["status"] == "fail" and row["folder"] for row in judged)  # folders kept to look at


def test_a_requirement_when_measured_passes_a_run_that_did_not_measure_it():
    requirement = parse_requirement("additive_detection_delay_s <= 0.02 when measured")
    assert requirement.passed({"additive_detection_delay_s": None})
    assert requirement.passed({"additive_detection_delay_s": 0.003})
    assert not requirement.passed({"additive_detection_delay_s": 0.03})
    assert not parse_requirement("additive_detection_delay_s <= 0.02").passed(
        {"additive_detection_delay_s": None}
    )


def test_a_fault_detected_exactly_20_ms_after_its_onset_is_detected_within_20_ms():
    from etv_hil.tools.analysis.metrics import _Delays

    time_s = np.arange(1490, 1530) * 0.001  # the recorder's periods, in binary floating point
    fault = time_s >= 1.5
    detected = time_s >= 1.52
    assert float(time_s[30]) - float(time_s[10]) > 0.02  # what a plain difference gives
    delays = _Delays()
    delays.update(time_s, fault, detected)
    assert delays.result() == [0.02]
    assert parse_requirement("additive_detection_delay_s <= 0.02").passed(
        {"additive_detection_delay_s": 0.02}
    )


@pytest.mark.slow
def test_the_bench_campaign_measurement_reruns_in_the_same_folder(tmp_path):
    """`etv-hil bench` twice in one folder failed the second time after 40 s of work."""
    from etv_hil.tools.checks.campaign_speed import campaign_speed

    first = campaign_speed(1, 0.02, tmp_path)
    second = campaign_speed(1, 0.02, tmp_path)
    assert first["runs"] == second["runs"] == 1


@pytest.mark.slow
@pytest.mark.parametrize(
    "tamper",
    [
        "duplicate",
        "beyond the runs",
        "index not a number",
        "seed not a number",
        "metric not a number",
        "pass cell",
        "short row",
    ],
)
def test_resume_refuses_a_tampered_table_in_one_line_before_any_run(whole, tmp_path, capsys, tamper):
    """A tampered runs.csv under --resume gave 4 tracebacks and accepted an out-of-range index and a
    duplicate: every row is checked, and the first bad one named, before anything runs."""
    import shutil

    path, out = whole
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    table = copy / "runs.csv"
    lines = table.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[2].split(",")
    if tamper == "duplicate":
        lines.append(lines[1])
    elif tamper == "beyond the runs":
        lines.append(",".join(["99", *lines[1].split(",")[1:]]))
    elif tamper == "index not a number":
        lines.append(",".join(["x", *lines[1].split(",")[1:]]))
    else:
        column = {"seed not a number": "seed", "metric not a number": "rms_error_rad"}.get(tamper)
        if column is None and tamper == "pass cell":
            column = next(name for name in header if name.startswith("pass: "))
        if column is not None:
            cells[header.index(column)] = "lots"
            lines[2] = ",".join(cells)
        else:
            lines[2] = ",".join(cells[:3])
    table.write_text("\n".join(lines) + "\n")
    capsys.readouterr()
    assert main(["campaign", str(path), "--out", str(copy), "--resume"]) == 2
    captured = capsys.readouterr()
    err = [line for line in captured.err.splitlines() if line.startswith("etv-hil")]
    assert len(err) == 1 and "runs.csv" in err[0] and "--resume" in err[0], err
    assert "Traceback" not in captured.err


def test_a_long_planning_says_how_far_it_is(monkeypatch):
    """runs = 1000000 planned for over an hour before anything ran or printed."""
    from etv_hil.tools.campaigns import sampling

    monkeypatch.setattr(sampling, "PLANNING_PROGRESS_S", 0.0)
    said: list[str] = []
    plan_campaign(parse_campaign(campaign_text()), log=said.append)
    assert said and said[-1].endswith(f"planning, {len(said)} of {len(said)} runs checked")


@pytest.mark.parametrize("peer", ["silent", "garbage"])
def test_a_scheduler_address_that_is_no_dask_scheduler_is_one_line_soon(peer, monkeypatch):
    """--scheduler at a silent listener waited 71 s; at a garbage peer it gave a traceback
    ("Unable to allocate 3.07 EiB")."""
    import socket
    import threading

    from etv_hil.tools.campaigns import cluster

    if not cluster.available():
        pytest.skip("needs Dask distributed")
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 0.5)
    listener = socket.create_server(("127.0.0.1", 0))
    accepted = []

    def serve() -> None:
        with contextlib.suppress(OSError):
            while True:
                connection, _ = listener.accept()
                accepted.append(connection)
                if peer == "garbage":
                    connection.sendall(b"\xff" * 64)

    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    with pytest.raises(RunError, match="--scheduler"), cluster.dask_executor(address, 1):
        pass
    listener.close()
    for connection in accepted:
        connection.close()


def test_a_missing_c_compiler_is_one_line_before_the_first_run(tmp_path, monkeypatch, capsys):
    """It was an error row per run."""
    path = tmp_path / "c.toml"
    path.write_text(
        'seed = 1\nruns = 3\n[scenario]\nduration_s = 0.05\n[scenario.reference]\nkind = "step"\n'
        'final_rad = 0.6\n[scenario.controller]\nname = "fftc"\narith = "c"\n'
    )
    monkeypatch.setenv("CC", "/no/cc")
    assert main(["campaign", str(path), "--workers", "1", "--out", str(tmp_path / "out")]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("etv-hil")]
    assert len(errors) == 1 and 'controller.arith = "c"' in errors[0]
    assert not (tmp_path / "out" / "runs").exists()


def test_the_base_scenarios_own_requirements_judge_every_run_of_the_campaign():
    # The base scenario run alone fails on its requirements; each of its campaign's runs does too.
    own = '[scenario]\nrequirements = ["t90_s < 0.5", "no limp-home"]\n'
    text = campaign_text().replace("[scenario]\n", own)
    campaign = parse_campaign(text, "c.toml")
    assert [r.text for r in campaign.requirements] == ["rms_error_rad < 1.0", "no limp-home", "t90_s < 0.5"]
    broken = text.replace('"t90_s < 0.5"', '"t90_s <"')
    with pytest.raises(CampaignError, match=r"c.toml: scenario: requirements\[0\]"):
        parse_campaign(broken, "c.toml")
