"""Figures of a run for the run folder (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def write_figures(table: dict[str, np.ndarray], folder: Path, title: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    time_s = table["time_s"]
    paths = []

    figure, (angle_axis, error_axis) = plt.subplots(
        2, 1, figsize=(10, 6.5), sharex=True, height_ratios=[2, 1]
    )
    angle_axis.plot(time_s, table["reference_rad"], color="0.6", linestyle=":", label="reference (bench)")
    angle_axis.plot(
        time_s, table["requested_rad"], color="k", linestyle="--", label="reference within the clamp"
    )
    angle_axis.plot(time_s, table["target_rad"], color="tab:green", linewidth=0.7, label="target (ECU)")
    angle_axis.plot(time_s, table["true_angle_rad"], color="tab:blue", label="plate angle (true)")
    angle_axis.plot(time_s, table["est_angle_rad"], color="tab:orange", linewidth=0.8, label="ECU estimate")
    angle_axis.set_ylabel("angle [rad]")
    angle_axis.set_title(f"{title}: throttle plate angle tracking")
    angle_axis.legend(loc="upper right", fontsize=8)
    angle_axis.grid(alpha=0.3)
    error_axis.plot(time_s, np.degrees(table["requested_rad"] - table["true_angle_rad"]), color="tab:red")
    error_axis.set_ylabel("tracking error [deg]")
    error_axis.set_xlabel("time [s]")
    error_axis.grid(alpha=0.3)
    figure.tight_layout()
    paths.append(folder / "tracking.png")
    figure.savefig(paths[-1], dpi=110)
    plt.close(figure)

    figure, (duty_axis, current_axis, fault_axis) = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    duty_axis.plot(time_s, table["duty_pct"], color="tab:green", linewidth=0.8)
    duty_axis.set_ylabel("duty [%]")
    duty_axis.set_title(f"{title}: actuation")
    duty_axis.grid(alpha=0.3)
    current_axis.plot(time_s, table["true_current_a"], color="tab:purple", linewidth=0.8, label="true")
    current_axis.plot(time_s, table["measured_current_a"], color="0.5", linewidth=0.5, label="measured")
    current_axis.set_ylabel("motor current [A]")
    current_axis.legend(loc="upper right", fontsize=8)
    current_axis.grid(alpha=0.3)
    fault_axis.plot(time_s, table["equivalent_fault_v"], color="k", label="applied actuator fault")
    fault_axis.plot(time_s, table["est_fault_v"], color="tab:orange", linewidth=0.8, label="ECU estimate")
    fault_axis.set_ylabel("fault [V]")
    fault_axis.set_xlabel("time [s]")
    fault_axis.legend(loc="upper right", fontsize=8)
    fault_axis.grid(alpha=0.3)
    figure.tight_layout()
    paths.append(folder / "actuation.png")
    figure.savefig(paths[-1], dpi=110)
    plt.close(figure)
    return paths


COMPARISON_TRACE_COLUMNS = ("time_s", "requested_rad", "true_angle_rad", "est_fault_v", "equivalent_fault_v")
"""What ``write_comparison_figure`` reads of each run's table."""


def write_comparison_figure(traces: dict[str, dict[str, np.ndarray]], path: Path, title: str) -> Path:
    """One scenario, every controller: the requested angle and each plate angle, each tracking
    error, and each fault estimate against the equivalent fault its own run made.

    ``traces`` maps a controller's label to its table (at least ``COMPARISON_TRACE_COLUMNS``). A
    run whose fault estimate is zero throughout (the PID estimates none) has no line in the fault
    panel. The equivalent fault is drawn per run: with a loss of effectiveness it depends on the
    voltage each controller commands."""
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, (angle_axis, error_axis, fault_axis) = plt.subplots(
        3, 1, figsize=(11, 9), sharex=True, height_ratios=[2, 1.2, 1.2]
    )
    first = next(iter(traces.values()))
    angle_axis.plot(
        first["time_s"], first["requested_rad"], color="k", linestyle="--", linewidth=1.0, label="requested"
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    estimates = 0
    for index, (label, table) in enumerate(traces.items()):
        colour = colours[index % len(colours)]
        time_s = table["time_s"]
        angle_axis.plot(time_s, table["true_angle_rad"], color=colour, linewidth=0.9, label=label)
        error_deg = np.degrees(table["requested_rad"] - table["true_angle_rad"])
        error_axis.plot(time_s, error_deg, color=colour, linewidth=0.7, label=label)
        if not np.any(np.nan_to_num(table["est_fault_v"])):
            continue
        estimates += 1
        fault_axis.plot(
            time_s,
            table["equivalent_fault_v"],
            color=colour,
            linestyle="--",
            linewidth=0.9,
            label=f"{label}: equivalent fault",
        )
        fault_axis.plot(time_s, table["est_fault_v"], color=colour, linewidth=0.7, label=f"{label}: estimate")
    angle_axis.set_ylabel("angle [rad]")
    angle_axis.set_title(f"{title}: requested and plate angle")
    # A step's transient (tens of degrees) would flatten the hold errors (tenths) to a line.
    error_axis.set_yscale("symlog", linthresh=1.0)
    error_axis.set_ylabel("tracking error [deg]\n(log beyond +-1 deg)")
    fault_axis.set_ylabel("fault [V]")
    fault_axis.set_xlabel("time [s]")
    if not estimates:
        fault_axis.text(
            0.5, 0.5, "no controller estimates a fault", ha="center", transform=fault_axis.transAxes
        )
    for axis in (angle_axis, error_axis, fault_axis):
        axis.grid(alpha=0.3)
        if axis.get_legend_handles_labels()[0]:
            axis.legend(loc="upper right", fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
