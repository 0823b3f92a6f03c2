"""Campaign throughput for ``etv-hil bench``: one campaign on 1 worker, on 2, and on a Dask
LocalCluster of 2, side by side in one run (the machine is shared; only ratios mean anything). The
bench runs issue 23's campaign, 40 runs of 5 s, with the compiled loop (``arith = "c"``) where
there is a C compiler.

* ``campaign_speedup_2_workers``: wall time on 1 worker over wall time on 2 (goal >= 1.8 on a
  2-core machine);
* ``campaign_realtime_factor_2_workers``: seconds simulated by the whole campaign a second of its
  wall time on 2 workers (goal >= 30);
* ``dask_overhead_per_run_s``: (LocalCluster time - local pool time) / runs, the cluster started
  before the clock (goal <= 5 % of a 5 s run's time); None without Dask's ``distributed``.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from etv_hil.tools.campaigns import cluster
from etv_hil.tools.campaigns.execution import run_campaign
from etv_hil.tools.campaigns.sampling import plan_campaign
from etv_hil.tools.campaigns.spec import parse_campaign

CAMPAIGN = """
name = "bench"
seed = 1
runs = {runs}
requirements = ["no limp-home"]

[scenario]
duration_s = {duration_s}
[scenario.reference]
kind = "step"
initial_rad = 0.3
final_rad = 0.8
time_s = 0.05
[scenario.plant]
profile = "loh2013"
initial_angle_rad = 0.3
[scenario.controller]
name = "fftc"
arith = "{arith}"

[vary]
"plant.overrides.coulomb_friction_nm" = {{ uniform = [0.2, 0.35] }}
"""


def campaign_speed(runs: int, duration_s: float, folder: Path, arith: str = "fixed") -> dict[str, object]:
    """``runs`` runs of ``duration_s`` simulated, the ECU's law in ``arith``, timed from the call
    to ``run_campaign`` to its return (pool start, table and report included, as a user waits)."""
    text = CAMPAIGN.format(runs=runs, duration_s=duration_s, arith=arith)
    campaign = parse_campaign(text, "<bench campaign>")
    planned = plan_campaign(campaign)

    def timed(name: str, workers: int, executor: object = None) -> float:
        previous = folder / name
        if (previous / "runs.csv").is_file() and (previous / "campaign.toml").is_file():
            # the last bench's measurement in this folder: timed afresh, not resumed (a second
            # `etv-hil bench` in one folder failed after 40 s: "holds a campaign's runs.csv")
            shutil.rmtree(previous)
        started = time.perf_counter()
        run_campaign(
            campaign, planned, folder / name, workers, executor, log=lambda _: None, progress=lambda _: None
        )
        return time.perf_counter() - started

    one = timed("1-worker", 1)
    two = timed("2-workers", 2)
    report: dict[str, object] = {
        "runs": runs,
        "run_duration_s": duration_s,
        "arith": arith,
        "wall_s_1_worker": one,
        "wall_s_2_workers": two,
        "campaign_speedup_2_workers": one / two,
        "campaign_realtime_factor_2_workers": runs * duration_s / two,
        "wall_s_dask_local_2_workers": None,
        "dask_overhead_per_run_s": None,
    }
    if cluster.available():
        with cluster.dask_executor("local", 2) as executor:
            dask = timed("dask-local", 2, executor)
        report["wall_s_dask_local_2_workers"] = dask
        report["dask_overhead_per_run_s"] = (dask - two) / runs
    return report
