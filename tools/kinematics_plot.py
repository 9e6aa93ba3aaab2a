"""Figures of the gripper model (matplotlib, from the ``plot`` extra).

matplotlib is imported only here and only when a figure is asked for, so the rest of
flexbridge runs without it; without it, :class:`PlotUnavailableError` names the extra.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flexbridge.common.kinematics.gripper import TABLE_I, GripperGeometry, forward_array
from flexbridge.tools.validate import Report

INSTALL_HINT = "install the plot extra: pip install 'flexbridge[plot]'"


class PlotUnavailableError(RuntimeError):
    """matplotlib is not installed."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotUnavailableError(
            f"plotting needs matplotlib, which is not installed; {INSTALL_HINT}"
        ) from None
    return plt


def _model_curve(geometry: GripperGeometry, lo: float, hi: float) -> Any:
    return forward_array(np.linspace(lo, hi, 400), geometry)


def plot_model(
    path: str | Path,
    geometry: GripperGeometry = TABLE_I,
    delta_l_range_mm: tuple[float, float] | None = None,
) -> Path:
    """theta_total, the tip width W and the force ratio against dL, in three panels."""
    plt = _pyplot()
    lo, hi = delta_l_range_mm or geometry.usable_mm
    pose = _model_curve(geometry, lo, hi)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 8), constrained_layout=True)
    panels = (
        (np.degrees(pose.theta_total_rad), "theta_total [deg]", "jaw opening angle (eq. 13)"),
        (pose.width_mm, "W [mm]", "tip-to-tip width (eq. 17)"),
        (pose.force_ratio, "F_total / F_IN", "grasp-force ratio (eq. 7)"),
    )
    for ax, (y, ylabel, title) in zip(axes, panels, strict=True):
        ax.plot(pose.delta_l_mm, y, color="C0")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("slider displacement dL [mm]")
    fig.suptitle("Scissor-linkage gripper model (paper Sec. III)")
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_validation(path: str | Path, report: Report, geometry: GripperGeometry = TABLE_I) -> Path:
    """Measured angles over the model curve, as in the paper's Fig. 13, with residuals."""
    plt = _pyplot()
    s = report.samples
    finite = np.isfinite(report.model_deg)
    lo = min(float(s.delta_l_mm[finite].min()), 0.0)
    hi = max(float(s.delta_l_mm[finite].max()), lo + 1.0)
    reach_lo, reach_hi = geometry.reach_mm
    pose = _model_curve(geometry, max(lo, reach_lo), min(hi, reach_hi))
    fig, (top, bottom) = plt.subplots(
        2, 1, sharex=True, figsize=(7, 6), height_ratios=(3, 1), constrained_layout=True
    )
    top.plot(pose.delta_l_mm, np.degrees(pose.theta_total_rad), color="k", label="model")
    labels = np.asarray(s.source)
    by_source = {m.source: m for m in report.per_source}
    for k, source in enumerate(dict.fromkeys(s.source)):
        pick = (labels == source) & finite
        m = by_source[source]
        name = f"{source} (n={m.n}, MAE {m.mae_deg:.2f} deg)"
        marker = "os^vD"[k % 5]
        top.scatter(s.delta_l_mm[pick], s.theta_total_deg[pick], s=18, marker=marker, label=name)
        bottom.scatter(
            s.delta_l_mm[pick], (s.theta_total_deg - report.model_deg)[pick], s=12, marker=marker
        )
    top.set_ylabel("theta_total [deg]")
    top.set_title("Kinematic validation: measured against the model")
    top.legend(loc="upper left", fontsize=9)
    top.grid(True, alpha=0.3)
    bottom.axhline(0.0, color="k", linewidth=0.8)
    bottom.set_ylabel("error [deg]")
    bottom.set_xlabel("slider displacement dL [mm]")
    bottom.grid(True, alpha=0.3)
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
