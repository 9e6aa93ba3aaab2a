"""Figures of the models and of the instrument (matplotlib, from the ``plot`` extra).

matplotlib is imported only here and only when a figure is asked for, so the rest of
flexbridge runs without it; without it, :class:`PlotUnavailableError` names the extra.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexbridge.common.kinematics.body import (
    PAPER_GEOMETRY,
    InstrumentGeometry,
    Shape,
    jaw_tips,
    link_poses,
    shapes,
    world_poses,
)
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


def _solid_faces(shape: Shape, position: Any, rotation: Any) -> list[Any]:
    """The faces (each an (n, 3) array, m) of one solid placed by its link's world pose."""
    if shape.kind == "cylinder":
        length, radius = shape.size[0], shape.size[1] / 2
        a = np.linspace(0.0, 2 * np.pi, 25)
        ring = np.stack([np.zeros_like(a), radius * np.cos(a), radius * np.sin(a)], axis=1)
        ends = [ring + np.array([-length / 2, 0, 0]), ring + np.array([length / 2, 0, 0])]
        faces = [
            np.array([ends[0][i], ends[0][i + 1], ends[1][i + 1], ends[1][i]])
            for i in range(len(a) - 1)
        ]
        faces += [ends[0], ends[1]]
    else:
        hx, hy, hz = (s / 2 for s in shape.size)
        c = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)])
        quads = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))
        faces = [c[list(q)] for q in quads]
    local = _matrix(shape.rotation)
    world = _matrix(rotation)
    center = np.asarray(shape.center)
    return [(world @ (local @ f.T + center[:, None])).T + np.asarray(position) for f in faces]


def _matrix(q: Any) -> Any:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def draw_instrument(
    path: str | Path,
    poses: Sequence[tuple[tuple[float, float, float, float], float]],
    *,
    geometry: InstrumentGeometry = PAPER_GEOMETRY,
    rod_shown_mm: float = 25.0,
) -> Path:
    """The instrument's distal end at each pose (q1..q4, theta_total), one panel each.

    Drawn from the same body as the URDF and the Foxglove scene (``shapes`` placed by
    ``link_poses``); the rod is cut ``rod_shown_mm`` before the flexure. The jaw tips from
    the closed form (``jaw_tips``) are marked, so the picture checks the model too.
    """
    plt = _pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    fig = plt.figure(figsize=(5.0 * len(poses), 5.0), constrained_layout=True)
    cut = (geometry.body.rod_length_mm - rod_shown_mm) * 1e-3
    for k, (q, theta) in enumerate(poses, start=1):
        ax = fig.add_subplot(1, len(poses), k, projection="3d")
        world = world_poses(link_poses(q, theta, geometry))
        x0 = cut * 1e3
        ax.set_xlim(x0, x0 + 80)
        ax.set_ylim(-40, 40)
        ax.set_zlim(-25, 55)
        ax.set_box_aspect((80, 80, 80))
        for whole in shapes(geometry):
            s = whole
            if whole.link == "rod":  # only its last rod_shown_mm
                s = Shape(s.link, s.kind, (cut + rod_shown_mm * 5e-4, 0, 0),
                          (rod_shown_mm * 1e-3, *s.size[1:]), s.color, s.name)  # fmt: skip
            position, rotation = world[s.link]
            faces = _solid_faces(s, position, rotation)
            shade = []
            for f in faces:
                n = np.cross(f[1] - f[0], f[2] - f[0])
                norm = np.linalg.norm(n)
                lit = abs(float(n @ light)) / norm if norm > 0 else 0.5
                rgb = tuple(min(1.0, c * (0.45 + 0.55 * lit)) for c in s.color[:3])
                shade.append((*rgb, s.color[3]))
            ax.add_collection3d(
                Poly3DCollection([f * 1e3 for f in faces], facecolors=shade, linewidths=0)
            )
        for tip in jaw_tips(q, theta, geometry):
            ax.scatter(*(np.asarray(tip) * 1e3), color="crimson", s=14, depthshade=False)
        ax.view_init(elev=18, azim=-68)
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.set_zlabel("z [mm]")
        ax.set_title(
            f"q1 {np.degrees(q[0]):.0f}°, q2 {np.degrees(q[1]):.0f}°, "
            f"q4 {np.degrees(q[3]):.0f}°, jaw {np.degrees(theta):.0f}°",
            fontsize=10,
        )
    fig.suptitle("The instrument from its geometry (red: jaw tips, closed form)")
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
