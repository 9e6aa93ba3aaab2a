"""The instrument's body in 3D: its links, where each one is, and what it looks like.

The chain, from the actuation unit to the jaw tips (``docs/model.md#the-instrument-in-3d``):

* ``base``: the actuation unit's front face, where the rod leaves it; x along the rod
  toward the tip, z up.
* ``rod``: turns by q4 about x (the whole rod, ``q4_rod``).
* ``flexure_0`` .. ``flexure_n``: the notched flexure, a chain of ``n`` hinges one
  notch pitch ``p`` apart, the first and the last half a pitch from the flexure's ends.
  Each hinge is a notch pair on the neutral axis (the bending model's assumption 1) and
  turns by ``q1 / n`` (assumption 2), about -y, so a positive bend lifts the tip toward +z.
  The hinges lie on an arc: the flexure's end is ``p sin(q1/2) / tan(q1/(2n))`` from its
  start, at ``q1 / 2`` to the axis, and points at ``q1`` (the constant-curvature arc as
  ``n`` grows).
* ``head``: turns by q2 about its own axis (``q2_head``), at the flexure's end.
* ``jaw_1``, ``jaw_2``: at the jaw pivot P, ``head_length`` along the head; each turns by
  ``theta_total / 2`` (the scissor model's eq. 12), ``jaw_1`` toward the head's +z.
  ``jaw_1_tip`` and ``jaw_2_tip`` are ``l_j`` along them: the points eq. 17's opening is
  measured between.
* ``slider``: the slider S, ``PS = L0 - dL`` behind P; ``link_b_1`` and ``link_b_2``:
  linkage B from each joint Q to S. Linkage A is rigid with its jaw, and crossed: jaw_1's
  Q lies on the -z side (its A points back at ``theta_0`` below the axis).

Lengths in the poses are metres (the 3D tools' unit); the geometries' are millimetres.
Every function here is pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexbridge.common.config import setting
from flexbridge.common.kinematics.bending import PAPER_FLEXURE, BendingGeometry
from flexbridge.common.kinematics.gripper import TABLE_I, GripperGeometry

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
"""A unit quaternion (x, y, z, w)."""

IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)
HINGE_AXIS: Vec3 = (0.0, -1.0, 0.0)
"""The flexure's hinges and the jaw pivot turn about -y: a positive angle lifts +x to +z."""
ROLL_AXIS: Vec3 = (1.0, 0.0, 0.0)
"""The rod and the head turn about their own axis, x."""


@dataclass(frozen=True, slots=True)
class InstrumentBody:
    """The dimensions the kinematic models do not give (mm).

    The paper gives the outer diameter (10 mm, for standard trocars), the flexure's notches
    (``[bending.geometry]``) and the linkage (``[gripper.geometry]``); the rod's length, the
    notch pitch and the head's length are stand-ins: measure them on your build.

    Attributes:
        diameter_mm: outer diameter of the rod, the flexure and the head.
        rod_length_mm: the rigid rod, from the actuation unit to the flexure.
        notch_pitch_mm: distance between two notch pairs (hinges) of the flexure.
        head_length_mm: from the flexure's end to the jaw pivot P.
    """

    diameter_mm: float = setting(10.0, "outer diameter", unit="mm", range=(1, 50))
    rod_length_mm: float = setting(300.0, "rigid rod length", unit="mm", range=(1, 2000))
    notch_pitch_mm: float = setting(4.0, "flexure hinge spacing", unit="mm", range=(0.1, 100))
    head_length_mm: float = setting(18.0, "flexure end to jaw pivot", unit="mm", range=(0.1, 200))

    def __post_init__(self) -> None:
        """Reject a body that is not one."""
        for name in ("diameter_mm", "rod_length_mm", "notch_pitch_mm", "head_length_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: must be a finite length > 0 mm")

    def problem(self, gripper: GripperGeometry) -> str | None:
        """Why the linkage does not fit in this head, or None."""
        if self.head_length_mm <= gripper.a_mm + gripper.b_mm:
            return (
                f"head_length_mm = {self.head_length_mm:g} must exceed A + B = "
                f"{gripper.a_mm + gripper.b_mm:g} mm: the slider must stay inside the head"
            )
        return None


PAPER_BODY = InstrumentBody()


