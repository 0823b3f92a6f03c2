"""``etv-hil bench --quick`` runs and reports every number (correctness only: tests do not time)."""

from __future__ import annotations

import json

import pytest

from tests.conftest import etv_hil


@pytest.mark.slow
def test_the_quick_benchmark_reports_every_documented_key(tmp_path):
    # 80 s of CPU, but 8.5 min of wall time beside two CPU-bound processes on a loaded 2-core
    # machine: the timeout is a guard against a hang, never a speed check.
    result = etv_hil(
        "bench", "--quick", "--json", str(tmp_path / "b.json"), "--out", str(tmp_path / "runs"), timeout=1800
    )
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "b.json").read_text())
    for key in (
        "lockstep_vs_floor_in_process",
        "realtime_factor_in_process",
        "campaign_speedup_2_workers",
        "lockstep_vs_floor_hub",
        "realtime_deadline_miss_pct",
        "ecu_step_fraction_of_period_fixed",
        "ecu_loop_latency_p99_s",
        "design_time_s",
        "realtime_factor_hub",
        "cli_start_s",
        "ecu_start_s",
        "plant_start_s",
        "hub_start_s",
        "start_load_average_1min",
        "campaign_realtime_factor_2_workers",
    ):
        assert isinstance(report[key], float) and report[key] >= 0, key
    # the user's command's own numbers (metrics.json), the C law's whenever a compiler is there
    assert report["user_run"]["fixed"]["simulated_s"] == 2.0
    for key in ("realtime_factor_in_process_c", "compute_floor_us", "loop_vs_compute_floor"):
        assert report[key] is None or (isinstance(report[key], float) and report[key] > 0), key
    assert set(report["goals"]) >= {"realtime_factor_in_process_c", "loop_vs_compute_floor", "cli_start_s"}
    assert {"ecu_start_s", "plant_start_s", "hub_start_s"} <= set(report["goals"])
    # a difference of two wall times, negative when the cluster beats the pool (whose worker start
    # is on its clock); None without Dask
    overhead = report["dask_overhead_per_run_s"]
    assert overhead is None or isinstance(overhead, float)
    for law in ("fftc_float", "fftc_fixed", "pid"):
        assert report["control_task"][law]["p99_s"] >= report["control_task"][law]["median_s"] > 0
    # the generated C's row is there whenever a compiler is (None without one)
    c_fraction = report["ecu_step_fraction_of_period_c"]
    assert c_fraction is None or (isinstance(c_fraction, float) and c_fraction > 0)
    assert set(report["realtime"]["cpu_fraction_of_core"]) == {"hub", "ECU", "plant"}
    assert "goals:" in result.stdout
    # XCP's DAQ beside the control step: each case timed, its DAQ frames counted
    daq = report["xcp_daq"]
    assert daq["none"]["daq_frames_per_s"] == 0
    for case in ("classic_5_at_1ms_20_at_10ms", "fd_20_at_1ms"):
        assert (
            daq[case]["daq_frames_per_s"] > 0 and daq[case]["bus_load_worst_pct"] > daq[case]["bus_load_pct"]
        )
        assert daq[case]["step_p99_s"] >= daq[case]["step_median_s"] > 0
    assert "XCP DAQ fd_20_at_1ms" in result.stdout


@pytest.mark.slow
def test_the_scheduler_comparison_runs_each_scheduler_and_judges_each_limp_home(tmp_path):
    from etv_hil.tools.checks.schedulers import SCHEDULERS, compare_schedulers, format_comparison

    from tests.conftest import step_scenario

    report = compare_schedulers(step_scenario(final_rad=0.6, duration_s=0.5), 1, tmp_path)
    runs = report["runs"]
    assert [run["scheduler"] for run in runs] == list(SCHEDULERS)
    for run in runs:
        limp = run["limp_home_cause"] is not None
        assert run["spurious_limp_home"] == (limp and not run["limp_home_caused_by_host"])
        assert run["ecu_max_position_gap_s"] > 0 and run["sensor_to_command_p99_s"] > 0
    assert [run["ecu_scheduler"] for run in runs] == [
        "realtime (own clock)",
        "realtime (locked to TB_Sensors)",
    ]
    for scheduler, summary in report["summary"].items():
        assert summary["runs"] == 1, scheduler
        assert summary["spurious_limp_homes"] <= summary["limp_homes"] <= 1
    text = format_comparison(report)
    assert "own-clock" in text and "sensor" in text and "spurious" in text
