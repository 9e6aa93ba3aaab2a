"""Filtered axes -> joint velocities, as pure functions (paper Sec. IV-D, Fig. 10).

The paper's mapping is the default: ``tz`` -> q3 gripper, ``rx`` -> q4 rod rotation,
``ry`` -> q1 bending, ``rz`` -> q2 head rotation; each joint has a sign and a maximum
velocity (SI units) in ``master.toml``, and the velocity is ``sign * max * axis``.

Priority (``[mapping] priority``):

* ``dominant`` (default): only the axis with the largest deflection, relative to its own
  full scale (the axes are already normalized), drives its joint; the others send zero.
  A surgeon rarely means to bend and roll at once, and a puck is hard to push along one
  axis only. Ties go to the joint that comes first in :data:`TIE_ORDER`: the gripper
  before bending, head and rod, so that a grasp is never lost to a small twist.
* ``all``: every mapped axis drives its joint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from flexbridge.common.states import JOINT_NAMES

TIE_ORDER = ("q3_slider", "q1_bend", "q2_head", "q4_rod")
"""Which joint wins a tie in dominant mode, first first."""


@dataclass(frozen=True, slots=True)
class JointMap:
    """One joint's input: which axis, which sign, how fast at full deflection (SI)."""

    joint: str
    axis: str
    sign: int
    max_velocity: float


def joint_velocities(
    axes: Mapping[str, float], maps: Sequence[JointMap], priority: str = "dominant"
) -> tuple[float, float, float, float]:
    """q1..q4 velocities (rad/s, rad/s, m/s, rad/s) for filtered, normalized ``axes``."""
    drive = {m.joint: m.sign * m.max_velocity * axes.get(m.axis, 0.0) for m in maps if m.axis}
    if priority == "dominant":
        deflection = {m.joint: abs(axes.get(m.axis, 0.0)) for m in maps if m.axis}
        if deflection and max(deflection.values()) > 0.0:
            top = max(deflection.values())
            winner = next(j for j in TIE_ORDER if deflection.get(j) == top)
            drive = {winner: drive[winner]}
        else:
            drive = {}
    elif priority != "all":
        raise ValueError(f"priority {priority!r}: must be 'dominant' or 'all'")
    v = [drive.get(name, 0.0) + 0.0 for name in JOINT_NAMES]  # + 0.0 turns -0.0 into 0.0
    return v[0], v[1], v[2], v[3]
