"""The scissor-linkage gripper model of the paper (Sec. III, eqs. 7-17, Table I).

Half of the symmetric linkage is a triangle P-Q-S: the jaw pivot P, the joint Q between
linkage A (on the jaw, length ``A``) and linkage B (length ``B``), and the slider point S
at distance ``PS = L0 - dL`` from the pivot. Pushing the wire (``dL > 0``) moves S toward
P, which opens the jaws.

Units: lengths in millimetres, angles in radians, as the field names say. The scalar
functions use :mod:`math`; the ``*_array`` functions are the same equations in numpy and
agree with the scalar ones to 1e-9.

Ranges (derived from the geometry, see ``docs/model.md``):

* geometric reach: the triangle closes for ``B - A <= PS <= A + B``, that is
  ``L0 - (A + B) <= dL <= L0 - (B - A)`` ([-0.9, 12.1] mm with Table I). The forward
  model is defined on the whole reach and raises :class:`ModelRangeError` outside it.
* usable range: from the closed jaw (``theta_total = 0``, ``dL = 0.00066`` mm with
  Table I) to each jaw perpendicular to the axis (``theta_total = 180 deg``, ``dL =
  10.81`` mm), where the tip width peaks and beyond which the mechanism folds back. The
  inverse model is enforced on this range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from flexbridge.common.config import setting
from flexbridge.common.errors import ModelRangeError
from flexbridge.common.kinematics.transmission import Transmission

FloatArray = npt.NDArray[np.float64]

# Rounding slack at the ends of the reach: law-of-cosines arguments that leave [-1, 1]
# by less than this are clipped instead of rejected.
_ACOS_SLACK = 1e-12
# How far (mm) outside the reach a value may lie and still be treated as on its edge.
_REACH_SLACK_MM = 1e-9

USABLE_THETA_TOTAL_MAX_RAD = math.pi
"""Widest usable opening: each jaw at 90 deg, where the tip width ``2 l_j`` peaks."""


@dataclass(frozen=True, slots=True)
class GripperGeometry:
    """Geometry of the scissor linkage, Table I of the paper by default (mm).

    Attributes:
        a_mm: length of linkage A, pivot P to joint Q.
        b_mm: length of linkage B, joint Q to slider S; must exceed ``a_mm`` so that the
            angle at S stays acute and the jaw angle is monotonic in dL.
        jaw_length_mm: jaw length ``l_j``, pivot to tip.
        offset_mm: offset distance ``h``; sets the jaw offset angle ``theta_0``.
        l0_mm: initial pivot-to-slider distance ``L0`` (at ``dL = 0``).
    """

    a_mm: float = setting(6.50, "linkage A length, pivot P to joint Q", unit="mm", range=(0.1, 100))
    b_mm: float = setting(
        8.00, "linkage B length, joint Q to slider S", unit="mm", range=(0.1, 100)
    )
    jaw_length_mm: float = setting(
        22.3, "jaw length l_j, pivot to tip", unit="mm", range=(0.1, 200)
    )
    offset_mm: float = setting(
        2.5, "offset distance h (theta_0 = asin(h/A))", unit="mm", range=(0.0, 100)
    )
    l0_mm: float = setting(
        13.6, "pivot-to-slider distance L0 at dL = 0", unit="mm", range=(0.1, 200)
    )
    theta0_rad: float = field(init=False)

    def __post_init__(self) -> None:
        """Check the geometry is a linkage the model describes, and derive ``theta_0``."""
        for name in ("a_mm", "b_mm", "jaw_length_mm", "l0_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: must be a finite length > 0 mm")
        if not (math.isfinite(self.offset_mm) and self.offset_mm >= 0):
            raise ValueError(f"offset_mm = {self.offset_mm!r}: must be a finite length >= 0 mm")
        if not self.b_mm > self.a_mm:
            raise ValueError(
                f"b_mm = {self.b_mm} must be longer than a_mm = {self.a_mm}: with B <= A the "
                "angle at the slider is not unique and the jaw angle is not monotonic in dL"
            )
        if not self.offset_mm < self.a_mm:
            raise ValueError(
                f"offset_mm = {self.offset_mm} must be shorter than a_mm = {self.a_mm} "
                "(theta_0 = asin(h / A), eq. 11)"
            )
        if not self.l0_mm > self.b_mm - self.a_mm:
            raise ValueError(
                f"l0_mm = {self.l0_mm} must exceed b_mm - a_mm = {self.b_mm - self.a_mm}: "
                "the linkage cannot close at dL = 0"
            )
        object.__setattr__(self, "theta0_rad", math.asin(self.offset_mm / self.a_mm))

    @property
    def reach_mm(self) -> tuple[float, float]:
        """The dL range (mm) over which the triangle P-Q-S closes."""
        return (self.l0_mm - (self.a_mm + self.b_mm), self.l0_mm - (self.b_mm - self.a_mm))

    @property
    def usable_mm(self) -> tuple[float, float]:
        """The dL range (mm) from the closed jaw to the widest usable opening."""
        return (
            delta_l_for_theta_total(0.0, self),
            delta_l_for_theta_total(USABLE_THETA_TOTAL_MAX_RAD, self),
        )


TABLE_I = GripperGeometry()
"""The paper's prototype (Table I)."""


