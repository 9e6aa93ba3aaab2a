"""The bending joint q1: a notched flexure bent by an antagonistic pair of tendons.

Model (documented with a figure in ``docs/model.md``):

* The flexure has ``n`` joints; at each joint a triangular notch is cut on the flexion
  side and one on the extension side, each with half-angle ``beta`` (paper: n = 6,
  beta = 7.5 deg). The notch apexes lie on the neutral axis, which acts as the hinge.
* Bending is shared evenly: each joint turns by ``phi = theta / n``. A flexion-side notch
  closes completely at ``phi = 2 beta``, so ``theta_max = 2 n beta`` (90 deg).
* A tendon runs parallel to the axis at distance ``d`` from the neutral axis and crosses
  each notch between two guide points on its faces, at radius ``rho = d / cos(beta)``
  from the hinge. The straight run across one notch is the chord
  ``2 rho sin(beta -+ phi / 2)``: shorter on the flexion side, longer on the extension
  side.

Hence the tendon displacements from straight (both >= 0):

    s_flex(theta) = 2 n rho [sin(beta) - sin(beta - theta / (2 n))]   (pulled in)
    s_ext(theta)  = 2 n rho [sin(beta + theta / (2 n)) - sin(beta)]   (paid out)

``s_flex > s_ext`` for every ``theta > 0`` (sine is concave): the extension motor must pay
out less than the flexion motor pulls in, or the extension tendon goes slack. That is why
the slave's antagonistic map has a flexion/extension ratio.

Both inverses are closed-form; :func:`bend_from_tendons` combines them and reports their
disagreement, which grows with slack, tendon stretch or a slipping spool.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexbridge.common.config import setting
from flexbridge.common.errors import ModelRangeError

# Displacements within this of a stroke end are taken as on it (mm).
_STROKE_SLACK_MM = 1e-9


@dataclass(frozen=True, slots=True)
class BendingGeometry:
    """Geometry of the notched flexure.

    Attributes:
        notches_per_side: number of notch joints ``n`` (paper: 6).
        notch_half_angle_deg: half-angle ``beta`` of each triangular notch (paper: 7.5).
        tendon_offset_mm: distance ``d`` from the neutral axis to each tendon channel.
    """

    notches_per_side: int = setting(6, "notch joints n along the flexure", range=(1, 100))
    notch_half_angle_deg: float = setting(
        7.5, "half-angle beta of each triangular notch", unit="deg", range=(0.1, 44.9)
    )
    tendon_offset_mm: float = setting(
        3.5, "distance d from the neutral axis to each tendon channel", unit="mm", range=(0.1, 50)
    )

    def __post_init__(self) -> None:
        """Reject a flexure the model cannot describe."""
        if not (isinstance(self.notches_per_side, int) and 1 <= self.notches_per_side <= 100):
            raise ValueError(f"notches_per_side = {self.notches_per_side!r}: must be 1 to 100")
        if not (math.isfinite(self.notch_half_angle_deg) and 0 < self.notch_half_angle_deg < 45):
            raise ValueError(
                f"notch_half_angle_deg = {self.notch_half_angle_deg!r}: must be between 0 and 45"
            )
        if not (math.isfinite(self.tendon_offset_mm) and self.tendon_offset_mm > 0):
            raise ValueError(f"tendon_offset_mm = {self.tendon_offset_mm!r}: must be > 0")

    @property
    def half_angle_rad(self) -> float:
        """Notch half-angle ``beta`` in radians."""
        return math.radians(self.notch_half_angle_deg)

    @property
    def max_angle_rad(self) -> float:
        """Bending at which every flexion-side notch is closed: ``2 n beta``."""
        return 2.0 * self.notches_per_side * self.half_angle_rad

    @property
    def guide_radius_mm(self) -> float:
        """Distance ``rho`` from a hinge to the tendon's guide points on a notch face."""
        return self.tendon_offset_mm / math.cos(self.half_angle_rad)

    @property
    def flexion_stroke_mm(self) -> float:
        """Flexion tendon pull from straight to fully bent: ``2 n d tan(beta)``."""
        return flexion_displacement_mm(self.max_angle_rad, self)

    @property
    def extension_stroke_mm(self) -> float:
        """Extension tendon pay-out from straight to fully bent."""
        return extension_displacement_mm(self.max_angle_rad, self)


PAPER_FLEXURE = BendingGeometry()
"""The paper's flexure: 6 notches per side, 7.5 deg half-angle, 90 deg at most."""


