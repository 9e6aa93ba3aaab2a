"""A synthetic camera: the instrument drawn from its joint positions, for the simulated bench.

A vision policy (ACT, Diffusion) refuses a dataset without an image, and the simulated
bench has no camera. This draws what a camera beside the instrument would see, from the
same kinematics the slave reports: the shaft, the bending section (a constant-curvature
arc of ``q1`` in the plane that the rod's rotation ``q4`` turns), the head, and the two
jaws opened by the jaw angle, in the plane the head's rotation ``q2`` turns. A red mark
on the shaft shows the rod's rotation even while the instrument is straight.

The picture is a rendering, not a measurement: the lengths are the paper's where it
gives them (the jaw length, the 10 mm shaft) and round figures elsewhere. It is a pure
function of the joint state, so the same state always gives the same image.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Image = npt.NDArray[np.uint8]
"""An (height, width, 3) RGB image."""

SHAFT_RADIUS_MM = 5.0
"""The 10 mm instrument."""
SHAFT_SHOWN_MM = 55.0
BEND_LENGTH_MM = 20.0
HEAD_LENGTH_MM = 8.0
JAW_LENGTH_MM = 22.3
"""l_j of the paper's Table I."""

BACKGROUND = (28, 30, 38)
SHAFT = (165, 168, 178)
BEND = (80, 135, 215)
HEAD = (200, 202, 210)
JAW = (235, 145, 40)
MARK = (220, 45, 45)


@dataclass(frozen=True, slots=True)
class View:
    """Where the camera looks from: yaw about the vertical, then pitch (degrees)."""

    yaw_deg: float = -35.0
    pitch_deg: float = 22.0
    mm_per_image: float = 118.0
    """The width of the scene, in mm, that fills the image."""


def _rotation(view: View) -> npt.NDArray[np.float64]:
    yaw, pitch = math.radians(view.yaw_deg), math.radians(view.pitch_deg)
    about_y = np.array(
        [[math.cos(yaw), 0.0, math.sin(yaw)], [0.0, 1.0, 0.0], [-math.sin(yaw), 0.0, math.cos(yaw)]]
    )
    about_x = np.array(
        [
            [1.0, 0.0, 0.0],
            [0.0, math.cos(pitch), -math.sin(pitch)],
            [0.0, math.sin(pitch), math.cos(pitch)],
        ]
    )
    rotation: npt.NDArray[np.float64] = about_x @ about_y
    return rotation