@dataclass(frozen=True, slots=True)
class GripperPose:
    """Everything the forward model gives for one slider displacement.

    Attributes:
        delta_l_mm: slider displacement dL (mm), positive when the wire is pushed.
        alpha_rad: angle at the pivot P in triangle P-Q-S (eq. 10).
        theta_jaw_rad: angle of one jaw from the closed position (eq. 12).
        theta_total_rad: angle between the jaws (eq. 13).
        width_mm: tip-to-tip opening W (eq. 17).
        alpha_a_rad: force-transmission angle of linkage A (eq. 15).
        alpha_b_rad: force-transmission angle of linkage B, the angle at S (eq. 14).
        force_ratio: grasp force over input force, ``F_total / F_IN`` (eq. 7).
    """

    delta_l_mm: float
    alpha_rad: float
    theta_jaw_rad: float
    theta_total_rad: float
    width_mm: float
    alpha_a_rad: float
    alpha_b_rad: float
    force_ratio: float


@dataclass(frozen=True, slots=True)
class GripperPoseArray:
    """The forward model over an array of displacements; fields as :class:`GripperPose`."""

    delta_l_mm: FloatArray
    alpha_rad: FloatArray
    theta_jaw_rad: FloatArray
    theta_total_rad: FloatArray
    width_mm: FloatArray
    alpha_a_rad: FloatArray
    alpha_b_rad: FloatArray
    force_ratio: FloatArray

    def __len__(self) -> int:
        """Number of displacements evaluated."""
        return int(self.delta_l_mm.shape[0])

    def row(self, i: int) -> GripperPose:
        """One evaluation as a scalar :class:`GripperPose`."""
        return GripperPose(
            delta_l_mm=float(self.delta_l_mm[i]),
            alpha_rad=float(self.alpha_rad[i]),
            theta_jaw_rad=float(self.theta_jaw_rad[i]),
            theta_total_rad=float(self.theta_total_rad[i]),
            width_mm=float(self.width_mm[i]),
            alpha_a_rad=float(self.alpha_a_rad[i]),
            alpha_b_rad=float(self.alpha_b_rad[i]),
            force_ratio=float(self.force_ratio[i]),
        )


def _reach_error(geometry: GripperGeometry, what: str) -> ModelRangeError:
    lo, hi = geometry.reach_mm
    return ModelRangeError(
        f"{what}: outside the linkage's geometric reach; dL must be between "
        f"{lo:.4f} and {hi:.4f} mm (the triangle P-Q-S does not close beyond)"
    )


def forward(delta_l_mm: float, geometry: GripperGeometry = TABLE_I) -> GripperPose:
    """Evaluate the jaw angles, tip width and force ratio at one slider displacement.

    Args:
        delta_l_mm: slider displacement dL in mm, within ``geometry.reach_mm``.
        geometry: linkage dimensions; Table I by default.

    Returns:
        The :class:`GripperPose` at ``delta_l_mm``.

    Raises:
        ModelRangeError: ``delta_l_mm`` is not finite or outside the geometric reach.
    """
    g = geometry
    if not math.isfinite(delta_l_mm):
        raise _reach_error(g, f"dL = {delta_l_mm!r} mm")
    lo, hi = g.reach_mm
    if not lo - _REACH_SLACK_MM <= delta_l_mm <= hi + _REACH_SLACK_MM:
        raise _reach_error(g, f"dL = {delta_l_mm:g} mm")
    ps = g.l0_mm - delta_l_mm  # eq. 8
    cos_alpha = (g.b_mm**2 - g.a_mm**2 - ps**2) / (-2.0 * g.a_mm * ps)  # eq. 10
    alpha = math.acos(min(1.0, max(-1.0, cos_alpha)))
    theta_jaw = alpha - g.theta0_rad  # eq. 12
    theta_total = 2.0 * theta_jaw  # eq. 13
    alpha_b = math.asin(g.a_mm * math.sin(alpha) / g.b_mm)  # eq. 14
    alpha_a = alpha + alpha_b - math.pi / 2.0  # eq. 15
    width = 2.0 * g.jaw_length_mm * math.sin(theta_total / 2.0)  # eq. 17
    ratio = g.a_mm / g.jaw_length_mm * math.cos(alpha_a) * math.cos(alpha_b)  # eq. 7
    # the fields in their order: dL, alpha, theta_jaw, theta_total, W, alpha_A, alpha_B, ratio
    return GripperPose(
        float(delta_l_mm), alpha, theta_jaw, theta_total, width, alpha_a, alpha_b, ratio
    )


