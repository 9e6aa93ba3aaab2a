"""Dead zone, low-pass and the axis -> joint mapping with its priority logic."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.master.config import MappingSettings
from flexbridge.master.filters import dead_zone, low_pass
from flexbridge.master.mapping import JointMap, joint_velocities

PAPER = [
    JointMap("q1_bend", "ry", 1, 0.5),
    JointMap("q2_head", "rz", 1, 1.0),
    JointMap("q3_slider", "tz", -1, 0.001),
    JointMap("q4_rod", "rx", 1, 1.0),
]


def test_dead_zone_values() -> None:
    assert dead_zone(0.05, 0.1) == 0.0
    assert dead_zone(-0.1, 0.1) == 0.0
    assert dead_zone(0.55, 0.1) == pytest.approx(0.5)
    assert dead_zone(-1.0, 0.1) == -1.0
    assert dead_zone(0.3, 0.0) == 0.3
    with pytest.raises(ValueError, match="dead-zone width"):
        dead_zone(0.5, 1.0)


@given(st.floats(-1, 1), st.floats(0, 0.5))
def test_dead_zone_is_continuous_and_monotonic(x: float, w: float) -> None:
    eps = 1e-7
    assert abs(dead_zone(x + eps, w) - dead_zone(x, w)) <= eps / (1 - w) + 1e-12
    assert dead_zone(min(1.0, x + 0.01), w) >= dead_zone(x, w)
    assert -1.0 <= dead_zone(x, w) <= 1.0


@pytest.mark.parametrize("dt", [0.001, 0.008, 0.016, 0.0333])
def test_low_pass_step_response_is_exact_at_any_interval(dt: float) -> None:
    fc = 4.0
    y, t = 0.0, 0.0
    while t < 0.5:
        y = low_pass(y, 1.0, dt, fc)
        t += dt
        assert y == pytest.approx(1 - math.exp(-2 * math.pi * fc * t), abs=1e-9)


def test_low_pass_with_irregular_intervals_matches_the_analytic_curve() -> None:
    y, t = 0.0, 0.0
    for dt in [0.008, 0.001, 0.020, 0.004, 0.016, 0.0005, 0.030] * 5:
        y = low_pass(y, 0.6, dt, 2.0)
        t += dt
    assert y == pytest.approx(0.6 * (1 - math.exp(-2 * math.pi * 2.0 * t)), abs=1e-9)


def test_release_stops_at_once_and_zero_cutoff_passes_through() -> None:
    assert low_pass(0.8, 0.0, 0.01, 4.0) == 0.0
    assert low_pass(0.2, 0.7, 0.01, 0.0) == 0.7
    assert low_pass(0.2, 0.7, 0.0, 4.0) == 0.2


def test_paper_mapping_all_axes() -> None:
    axes = {"tx": 0.9, "ty": -0.9, "tz": 0.5, "rx": -0.25, "ry": 1.0, "rz": 0.1}
    assert joint_velocities(axes, PAPER, "all") == pytest.approx((0.5, 0.1, -0.0005, -0.25))


@pytest.mark.parametrize(
    ("axes", "expected"),
    [
        ({"ry": 0.4, "rz": 0.3}, (0.2, 0.0, 0.0, 0.0)),
        ({"ry": 0.3, "rz": -0.4}, (0.0, -0.4, 0.0, 0.0)),
        ({"tz": 0.2, "rx": 0.9}, (0.0, 0.0, 0.0, 0.9)),
        ({"tx": 1.0, "ty": 1.0}, (0.0, 0.0, 0.0, 0.0)),  # unmapped axes drive nothing
        ({"tz": 0.5, "ry": 0.5, "rz": 0.5, "rx": 0.5}, (0.0, 0.0, -0.0005, 0.0)),  # tie: gripper
        ({"ry": 0.5, "rz": -0.5, "rx": 0.5}, (0.25, 0.0, 0.0, 0.0)),  # tie: bending next
        ({"rz": 0.5, "rx": -0.5}, (0.0, 0.5, 0.0, 0.0)),  # tie: head before rod
        ({}, (0.0, 0.0, 0.0, 0.0)),
    ],
)
def test_dominant_priority(axes: dict[str, float], expected: tuple[float, ...]) -> None:
    assert joint_velocities(axes, PAPER, "dominant") == pytest.approx(expected)


def test_unknown_priority_is_an_error() -> None:
    with pytest.raises(ValueError, match="priority"):
        joint_velocities({}, PAPER, "loudest")


def test_config_refuses_one_axis_for_two_joints() -> None:
    from flexbridge.common.config import loads
    from flexbridge.common.errors import ConfigError
    from flexbridge.master.config import MasterConfig

    with pytest.raises(ConfigError, match="q2_head and q1_bend both use axis ry"):
        loads(MasterConfig, '[mapping.q2_head]\naxis = "ry"\n')
    with pytest.raises(ConfigError, match=r"buttons\.enable"):
        loads(MasterConfig, '[buttons]\nenable = "middle"\n')
    assert MappingSettings().q3_slider.sign == -1
