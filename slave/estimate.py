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
from flexbridge.slave.control import tendon_slopes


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


JAW_RATE_STEP_MM = 1e-3
"""The central difference that gives d(theta_total)/d(dL) for the jaw's rate."""


def jaw_rate(
    jaw: GripperPose, slider_m_per_s: float | None, geometry: GripperGeometry
) -> float | None:
    """The jaw angle's rate (rad/s): d(theta_total)/d(dL) times the slider's rate.

    None when the slider's rate is unknown or dL sits at the edge of the linkage's reach
    (no two-sided difference there).
    """
    if slider_m_per_s is None:
        return None
    h = JAW_RATE_STEP_MM
    try:
        ahead = forward(jaw.delta_l_mm + h, geometry).theta_total_rad
        behind = forward(jaw.delta_l_mm - h, geometry).theta_total_rad
    except ModelRangeError:
        return None
    return (ahead - behind) / (2 * h) * slider_m_per_s * 1000.0


def joint_velocities(
    rps: Mapping[str, float], motors: MotorTable, q1_rad: float, bending: BendingGeometry
) -> tuple[float, float, float, float]:
    """q1..q4 velocities (rad/s, rad/s, m/s, rad/s) from every motor's measured shaft speed.

    q1 from the flexion tendon's rate through the tendon's slope at the current bend.
    """
    rate = {
        role: rps[role] / m.transmission.gear_ratio * m.transmission.units_per_output_rev
        for role, m in motors.enabled()
    }
    slope_f, _ = tendon_slopes(q1_rad, bending)
    return (
        rate["flexion"] / slope_f,
        math.radians(rate["head"]),
        rate["gripper"] / 1000.0,
        math.radians(rate["rod"]),
    )


def efforts(
    current_a: Mapping[str, float],
    duty: Mapping[str, float],
    motors: MotorTable,
    bending: BendingGeometry,
) -> tuple[float, ...]:
    """q1..q4 efforts (N m, N m, N, N m) from the sensed currents; () until every one is read.

    q1: the tendons' tension difference times the tendon offset. The others: the motor's
    output torque (the slider's force through the lead), signed by the duty that drives it
    (current sense is unsigned).
    """
    enabled = dict(motors.enabled())
    if any(role not in current_a for role in enabled):
        return ()

    def signed(role: str, value: float) -> float:
        d = duty.get(role, 0.0)
        return 0.0 if d == 0 else math.copysign(value, d)

    def tension(role: str) -> float:
        m = enabled[role]
        radius_m = m.transmission.units_per_output_rev / (2 * math.pi) / 1000.0
        return m.output_torque_nm(current_a[role]) / radius_m

    d_m = bending.tendon_offset_mm / 1000.0
    ext = tension("extension") if "extension" in enabled else 0.0
    return (
        (tension("flexion") - ext) * d_m,
        signed("head", enabled["head"].output_torque_nm(current_a["head"])),
        signed("gripper", slider_force_n(current_a["gripper"], enabled["gripper"])),
        signed("rod", enabled["rod"].output_torque_nm(current_a["rod"])),
    )