@dataclass(frozen=True, slots=True)
class BendEstimate:
    """Bending angle estimated from both tendons.

    Attributes:
        theta_rad: the estimate, the mean of the two single-tendon estimates.
        from_flexion_rad: the angle the flexion tendon alone implies.
        from_extension_rad: the angle the extension tendon alone implies.
        mismatch_rad: ``from_flexion - from_extension``; positive when the extension
            tendon has paid out less than the bend needs (it is stretched or the flexion
            tendon has slack), negative when it has paid out more (it is slack).
    """

    theta_rad: float
    from_flexion_rad: float
    from_extension_rad: float
    mismatch_rad: float


def _check_angle(theta_rad: float, g: BendingGeometry) -> None:
    if not (math.isfinite(theta_rad) and 0.0 <= theta_rad <= g.max_angle_rad):
        raise ModelRangeError(
            f"bending angle = {math.degrees(theta_rad):g} deg: must be between 0 and "
            f"{math.degrees(g.max_angle_rad):g} deg ({g.notches_per_side} notches of "
            f"{2 * g.notch_half_angle_deg:g} deg)"
        )


def flexion_displacement_mm(theta_rad: float, geometry: BendingGeometry = PAPER_FLEXURE) -> float:
    """How far (mm) the flexion tendon is pulled in at bending angle ``theta_rad``."""
    g = geometry
    _check_angle(theta_rad, g)
    n, beta = g.notches_per_side, g.half_angle_rad
    return 2.0 * n * g.guide_radius_mm * (math.sin(beta) - math.sin(beta - theta_rad / (2 * n)))


def extension_displacement_mm(theta_rad: float, geometry: BendingGeometry = PAPER_FLEXURE) -> float:
    """How far (mm) the extension tendon is paid out at bending angle ``theta_rad``."""
    g = geometry
    _check_angle(theta_rad, g)
    n, beta = g.notches_per_side, g.half_angle_rad
    return 2.0 * n * g.guide_radius_mm * (math.sin(beta + theta_rad / (2 * n)) - math.sin(beta))


def _stroke_error(which: str, value: float, stroke: float) -> ModelRangeError:
    return ModelRangeError(
        f"{which} tendon displacement = {value:g} mm: must be between 0 and {stroke:.4f} mm "
        "(straight to fully bent)"
    )


def bend_from_flexion(s_flex_mm: float, geometry: BendingGeometry = PAPER_FLEXURE) -> float:
    """Bending angle (rad) implied by the flexion tendon's pull alone.

    Raises:
        ModelRangeError: the displacement is outside [0, flexion stroke].
    """
    g = geometry
    stroke = g.flexion_stroke_mm
    if not (
        math.isfinite(s_flex_mm) and -_STROKE_SLACK_MM <= s_flex_mm <= stroke + _STROKE_SLACK_MM
    ):
        raise _stroke_error("flexion", s_flex_mm, stroke)
    n, beta = g.notches_per_side, g.half_angle_rad
    x = math.sin(beta) - s_flex_mm / (2.0 * n * g.guide_radius_mm)
    theta = 2.0 * n * (beta - math.asin(min(1.0, max(-1.0, x))))
    return min(g.max_angle_rad, max(0.0, theta))


def bend_from_extension(s_ext_mm: float, geometry: BendingGeometry = PAPER_FLEXURE) -> float:
    """Bending angle (rad) implied by the extension tendon's pay-out alone.

    Raises:
        ModelRangeError: the displacement is outside [0, extension stroke].
    """
    g = geometry
    stroke = g.extension_stroke_mm
    if not (math.isfinite(s_ext_mm) and -_STROKE_SLACK_MM <= s_ext_mm <= stroke + _STROKE_SLACK_MM):
        raise _stroke_error("extension", s_ext_mm, stroke)
    n, beta = g.notches_per_side, g.half_angle_rad
    x = math.sin(beta) + s_ext_mm / (2.0 * n * g.guide_radius_mm)
    theta = 2.0 * n * (math.asin(min(1.0, max(-1.0, x))) - beta)
    return min(g.max_angle_rad, max(0.0, theta))


def bend_from_tendons(
    s_flex_mm: float, s_ext_mm: float, geometry: BendingGeometry = PAPER_FLEXURE
) -> BendEstimate:
    """Bending angle from both tendon displacements, with their disagreement."""
    from_flex = bend_from_flexion(s_flex_mm, geometry)
    from_ext = bend_from_extension(s_ext_mm, geometry)
    return BendEstimate(
        theta_rad=0.5 * (from_flex + from_ext),
        from_flexion_rad=from_flex,
        from_extension_rad=from_ext,
        mismatch_rad=from_flex - from_ext,
    )