@dataclass(frozen=True, slots=True)
class InstrumentGeometry:
    """Everything the instrument's poses and solids are built from.

    The body, and the slave's own models of the flexure and the linkage.
    """

    body: InstrumentBody = PAPER_BODY
    bending: BendingGeometry = PAPER_FLEXURE
    gripper: GripperGeometry = TABLE_I


PAPER_GEOMETRY = InstrumentGeometry()
"""The paper's instrument."""


@dataclass(frozen=True, slots=True)
class LinkPose:
    """One link's pose in its parent's frame: the transform parent -> link.

    Attributes:
        link: the link (and its frame).
        parent: the parent link.
        translation: the link's origin in the parent's frame (m).
        rotation: the link's orientation in the parent's frame.
    """

    link: str
    parent: str
    translation: Vec3
    rotation: Quat


def axis_angle(axis: Vec3, angle: float) -> Quat:
    """The rotation by ``angle`` (rad) about the unit ``axis``."""
    s = math.sin(angle / 2.0)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2.0))


def quat_mul(a: Quat, b: Quat) -> Quat:
    """The rotation ``a`` after ``b`` (Hamilton product ``a b``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``v`` turned by ``q``."""
    x, y, z, w = q
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx = y * v[2] - z * v[1]
    cy = z * v[0] - x * v[2]
    cz = x * v[1] - y * v[0]
    return (
        v[0] + 2.0 * (w * cx + y * cz - z * cy),
        v[1] + 2.0 * (w * cy + z * cx - x * cz),
        v[2] + 2.0 * (w * cz + x * cy - y * cx),
    )


def flexure_links(bending: BendingGeometry = PAPER_FLEXURE) -> tuple[str, ...]:
    """``flexure_0`` .. ``flexure_n``."""
    return tuple(f"flexure_{i}" for i in range(bending.notches_per_side + 1))


@dataclass(frozen=True, slots=True)
class Scissor:
    """The linkage's triangle at one jaw angle (mm and rad), from ``theta_total`` alone.

    Attributes:
        theta_jaw_rad: each jaw's angle (eq. 12), ``theta_total / 2``.
        alpha_rad: the angle at P (eq. 12 inverted: ``theta_jaw + theta_0``).
        ps_mm: P to the slider S (the triangle's positive root).
        delta_l_mm: the slider's displacement ``L0 - PS``.
    """

    theta_jaw_rad: float
    alpha_rad: float
    ps_mm: float
    delta_l_mm: float


def scissor(theta_total_rad: float, gripper: GripperGeometry = TABLE_I) -> Scissor:
    """The triangle P-Q-S at ``theta_total_rad`` (any angle the linkage can hold).

    ``PS = A cos(alpha) + sqrt(B^2 - A^2 sin^2(alpha))``: real for every alpha since
    ``B > A``.
    """
    g = gripper
    theta_jaw = theta_total_rad / 2.0
    alpha = theta_jaw + g.theta0_rad
    s = g.a_mm * math.sin(alpha)
    ps = g.a_mm * math.cos(alpha) + math.sqrt(g.b_mm**2 - s * s)
    return Scissor(theta_jaw, alpha, ps, g.l0_mm - ps)


