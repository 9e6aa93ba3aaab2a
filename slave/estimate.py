"""The estimate each cycle, as pure functions: encoder counts -> joints, jaw and forces.

* q1 from both tendons (:func:`~flexbridge.common.kinematics.bending.bend_from_tendons`),
  or from the flexion tendon alone in the two-board build. Displacements outside a
  tendon's stroke are clamped onto it (a tendon can be a count past straight).
* q2, q4 from the rotation encoders; q3 = dL from the gripper encoder.
* The jaw: dL -> theta_total, theta_jaw and W (paper eqs. 8-17), when dL is within the
  linkage's reach.
* Grasp force (documented in ``docs/model.md``): the gripper motor's sensed current,
  less its no-load current, through the torque constant, the gearbox (ratio and
  efficiency) and the lead screw gives the slider force ``F_IN = 2 pi tau / lead``; eq. 7
  turns it into the grasp force. Quasi-static: valid while the jaws squeeze an object
  (the motor stalled against it, closing), not while they move freely; current sense is
  unsigned, so a force is reported only while the gripper is driven closed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from flexbridge.common.errors import ModelRangeError
from flexbridge.common.kinematics.bending import (
    BendingGeometry,
    bend_from_flexion,
    bend_from_tendons,
)
from flexbridge.common.kinematics.gripper import GripperGeometry, GripperPose, forward
from flexbridge.slave.config import MotorSettings, MotorTable


@dataclass(frozen=True, slots=True)
class Estimate:
    """What the encoders say, in wire units.

    Attributes:
        position: q1..q4 (rad, rad, m, rad).
        travel: each motor role's travel (mm or deg).
        bend_mismatch_rad: flexion-implied minus extension-implied bend (0 with one tendon).
        jaw: the linkage pose at this dL, or None outside the linkage's reach.
    """

    position: tuple[float, float, float, float]
    travel: dict[str, float]
    bend_mismatch_rad: float
    jaw: GripperPose | None


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def estimate(
    counts: Mapping[str, int],
    motors: MotorTable,
    bending: BendingGeometry,
    gripper: GripperGeometry,
) -> Estimate:
    """The joint estimate from every enabled motor's encoder count."""
    travel = {role: m.transmission.travel(counts[role]) for role, m in motors.enabled()}
    s_flex = _clamp(travel["flexion"], 0.0, bending.flexion_stroke_mm)
    if "extension" in travel:
        s_ext = _clamp(travel["extension"], 0.0, bending.extension_stroke_mm)
        bend = bend_from_tendons(s_flex, s_ext, bending)
        theta, mismatch = bend.theta_rad, bend.mismatch_rad
    else:
        theta, mismatch = bend_from_flexion(s_flex, bending), 0.0
    delta_l_mm = travel["gripper"]
    try:
        jaw: GripperPose | None = forward(delta_l_mm, gripper)
    except ModelRangeError:
        jaw = None
    position = (
        theta,
        math.radians(travel["head"]),
        delta_l_mm / 1000.0,
        math.radians(travel["rod"]),
    )
    return Estimate(position, travel, mismatch, jaw)


def slider_force_n(current_a: float, m: MotorSettings) -> float:
    """Slider input force F_IN (N) from the gripper motor current (lead in mm/rev)."""
    lead_m = m.transmission.units_per_output_rev / 1000.0
    return 2 * math.pi * m.output_torque_nm(current_a) / lead_m


def grasp_force_n(
    current_a: float, closing: bool, jaw: GripperPose | None, m: MotorSettings
) -> float:
    """Estimated total grasp force (N): eq. 7 on F_IN; 0 unless driven closed."""
    if not closing or jaw is None:
        return 0.0
    return slider_force_n(current_a, m) * jaw.force_ratio


@dataclass(frozen=True, slots=True)
class EncoderWatch:
    """Per-motor encoder health: how long a driven motor's count has not changed.

    :func:`check_encoder` is the pure step.
    """

    still_s: float = 0.0


def check_encoder(
    watch: EncoderWatch,
    delta_counts: int,
    duty: float,
    dt: float,
    *,
    max_counts_per_s: float,
    stuck_s: float,
    stuck_min_duty: float,
    stalled: bool = False,
) -> tuple[EncoderWatch, str | None]:
    """The next watch state and ``"stuck"`` or ``"jump"`` when the encoder misbehaves.

    A jump is a count change faster than the motor can turn; stuck is a count that does
    not change while the motor is driven above ``stuck_min_duty`` for ``stuck_s`` and is
    not ``stalled`` (drawing stall current: held by an object, as when the jaws grasp).
    """
    if dt > 0 and abs(delta_counts) > max_counts_per_s * dt + 1:
        return EncoderWatch(), "jump"
    if delta_counts != 0 or abs(duty) < stuck_min_duty or stalled:
        return EncoderWatch(), None
    still = watch.still_s + dt
    if still >= stuck_s:
        return EncoderWatch(), "stuck"
    return EncoderWatch(still), None
