"""The notched-flexure bending model."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.common.errors import ModelRangeError
from flexbridge.common.kinematics import (
    PAPER_FLEXURE,
    BendingGeometry,
    bend_from_extension,
    bend_from_flexion,
    bend_from_tendons,
    extension_displacement_mm,
    flexion_displacement_mm,
)

THETA_MAX = PAPER_FLEXURE.max_angle_rad
angles = st.floats(0.0, THETA_MAX)


def test_paper_flexure_bends_90_degrees_at_most() -> None:
    # 6 notches x 2 x 7.5 deg
    assert math.degrees(THETA_MAX) == pytest.approx(90.0)


def test_hand_computed_strokes() -> None:
    # Fully bent, every flexion notch closed: s_flex = 2 n d tan(beta)
    #   = 2 * 6 * 3.5 * tan(7.5 deg) = 42 * 0.131652 = 5.529 mm.
    assert PAPER_FLEXURE.flexion_stroke_mm == pytest.approx(5.52940, abs=1e-4)
    # s_ext = 2 n d / cos(beta) * (sin 15 - sin 7.5) = 42.36272 * 0.128293 = 5.4348 mm.
    assert PAPER_FLEXURE.extension_stroke_mm == pytest.approx(5.43488, abs=1e-4)


def test_half_bent_by_hand() -> None:
    # theta = 45 deg, phi/2 = 3.75 deg per notch face:
    # s_flex = 42.36272 * (sin 7.5 - sin 3.75) = 42.36272 * (0.130526 - 0.065403) = 2.75877
    assert flexion_displacement_mm(math.radians(45)) == pytest.approx(2.75877, abs=1e-4)


def test_straight_means_no_displacement() -> None:
    assert flexion_displacement_mm(0.0) == 0.0
    assert extension_displacement_mm(0.0) == 0.0


@given(angles)
def test_first_order_agrees_with_constant_curvature(theta: float) -> None:
    """For small notches each tendon moves about d * theta, as an arc model says."""
    d = PAPER_FLEXURE.tendon_offset_mm
    assert flexion_displacement_mm(theta) == pytest.approx(d * theta, rel=0.07, abs=1e-12)
    assert extension_displacement_mm(theta) == pytest.approx(d * theta, rel=0.07, abs=1e-12)


@given(st.floats(1e-3, THETA_MAX))
def test_flexion_pulls_more_than_extension_pays_out(theta: float) -> None:
    assert flexion_displacement_mm(theta) > extension_displacement_mm(theta)


@given(angles)
def test_each_inverse_recovers_the_angle(theta: float) -> None:
    assert bend_from_flexion(flexion_displacement_mm(theta)) == pytest.approx(theta, abs=1e-9)
    assert bend_from_extension(extension_displacement_mm(theta)) == pytest.approx(theta, abs=1e-9)
    est = bend_from_tendons(flexion_displacement_mm(theta), extension_displacement_mm(theta))
    assert est.theta_rad == pytest.approx(theta, abs=1e-9)
    assert est.mismatch_rad == pytest.approx(0.0, abs=1e-9)


def test_mismatch_reports_slack() -> None:
    theta = math.radians(40)
    s_f = flexion_displacement_mm(theta)
    slack = bend_from_tendons(s_f, extension_displacement_mm(theta) + 0.2)
    assert slack.mismatch_rad < 0
    assert slack.from_flexion_rad == pytest.approx(theta)


@pytest.mark.parametrize("theta_deg", [-1.0, 90.5, math.nan])
def test_angle_outside_the_flexure_is_rejected(theta_deg: float) -> None:
    with pytest.raises(ModelRangeError, match="between 0 and 90 deg"):
        flexion_displacement_mm(math.radians(theta_deg))


@pytest.mark.parametrize("s", [-0.01, 5.6])
def test_displacement_outside_the_stroke_is_rejected(s: float) -> None:
    with pytest.raises(
        ModelRangeError, match=r"flexion tendon displacement .* between 0 and 5\.5294"
    ):
        bend_from_flexion(s)


def test_geometry_sets_the_limits() -> None:
    g = BendingGeometry(notches_per_side=4, notch_half_angle_deg=10.0, tendon_offset_mm=2.0)
    assert math.degrees(g.max_angle_rad) == pytest.approx(80.0)
    assert g.flexion_stroke_mm == pytest.approx(2 * 4 * 2.0 * math.tan(math.radians(10)))
    with pytest.raises(ValueError, match="notches_per_side"):
        BendingGeometry(notches_per_side=0)
