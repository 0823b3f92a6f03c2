"""``etv-hil bench --quick`` runs and reports every number (correctness only: tests do not time)."""

from __future__ import annotations

import json

from .conftest import etv_hil


def test_the_quick_benchmark_reports_every_documented_key(tmp_path):
    result = etv_hil(
        "bench", "--quick", "--json", str(tmp_path / "b.json"), "--out", str(tmp_path / "runs"), timeout=300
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
    ):
        assert isinstance(report[key], float) and report[key] >= 0, key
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