def link_poses(
    q: tuple[float, float, float, float],
    theta_total_rad: float,
    geometry: InstrumentGeometry = PAPER_GEOMETRY,
) -> list[LinkPose]:
    """Every link's pose in its parent's frame, root first (``base`` has none).

    ``q``: measured_js's positions (q1 rad, q2 rad, q3 m, q4 rad); ``theta_total_rad``:
    the angle between the jaws (jaw/measured_js). q3 is not used: the jaws, the slider
    and linkage B all follow from the jaw angle, so they agree with each other whatever
    the estimate.
    """
    body, bending, gripper = geometry.body, geometry.bending, geometry.gripper
    mm = 1e-3
    q1, q2, _q3, q4 = q
    n = bending.notches_per_side
    pitch = body.notch_pitch_mm * mm
    out = [LinkPose("rod", "base", (0.0, 0.0, 0.0), axis_angle(ROLL_AXIS, q4))]
    out.append(LinkPose("flexure_0", "rod", (body.rod_length_mm * mm, 0.0, 0.0), IDENTITY))
    hinge = axis_angle(HINGE_AXIS, q1 / n)
    for i in range(1, n + 1):
        step = pitch / 2.0 if i == 1 else pitch
        out.append(LinkPose(f"flexure_{i}", f"flexure_{i - 1}", (step, 0.0, 0.0), hinge))
    out.append(LinkPose("head", f"flexure_{n}", (pitch / 2.0, 0.0, 0.0), axis_angle(ROLL_AXIS, q2)))
    sc = scissor(theta_total_rad, gripper)
    pivot = body.head_length_mm * mm
    jaw_length = gripper.jaw_length_mm * mm
    for k, sign in ((1, 1.0), (2, -1.0)):
        out.append(
            LinkPose(
                f"jaw_{k}",
                "head",
                (pivot, 0.0, 0.0),
                axis_angle(HINGE_AXIS, sign * sc.theta_jaw_rad),
            )
        )
        out.append(LinkPose(f"jaw_{k}_tip", f"jaw_{k}", (jaw_length, 0.0, 0.0), IDENTITY))
    out.append(LinkPose("slider", "head", (pivot - sc.ps_mm * mm, 0.0, 0.0), IDENTITY))
    a = gripper.a_mm
    for k, sign in ((1, -1.0), (2, 1.0)):  # crossed: jaw_1 (opening to +z) has Q below
        qx, qz = -a * math.cos(sc.alpha_rad), sign * a * math.sin(sc.alpha_rad)
        toward_s = math.atan2(-qz, -sc.ps_mm - qx)  # from Q to S, in the head's x-z plane
        out.append(
            LinkPose(
                f"link_b_{k}",
                "head",
                (pivot + qx * mm, 0.0, qz * mm),
                axis_angle(HINGE_AXIS, toward_s),
            )
        )
    return out


def world_poses(poses: list[LinkPose]) -> dict[str, tuple[Vec3, Quat]]:
    """Each link's pose in ``base`` (position m, orientation), composed down the chain."""
    world: dict[str, tuple[Vec3, Quat]] = {"base": ((0.0, 0.0, 0.0), IDENTITY)}
    for p in poses:
        (px, py, pz), pq = world[p.parent]
        tx, ty, tz = rotate(pq, p.translation)
        world[p.link] = ((px + tx, py + ty, pz + tz), quat_mul(pq, p.rotation))
    return world


def jaw_tips(
    q: tuple[float, float, float, float],
    theta_total_rad: float,
    geometry: InstrumentGeometry = PAPER_GEOMETRY,
) -> tuple[Vec3, Vec3]:
    """The two jaw tips in ``base`` (m), in closed form: the flexure's arc, then the head.

    Independent of :func:`link_poses`' chain: the flexure's end from the sum of its ``n``
    equal turns (a geometric series), the head's frame by Rodrigues' formula.
    """
    body, bending, gripper = geometry.body, geometry.bending, geometry.gripper
    mm = 1e-3
    q1, q2, _q3, q4 = q
    n = bending.notches_per_side
    pitch = body.notch_pitch_mm * mm
    # p/2 + p e^{i phi} + ... + p e^{i (n-1) phi} + p/2 e^{i n phi} = chord e^{i q1 / 2}
    chord = n * pitch if abs(q1) < 1e-12 else pitch * math.sin(q1 / 2) / math.tan(q1 / (2 * n))
    end = (body.rod_length_mm * mm + chord * math.cos(q1 / 2), 0.0, chord * math.sin(q1 / 2))
    d = (math.cos(q1), 0.0, math.sin(q1))  # the head's axis
    up = (-math.sin(q1), 0.0, math.cos(q1))  # the flexure end's z
    # up turned by q2 about d: up cos q2 + (d x up) sin q2, and d x up = -y
    z2 = (up[0] * math.cos(q2), -math.sin(q2), up[2] * math.cos(q2))
    reach = body.head_length_mm * mm
    pivot = tuple(end[i] + reach * d[i] for i in range(3))
    half = theta_total_rad / 2.0
    lj = gripper.jaw_length_mm * mm
    tips = []
    for sign in (1.0, -1.0):
        tip = [
            pivot[i] + lj * (math.cos(half) * d[i] + sign * math.sin(half) * z2[i])
            for i in range(3)
        ]
        # the rod's turn about x
        y, z = tip[1], tip[2]
        tips.append(
            (tip[0], y * math.cos(q4) - z * math.sin(q4), y * math.sin(q4) + z * math.cos(q4))
        )
    return tips[0], tips[1]


