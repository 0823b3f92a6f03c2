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
