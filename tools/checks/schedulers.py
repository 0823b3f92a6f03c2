"""The ECU's real-time scheduler, chosen by measurement: its own clock or locked to the sensor frame.

``compare_schedulers`` runs one scenario (default: the paper's) in real time across processes,
alternately with the ECU on its own clock (``run_realtime``, the calibration's period) and locked
to each ``TB_Sensors`` frame (``run_locked``), so that both see the same host over the same
minutes. Each run reports what a user of a real-time run cares about: did the ECU go to limp-home,
for what and when, was the host to blame (``tools.runs.processes.host_verdict``: for a
``PositionTimeout``, the ECU's own longest time without a position frame against the timeout),
how well it tracked, false fault detections, and the latency from the sensor frame to the
command. A limp-home the host does not explain is **spurious**: the scheduler's fault, and the one
thing a default must not have.
"""

from __future__ import annotations

import statistics
from pathlib import Path

from etv_hil.tools.runs.processes import run_processes
from etv_hil.tools.runtime.bus import BusSettings
from etv_hil.tools.testbench.scenario import Scenario

SCHEDULERS = {"own-clock": False, "sensor": True}
"""The ECU's real-time schedulers, by name, to ``run_processes``'s ``lock_to_sensor``."""


def measure_run(
    scenario: Scenario, scheduler: str, folder: Path, bus: BusSettings | None
) -> dict[str, object]:
    result = run_processes(scenario, "realtime", folder, lock_to_sensor=SCHEDULERS[scheduler], bus=bus)
    metrics = result.metrics
    host = metrics["host"]
    assert isinstance(host, dict)
    gaps = {name: gap for name, gap in host["max_scheduling_gap_s"].items() if gap is not None}
    processes = metrics["process_statistics"]
    assert isinstance(processes, dict)
    limp = host["limp_home_cause"] is not None
    return {
        "scheduler": scheduler,
        "ecu_scheduler": processes["ECU"]["scheduler"],
        "limp_home_cause": host["limp_home_cause"],
        "limp_home_at_s": host["limp_home_at_s"],
        "limp_home_caused_by_host": host["limp_home_caused_by_host"],
        "spurious_limp_home": limp and not host["limp_home_caused_by_host"],
        "worst_gap_s": max(gaps.values(), default=0.0),
        "worst_gap_process": max(gaps, key=lambda name: gaps[name]) if gaps else None,
        "ecu_max_position_gap_s": host["ecu_max_position_gap_s"],
        "position_timeout_s": host["position_timeout_s"],
        "ecu_deadline_misses": metrics["deadline_misses"],
        "rms_error_rad": metrics["rms_error_rad"],
        "false_detections": metrics["false_detections"],
        "sensor_to_command_p99_s": processes["plant"]["response_latency"]["p99_s"],
        "sensor_to_command_median_s": processes["plant"]["response_latency"]["median_s"],
    }


def summarize(runs: list[dict[str, object]]) -> dict[str, dict[str, object]]:
    summary: dict[str, dict[str, object]] = {}
    for scheduler in SCHEDULERS:
        mine = [run for run in runs if run["scheduler"] == scheduler]
        held = [run for run in mine if run["limp_home_cause"] is None]
        summary[scheduler] = {
            "runs": len(mine),
            "limp_homes": sum(run["limp_home_cause"] is not None for run in mine),
            "limp_homes_caused_by_host": sum(bool(run["limp_home_caused_by_host"]) for run in mine),
            "spurious_limp_homes": sum(bool(run["spurious_limp_home"]) for run in mine),
            "runs_with_position_gaps_below_timeout": sum(
                float(run["ecu_max_position_gap_s"]) <= float(run["position_timeout_s"])  # type: ignore[arg-type]
                for run in mine
            ),
            "median_rms_error_rad_of_runs_held": (
                statistics.median(float(run["rms_error_rad"]) for run in held) if held else None  # type: ignore[arg-type]
            ),
            "false_detections": sum(int(run["false_detections"]) for run in mine),  # type: ignore[call-overload]
            "median_sensor_to_command_p99_s": statistics.median(
                float(run["sensor_to_command_p99_s"])
                for run in mine  # type: ignore[arg-type]
            )
            if mine
            else None,
        }
    return summary


def compare_schedulers(
    scenario: Scenario, runs: int, folder: Path, bus: BusSettings | None = None
) -> dict[str, object]:
    """``runs`` real-time runs of ``scenario`` with each scheduler, alternating."""
    measured = [
        measure_run(scenario, scheduler, folder / f"{scheduler}-{index + 1}", bus)
        for index in range(runs)
        for scheduler in SCHEDULERS
    ]
    return {"scenario": scenario.name, "runs": measured, "summary": summarize(measured)}


def format_comparison(report: dict[str, object]) -> str:
    lines = [f"ECU real-time schedulers on {report['scenario']}, alternating runs:"]
    lines.append(
        f"  {'scheduler':<10} {'limp-home':<34} {'ECU rx gap':>10} {'worst gap':>15} {'RMS':>7} "
        f"{'false':>5} {'p99 s->c':>9}"
    )
    for run in report["runs"]:  # type: ignore[attr-defined]
        if run["limp_home_cause"] is None:
            limp = "none"
        else:
            blame = "host" if run["limp_home_caused_by_host"] else "SPURIOUS"
            limp = f"{run['limp_home_cause']} at {run['limp_home_at_s']:.3f} s ({blame})"
        gap = f"{1e3 * run['worst_gap_s']:.1f} ms {run['worst_gap_process'] or ''}"
        rx_gap = f"{1e3 * run['ecu_max_position_gap_s']:.1f} ms"
        lines.append(
            f"  {run['scheduler']:<10} {limp:<34} {rx_gap:>10} {gap:>15} {run['rms_error_rad']:>7.4f} "
            f"{run['false_detections']:>5} {1e3 * run['sensor_to_command_p99_s']:>7.2f}ms"
        )
    lines.append("  summary:")
    for scheduler, summary in report["summary"].items():  # type: ignore[attr-defined]
        lines.append(
            f"    {scheduler:<10} {summary['limp_homes']}/{summary['runs']} limp-home "
            f"({summary['limp_homes_caused_by_host']} by the host, "
            f"{summary['spurious_limp_homes']} spurious), "
            f"{summary['runs_with_position_gaps_below_timeout']} runs with every position frame "
            "within the timeout, "
            f"{summary['false_detections']} false detections, "
            f"median p99 sensor to command {1e3 * summary['median_sensor_to_command_p99_s']:.2f} ms"
        )
    return "\n".join(lines)