@dataclass(frozen=True, slots=True)
class Shape:
    """One solid of a link, in the link's frame (m).

    Attributes:
        link: the link it belongs to.
        kind: ``cylinder`` (axis along x, ``size`` = (length, diameter, diameter)) or
            ``box`` (``size`` = its x, y, z extents).
        center: the solid's centre in the link's frame.
        size: as ``kind`` says.
        color: RGBA, 0..1.
        name: what it is, for a reader.
        rotation: the solid's orientation in the link's frame.
    """

    link: str
    kind: str
    center: Vec3
    size: Vec3
    color: tuple[float, float, float, float]
    name: str
    rotation: Quat = IDENTITY


STEEL = (0.62, 0.64, 0.68, 1.0)
FLEXURE = (0.30, 0.62, 0.86, 1.0)
HEAD = (0.45, 0.47, 0.52, 0.4)
"""See-through, so the linkage inside shows."""
JAW = (0.86, 0.70, 0.25, 1.0)
LINKAGE = (0.20, 0.22, 0.26, 1.0)


def shapes(geometry: InstrumentGeometry = PAPER_GEOMETRY) -> list[Shape]:
    """The solids that draw the instrument, each on its link (the URDF's and the scene's).

    The flexure's segments are cylinders between hinges with a gap of one notch's width
    at the surface, ``D tan(beta)``: the notches, which close on the inner side at full
    bend.
    """
    body, bending, gripper = geometry.body, geometry.bending, geometry.gripper
    mm = 1e-3
    d = body.diameter_mm * mm
    n = bending.notches_per_side
    pitch = body.notch_pitch_mm * mm
    notch = d * math.tan(bending.half_angle_rad)
    out = [
        Shape(
            "rod",
            "cylinder",
            (body.rod_length_mm * mm / 2, 0, 0),
            (body.rod_length_mm * mm, d, d),
            STEEL,
            "rod",
        ),
    ]
    for i in range(n + 1):
        # a notch on each side of a middle segment, on one side of an end one
        start = 0.0 if i == 0 else notch / 2
        end = pitch / 2 if i in (0, n) else pitch - notch / 2
        if i == 0:
            end -= notch / 2
        length = end - start
        out.append(
            Shape(
                f"flexure_{i}",
                "cylinder",
                (start + length / 2, 0, 0),
                (length, d, d),
                FLEXURE,
                f"flexure segment {i}",
            )
        )
    # the head stops short of the pivot, so the jaws' roots show
    head = body.head_length_mm * mm - 2.0 * mm
    out.append(Shape("head", "cylinder", (head / 2, 0, 0), (head, d, d), HEAD, "distal head"))
    lj = gripper.jaw_length_mm * mm
    thick = 1.6 * mm
    width = 0.5 * d
    a_back = -math.sqrt(gripper.a_mm**2 - gripper.offset_mm**2) * mm
    for k, sign in ((1, 1.0), (2, -1.0)):
        # each jaw lies on its own side of its line, the two touch when closed
        out.append(
            Shape(
                f"jaw_{k}",
                "box",
                (lj / 2, 0, sign * thick / 2),
                (lj, width, thick),
                JAW,
                f"jaw {k}",
            )
        )
        # linkage A: rigid with the jaw, back from P to Q at (-sqrt(A^2 - h^2), -+h)
        qz = -sign * gripper.offset_mm * mm
        out.append(
            Shape(
                f"jaw_{k}",
                "box",
                (a_back / 2, 0, qz / 2),
                (gripper.a_mm * mm, width * 0.6, thick),
                LINKAGE,
                f"linkage A {k}",
                axis_angle(HINGE_AXIS, math.atan2(qz, a_back)),
            )
        )
        b = gripper.b_mm * mm
        out.append(
            Shape(
                f"link_b_{k}",
                "box",
                (b / 2, 0, 0),
                (b, width * 0.6, thick),
                LINKAGE,
                f"linkage B {k}",
            )
        )
    out.append(
        Shape("slider", "box", (-1.5 * mm, 0, 0), (3.0 * mm, width, width), LINKAGE, "slider S")
    )
    return out