def instrument_points(
    bend: float, head: float, rod: float, jaw_angle: float, samples: int = 8
) -> dict[str, npt.NDArray[np.float64]]:
    """The instrument's centre lines in mm (x along the shaft toward the tip, y up).

    Args:
        bend: q1, the distal bending angle (rad).
        head: q2, the head's rotation about its own axis (rad).
        rod: q4, the whole instrument's rotation about the shaft (rad).
        jaw_angle: theta_total, the angle between the jaws (rad).
        samples: points along the bending arc.

    Returns:
        Polylines by part: ``shaft``, ``bend``, ``head``, ``jaw_a``, ``jaw_b`` (each N x 3),
        and ``mark`` (one point on the shaft's surface).
    """
    bend_dir = np.array([0.0, math.cos(rod), math.sin(rod)])  # the bending plane's normal
    x = np.array([1.0, 0.0, 0.0])
    s = np.linspace(0.0, 1.0, samples)
    if abs(bend) < 1e-9:
        arc = np.outer(s * BEND_LENGTH_MM, x)
    else:
        r = BEND_LENGTH_MM / bend
        phi = bend * s
        arc = np.outer(r * np.sin(phi), x) + np.outer(r * (1.0 - np.cos(phi)), bend_dir)
    tangent = math.cos(bend) * x + math.sin(bend) * bend_dir
    in_plane = -math.sin(bend) * x + math.cos(bend) * bend_dir  # perpendicular to the tangent
    out_of_plane = np.cross(tangent, in_plane)
    head_end = arc[-1] + HEAD_LENGTH_MM * tangent
    # the jaws open in the plane of the tangent and the head's rotated normal
    opening = math.cos(head) * in_plane + math.sin(head) * out_of_plane
    half = max(0.0, jaw_angle) / 2.0
    jaw_a = head_end + JAW_LENGTH_MM * (math.cos(half) * tangent + math.sin(half) * opening)
    jaw_b = head_end + JAW_LENGTH_MM * (math.cos(half) * tangent - math.sin(half) * opening)
    mark_at = np.array([-12.0, 0.0, 0.0]) + SHAFT_RADIUS_MM * bend_dir
    return {
        "shaft": np.array([[-SHAFT_SHOWN_MM, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        "bend": arc,
        "head": np.array([arc[-1], head_end]),
        "jaw_a": np.array([head_end, jaw_a]),
        "jaw_b": np.array([head_end, jaw_b]),
        "mark": mark_at[None, :],
    }


def _stroke(
    img: npt.NDArray[np.float64],
    uv: npt.NDArray[np.float64],
    radius: float,
    color: tuple[int, int, int],
) -> None:
    """Paint a thick polyline (pixel coordinates) onto ``img`` in place."""
    h, w = img.shape[:2]
    for a, b in itertools.pairwise(uv):
        lo = np.floor(np.minimum(a, b) - radius - 1).astype(int)
        hi = np.ceil(np.maximum(a, b) + radius + 1).astype(int)
        u0, v0 = max(lo[0], 0), max(lo[1], 0)
        u1, v1 = min(hi[0], w - 1), min(hi[1], h - 1)
        if u0 > u1 or v0 > v1:
            continue
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1) + 0.5, np.arange(v0, v1 + 1) + 0.5)
        d = b - a
        length2 = float(d @ d)
        t = np.zeros_like(uu) if length2 == 0 else ((uu - a[0]) * d[0] + (vv - a[1]) * d[1])
        if length2:
            t = np.clip(t / length2, 0.0, 1.0)
        dist = np.hypot(uu - (a[0] + t * d[0]), vv - (a[1] + t * d[1]))
        # a soft edge of one pixel, so a slow motion changes the image smoothly
        cover = np.clip(radius + 0.5 - dist, 0.0, 1.0)[..., None]
        patch = img[v0 : v1 + 1, u0 : u1 + 1]
        patch[:] = patch * (1.0 - cover) + np.array(color, dtype=np.float64) * cover


def render(
    bend: float,
    head: float,
    rod: float,
    jaw_angle: float,
    *,
    size: tuple[int, int] = (96, 96),
    view: View = View(),
) -> Image:
    """One RGB frame (height, width, 3) of the instrument at this joint state."""
    height, width = size
    rot = _rotation(view)
    scale = width / view.mm_per_image
    centre = np.array([-2.0, 8.0, 0.0])  # mm: the middle of the scene

    def project(p: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float]:
        q = (p - centre) @ rot.T
        uv = np.column_stack((width / 2 + q[:, 0] * scale, height / 2 - q[:, 1] * scale))
        return uv, float(q[:, 2].mean())

    parts = instrument_points(bend, head, rod, jaw_angle)
    img = np.empty((height, width, 3), dtype=np.float64)
    img[:] = BACKGROUND
    mark_uv, mark_depth = project(parts["mark"])
    shaft_uv, shaft_depth = project(parts["shaft"])
    mark_behind = mark_depth < shaft_depth  # toward the viewer is +z
    if mark_behind:
        _stroke(img, np.vstack([mark_uv, mark_uv]), 1.6 * scale, MARK)
    _stroke(img, shaft_uv, SHAFT_RADIUS_MM * scale, SHAFT)
    if not mark_behind:
        _stroke(img, np.vstack([mark_uv, mark_uv]), 1.6 * scale, MARK)
    _stroke(img, project(parts["bend"])[0], SHAFT_RADIUS_MM * 0.9 * scale, BEND)
    _stroke(img, project(parts["head"])[0], SHAFT_RADIUS_MM * 0.8 * scale, HEAD)
    jaws = sorted(("jaw_a", "jaw_b"), key=lambda k: project(parts[k])[1])
    for name in jaws:  # the far jaw first
        _stroke(img, project(parts[name])[0], 1.4 * scale, JAW)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