def forward_array(
    delta_l_mm: npt.ArrayLike, geometry: GripperGeometry = TABLE_I
) -> GripperPoseArray:
    """Vectorized :func:`forward`: the same equations over a 1-D array of displacements.

    Raises:
        ModelRangeError: any displacement is not finite or outside the geometric reach;
            the message names the first offending value.
    """
    g = geometry
    dl = np.atleast_1d(np.asarray(delta_l_mm, dtype=np.float64))
    if dl.ndim != 1:
        raise ValueError(f"delta_l_mm must be one-dimensional, got shape {dl.shape}")
    lo, hi = g.reach_mm
    bad = ~np.isfinite(dl) | (dl < lo - _REACH_SLACK_MM) | (dl > hi + _REACH_SLACK_MM)
    if bad.any():
        first = float(dl[np.argmax(bad)])
        raise _reach_error(g, f"{int(bad.sum())} value(s), first dL = {first:g} mm")
    ps = g.l0_mm - dl
    cos_alpha = (g.b_mm**2 - g.a_mm**2 - ps**2) / (-2.0 * g.a_mm * ps)
    alpha = np.arccos(np.clip(cos_alpha, -1.0, 1.0))
    theta_jaw = alpha - g.theta0_rad
    theta_total = 2.0 * theta_jaw
    alpha_b = np.arcsin(g.a_mm * np.sin(alpha) / g.b_mm)
    alpha_a = alpha + alpha_b - np.pi / 2.0
    width = 2.0 * g.jaw_length_mm * np.sin(theta_total / 2.0)
    ratio = g.a_mm / g.jaw_length_mm * np.cos(alpha_a) * np.cos(alpha_b)
    return GripperPoseArray(dl, alpha, theta_jaw, theta_total, width, alpha_a, alpha_b, ratio)


def delta_l_for_theta_total(theta_total_rad: float, geometry: GripperGeometry = TABLE_I) -> float:
    """Invert eq. 13 and the law of cosines: the dL (mm) that gives ``theta_total_rad``.

    From ``alpha = theta_total / 2 + theta_0`` the triangle gives
    ``PS = A cos(alpha) + sqrt(B^2 - A^2 sin^2(alpha))`` (the positive root; the other is
    negative because ``B > A``), and ``dL = L0 - PS``.

    Raises:
        ModelRangeError: ``theta_total_rad`` outside the usable range [0, pi].
    """
    g = geometry
    if not (
        math.isfinite(theta_total_rad) and 0.0 <= theta_total_rad <= USABLE_THETA_TOTAL_MAX_RAD
    ):
        lo, hi = _closed_form_delta_l(0.0, g), _closed_form_delta_l(USABLE_THETA_TOTAL_MAX_RAD, g)
        raise ModelRangeError(
            f"theta_total = {math.degrees(theta_total_rad):g} deg: outside the usable range "
            f"0 to {math.degrees(USABLE_THETA_TOTAL_MAX_RAD):g} deg (closed jaw to each jaw "
            f"perpendicular to the axis; dL {lo:.4f} to {hi:.4f} mm)"
        )
    return _closed_form_delta_l(theta_total_rad, g)


def _closed_form_delta_l(theta_total_rad: float, g: GripperGeometry) -> float:
    alpha = theta_total_rad / 2.0 + g.theta0_rad
    s = g.a_mm * math.sin(alpha)
    ps = g.a_mm * math.cos(alpha) + math.sqrt(g.b_mm**2 - s * s)
    return g.l0_mm - ps


def inverse(theta_total_rad: float, geometry: GripperGeometry = TABLE_I) -> GripperPose:
    """The full pose at the displacement that gives ``theta_total_rad``."""
    return forward(delta_l_for_theta_total(theta_total_rad, geometry), geometry)


def jaw_from_counts(
    counts: int | float, transmission: Transmission, geometry: GripperGeometry = TABLE_I
) -> GripperPose:
    """The jaw estimate from the gripper motor's encoder: counts -> dL -> pose.

    Raises:
        ModelRangeError: the counts map to a dL outside the linkage's reach, which means
            the encoder or its zero is wrong, not that the jaws are somewhere odd.
    """
    return forward(transmission.travel(counts), geometry)
