"""The scissor-linkage model against the paper's equations and the relations it must obey."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.common.errors import ModelRangeError
from flexbridge.common.kinematics import (
    TABLE_I,
    GripperGeometry,
    Transmission,
    delta_l_for_theta_total,
    forward,
    forward_array,
    inverse,
    jaw_from_counts,
)

REACH = TABLE_I.reach_mm
USABLE = TABLE_I.usable_mm
in_reach = st.floats(REACH[0], REACH[1], allow_nan=False)
usable_angles = st.floats(0.0, math.pi, allow_nan=False)


def test_theta0_from_h_and_a_matches_table_i() -> None:
    # asin(2.5 / 6.5) = 22.6199 deg; Table I rounds it to 22.6.
    assert math.degrees(TABLE_I.theta0_rad) == pytest.approx(22.61986, abs=1e-5)
    assert round(math.degrees(TABLE_I.theta0_rad), 1) == 22.6


def test_hand_computed_values_at_dl_2mm() -> None:
    """Worked by hand from eqs. 8-17 and 7 with Table I, dL = 2.0 mm.

    PS = 13.6 - 2.0 = 11.6 (eq. 8)
    cos(alpha) = (A^2 + PS^2 - B^2) / (2 A PS) = (42.25 + 134.56 - 64) / 150.8
               = 112.81 / 150.8 = 0.748077 -> alpha = 41.5759 deg (eq. 10)
    theta_jaw = 41.5759 - 22.6199 = 18.9561 deg (eq. 12), theta_total = 37.9121 deg (13)
    sin(alpha) = 0.663382; alpha_B = asin(6.5 * 0.663382 / 8) = asin(0.539000) = 32.6282
    alpha_A = 41.5759 + 32.6282 - 90 = -15.7959 deg (eq. 15)
    W = 2 * 22.3 * sin(18.9561 deg) = 44.6 * 0.324843 = 14.4880 mm (eq. 17)
    F_total/F_IN = 6.5 / 22.3 * cos(-15.7959) * cos(32.6282)
                 = 0.291480 * 0.962241 * 0.842166 = 0.236211 (eq. 7)
    """
    p = forward(2.0)
    assert math.degrees(p.alpha_rad) == pytest.approx(41.5759, abs=2e-4)
    assert math.degrees(p.theta_jaw_rad) == pytest.approx(18.9561, abs=2e-4)
    assert math.degrees(p.theta_total_rad) == pytest.approx(37.9121, abs=2e-4)
    assert math.degrees(p.alpha_b_rad) == pytest.approx(32.6282, abs=2e-4)
    assert math.degrees(p.alpha_a_rad) == pytest.approx(-15.7959, abs=2e-4)
    assert p.width_mm == pytest.approx(14.4880, abs=2e-4)
    assert p.force_ratio == pytest.approx(0.236211, abs=2e-6)


def test_hand_computed_closed_jaw_is_near_dl_zero() -> None:
    # theta_total = 0 -> alpha = theta_0, A sin(theta_0) = h, A cos(theta_0) = sqrt(A^2 - h^2)
    # = 6.0, PS = 6.0 + sqrt(B^2 - h^2) = 6.0 + sqrt(57.75) = 13.599342, dL = 0.000658 mm.
    expected = 13.6 - 6.0 - math.sqrt(57.75)
    assert delta_l_for_theta_total(0.0) == pytest.approx(expected, abs=1e-12)
    assert abs(expected) < 0.001
    assert forward(expected).theta_total_rad == pytest.approx(0.0, abs=1e-9)
    assert forward(expected).width_mm == pytest.approx(0.0, abs=1e-7)


def test_hand_computed_opening_of_90_degrees() -> None:
    # theta_total = 90 -> alpha = 45 + 22.61986 = 67.61986 deg; sin = 0.924679,
    # cos = 0.380750; A sin = 6.010411, A cos = 2.474872,
    # PS = 2.474872 + sqrt(64 - 36.125036) = 2.474872 + 5.279675 = 7.754547,
    # dL = 13.6 - 7.754547 = 5.845453 mm (hand rounding: +-1e-5).
    assert delta_l_for_theta_total(math.radians(90.0)) == pytest.approx(5.845453, abs=1e-5)


@given(in_reach)
def test_triangle_closes(dl: float) -> None:
    """Q lies at distance A from P and B from S: the law of cosines holds (eq. 9)."""
    p = forward(dl)
    g = TABLE_I
    ps = g.l0_mm - dl
    q = (g.a_mm * math.cos(p.alpha_rad), g.a_mm * math.sin(p.alpha_rad))
    assert math.hypot(q[0] - ps, q[1]) == pytest.approx(g.b_mm, abs=1e-9)
    # the angles of the triangle P-Q-S sum to 180 deg: alpha + angle_S + angle_Q
    angle_q = math.pi / 2 - p.alpha_a_rad  # eq. 15 rearranged
    assert p.alpha_rad + p.alpha_b_rad + angle_q == pytest.approx(math.pi, abs=1e-12)
    # law of sines for the angle at S (eq. 14)
    assert math.sin(p.alpha_b_rad) / g.a_mm == pytest.approx(math.sin(p.alpha_rad) / g.b_mm)


@given(in_reach)
def test_symmetry_and_definitions(dl: float) -> None:
    p = forward(dl)
    assert p.theta_total_rad == pytest.approx(2 * p.theta_jaw_rad, abs=1e-15)
    assert p.width_mm == pytest.approx(
        2 * TABLE_I.jaw_length_mm * math.sin(p.theta_jaw_rad), abs=1e-12
    )
    assert 0 <= p.alpha_b_rad <= math.pi / 2


@given(usable_angles)
def test_inverse_of_forward(theta: float) -> None:
    dl = delta_l_for_theta_total(theta)
    assert USABLE[0] - 1e-12 <= dl <= USABLE[1] + 1e-12
    assert forward(dl).theta_total_rad == pytest.approx(theta, abs=1e-9)
    assert inverse(theta).delta_l_mm == dl


@given(st.floats(USABLE[0], USABLE[1]))
def test_forward_of_inverse(dl: float) -> None:
    theta = forward(dl).theta_total_rad
    assert delta_l_for_theta_total(min(max(theta, 0.0), math.pi)) == pytest.approx(dl, abs=1e-9)


def test_opening_is_monotonic_over_the_reach() -> None:
    poses = forward_array(np.linspace(REACH[0], REACH[1], 2001))
    assert np.all(np.diff(poses.theta_total_rad) > 0)


def test_scalar_and_vector_forms_agree() -> None:
    dl = np.linspace(REACH[0], REACH[1], 5001)
    vec = forward_array(dl)
    for i in range(0, len(dl), 7):
        scalar = forward(float(dl[i]))
        row = vec.row(i)
        for name in scalar.__slots__:
            assert getattr(row, name) == pytest.approx(getattr(scalar, name), abs=1e-9), name


@pytest.mark.parametrize("dl", [REACH[0] - 0.01, REACH[1] + 0.01, math.nan, math.inf])
def test_outside_reach_raises_and_states_the_range(dl: float) -> None:
    with pytest.raises(ModelRangeError, match=r"between -0\.9000 and 12\.1000 mm"):
        forward(dl)
    with pytest.raises(ModelRangeError, match=r"between -0\.9000 and 12\.1000 mm"):
        forward_array([0.0, dl, 1.0])


def test_reach_ends_are_degenerate_but_defined() -> None:
    folded = forward(REACH[1])
    assert folded.alpha_rad == pytest.approx(math.pi)
    assert folded.force_ratio == pytest.approx(0.0, abs=1e-6)
    stretched = forward(REACH[0])
    assert stretched.alpha_rad == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("theta_deg", [-0.1, 180.1, math.nan])
def test_inverse_enforces_the_usable_range(theta_deg: float) -> None:
    with pytest.raises(ModelRangeError, match=r"usable range 0 to 180 deg .*dL 0\.0007 to 10\.8"):
        delta_l_for_theta_total(math.radians(theta_deg))


def test_usable_range_ends() -> None:
    lo, hi = TABLE_I.usable_mm
    assert forward(lo).theta_total_rad == pytest.approx(0.0, abs=1e-12)
    assert forward(hi).theta_total_rad == pytest.approx(math.pi, abs=1e-12)
    assert forward(hi).width_mm == pytest.approx(2 * TABLE_I.jaw_length_mm)


def test_other_geometry_changes_the_result() -> None:
    longer_b = GripperGeometry(b_mm=8.5)
    assert forward(2.0, longer_b).theta_total_rad != pytest.approx(forward(2.0).theta_total_rad)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"b_mm": 6.0}, "b_mm = 6.0 must be longer than a_mm"),
        ({"offset_mm": 7.0}, "offset_mm = 7.0 must be shorter"),
        ({"a_mm": -1.0}, "a_mm = -1.0: must be a finite length"),
        ({"l0_mm": 1.0}, "l0_mm = 1.0 must exceed"),
    ],
)
def test_impossible_geometry_is_rejected(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        GripperGeometry(**kwargs)


def test_jaw_from_counts_through_the_transmission() -> None:
    # 12 counts/rev x 120:1 = 1440 counts per output turn; 1 mm per turn.
    t = Transmission(counts_per_motor_rev=12, gear_ratio=120, units_per_output_rev=1.0)
    assert jaw_from_counts(2880, t).delta_l_mm == pytest.approx(2.0)
    assert jaw_from_counts(2880, t).theta_total_rad == pytest.approx(forward(2.0).theta_total_rad)
    with pytest.raises(ModelRangeError):
        jaw_from_counts(1440 * 20, t)
