"""The paper's Figures 2-7 from a recorded FFTC run (angle, error, faults, control, speed, weights)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from etv_hil.ecu.model.ts_model import TSModel


def _truth_and_estimate(
    axis: Any, t: Any, truth: Any, color: str, truth_label: str, estimate: Any, symbol: str
) -> None:
    """The plant's truth and the ECU's estimate of it (labelled ``estimate SYMBOL``), one axis."""
    axis.plot(t, truth, color=color, label=truth_label)
    axis.plot(t, estimate, color="tab:orange", linewidth=0.8, label=f"estimate {symbol}".strip())
    axis.legend(loc="upper right", fontsize=8)


def _figure(title: str, ylabel: str):
    figure, axis = plt.subplots(figsize=(9, 4))
    axis.set_title(title)
    axis.set_xlabel("time [s]")
    axis.set_ylabel(ylabel)
    axis.grid(alpha=0.3)
    return figure, axis


def _save(figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def write_paper_figures(table: dict[str, np.ndarray], model: TSModel, folder: Path, label: str) -> list[Path]:
    """Figures 2-7 of the paper for one run; the weights of Fig. 7 are those the ECU computes
    (eq. 26), from the measured angle and the estimated speed."""
    folder.mkdir(parents=True, exist_ok=True)
    t = table["time_s"]
    paths = []

    figure, axis = _figure(f"Fig. 2 - valve angle tracking ({label})", "angle [rad]")
    axis.plot(t, table["reference_rad"], ":", color="0.6", label="reference (paper)")
    axis.plot(t, table["requested_rad"], "--", color="k", label="reference within the ECU's clamp")
    axis.plot(t, table["true_angle_rad"], color="tab:blue", label="plate angle")
    axis.legend(loc="upper right", fontsize=8)
    paths.append(_save(figure, folder / "fig2_angle_tracking.png"))

    figure, axis = _figure(f"Fig. 3 - tracking error ({label})", "error [deg]")
    axis.plot(t, np.degrees(table["requested_rad"] - table["true_angle_rad"]), color="tab:red")
    axis.set_ylim(-3, 3)
    axis.text(
        0.01, 0.95, "clipped at +-3 deg; steps reach +-85 deg", transform=axis.transAxes, fontsize=8, va="top"
    )
    paths.append(_save(figure, folder / "fig3_tracking_error.png"))

    figure, axis = _figure(f"Fig. 4 - actuator fault and its estimate ({label})", "fault [V]")
    _truth_and_estimate(
        axis, t, table["equivalent_fault_v"], "k", "applied fault f", table["est_fault_v"], "f_hat"
    )
    paths.append(_save(figure, folder / "fig4_fault_estimate.png"))

    figure, axis = _figure(f"Fig. 5 - control signal ({label})", "motor voltage [V]")
    axis.plot(t, table["duty_pct"] / 100 * table["supply_voltage_v"], color="tab:green", linewidth=0.8)
    paths.append(_save(figure, folder / "fig5_control_signal.png"))

    figure, axis = _figure(f"Fig. 6 - angular velocity ({label})", "speed [rad/s]")
    _truth_and_estimate(axis, t, table["true_speed_rad_s"], "tab:blue", "true", table["est_speed_rad_s"], "")
    paths.append(_save(figure, folder / "fig6_angular_velocity.png"))

    figure, axis = _figure(f"Fig. 7 - weighting functions mu_i ({label})", "weight")
    measured = 0.5 * (table["tps1_angle_rad"] + table["tps2_angle_rad"]) - model.theta0_rad
    weights = np.array(
        [
            model.memberships(float(z1), float(z2))
            if np.isfinite(z1) and np.isfinite(z2)
            else np.full(4, np.nan)
            for z1, z2 in zip(measured, table["est_speed_rad_s"], strict=True)
        ]
    )
    for rule in range(4):
        axis.plot(t, weights[:, rule], linewidth=0.8, label=f"mu_{rule + 1}")
    axis.set_ylim(-0.05, 1.05)
    axis.legend(loc="upper right", fontsize=8)
    paths.append(_save(figure, folder / "fig7_weighting_functions.png"))
    return paths
