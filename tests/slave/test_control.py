"""The control law's pure parts: limits, the antagonistic map, feed-forward, the PI loop."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.common.kinematics.bending import (
    PAPER_FLEXURE,
    extension_displacement_mm,
    flexion_displacement_mm,
)
from flexbridge.slave import control
from flexbridge.slave.config import AntagonisticSettings, LimitSettings, MotorSettings

LIMITS = control.JointLimits.from_settings(LimitSettings(), (0.0, 0.008))
MID = (0.5, 0.0, 0.004, 0.0)


def test_inside_the_limits_velocities_pass_unchanged() -> None:
    v = (0.2, -0.3, 0.001, 0.4)
    assert control.limit_velocities(MID, v, LIMITS) == (v, (False,) * 4)


def test_at_a_limit_only_the_outward_velocity_is_zeroed() -> None:
    at_top = (math.radians(90), 0.0, 0.0, math.pi)
    v, limited = control.limit_velocities(at_top, (0.2, 0.1, -0.001, 0.1), LIMITS)
    assert v == (0.0, 0.1, 0.0, 0.0)
    assert limited == (True, False, True, True)
    back, limited = control.limit_velocities(at_top, (-0.2, 0.0, 0.001, -0.1), LIMITS)
    assert back == (-0.2, 0.0, 0.001, -0.1)
    assert limited == (False,) * 4


def test_speeds_are_capped_with_their_sign() -> None:
    v, limited = control.limit_velocities(MID, (-10.0, 0.0, 1.0, 0.0), LIMITS)
    assert v == (-1.5, 0.0, 0.002, 0.0)
    assert limited == (True, False, True, False)


@given(st.floats(0.0, math.radians(89.0)))
def test_tendon_slopes_are_the_derivatives_of_the_displacements(theta: float) -> None:
    h = 1e-6
    slope_f, slope_e = control.tendon_slopes(theta, PAPER_FLEXURE)
    num_f = (flexion_displacement_mm(theta + h) - flexion_displacement_mm(theta)) / h
    num_e = (extension_displacement_mm(theta + h) - extension_displacement_mm(theta)) / h
    assert slope_f == pytest.approx(num_f, rel=1e-4)
    assert slope_e == pytest.approx(num_e, rel=1e-4)
    assert slope_e <= slope_f  # extension never pays out more than flexion pulls


def test_antagonistic_rates_without_motion_are_zero_even_with_a_tension_error() -> None:
    assert control.antagonistic_rates(0.5, 0.0, -3.0, PAPER_FLEXURE, AntagonisticSettings()) == (
        0.0,
        0.0,
    )


def test_antagonistic_rates_at_the_pretension_follow_the_geometry() -> None:
    s = AntagonisticSettings()
    theta = 0.6
    at_target = extension_displacement_mm(theta) - s.pretension_mm
    flex, ext = control.antagonistic_rates(theta, 1.0, at_target, PAPER_FLEXURE, s)
    slope_f, slope_e = control.tendon_slopes(theta, PAPER_FLEXURE)
    assert (flex, ext) == pytest.approx((slope_f, slope_e))


def test_a_slack_extension_tendon_is_taken_up_within_the_cap() -> None:
    s = AntagonisticSettings(tension_gain_per_s=5.0, tension_max_mm_s=2.0)
    theta = 0.6
    target = extension_displacement_mm(theta) - s.pretension_mm
    _, slope_e = control.tendon_slopes(theta, PAPER_FLEXURE)
    _, ext = control.antagonistic_rates(theta, 1.0, target + 0.1, PAPER_FLEXURE, s)
    assert ext == pytest.approx(slope_e - 0.5)  # paid out 0.1 mm too much: pay out slower
    _, ext = control.antagonistic_rates(theta, 1.0, target + 5.0, PAPER_FLEXURE, s)
    assert ext == pytest.approx(slope_e - 2.0)  # capped


def test_extension_ratio_scales_the_pay_out() -> None:
    s = AntagonisticSettings(extension_ratio=0.9, tension_gain_per_s=0.0)
    _, ext = control.antagonistic_rates(0.3, 1.0, 0.0, PAPER_FLEXURE, s)
    assert ext == pytest.approx(0.9 * control.tendon_slopes(0.3, PAPER_FLEXURE)[1])


def test_feedforward_duty_from_the_motor_constants() -> None:
    m = MotorSettings()  # 1 mm per output rev, 120:1, 150 rev/s free
    assert control.feedforward_duty(0.0, m, 12.0) == 0.0
    assert control.feedforward_duty(1.0, m, 12.0) == pytest.approx(120 / 150)
    assert control.feedforward_duty(-0.5, m, 12.0) == pytest.approx(-60 / 150)
    assert control.feedforward_duty(0.5, m, 9.0) == pytest.approx(60 / 150 * 12 / 9)  # low VIN
    assert control.feedforward_duty(0.5, m, None) == pytest.approx(60 / 150)
    assert control.feedforward_duty(100.0, m, 12.0) == 1.0


def test_static_duty_is_added_in_the_direction_of_motion() -> None:
    m = MotorSettings(static_duty=0.05)
    assert control.feedforward_duty(-0.5, m, 12.0) == pytest.approx(-60 / 150 - 0.05)


def test_motor_speed_applies_direction_and_cap() -> None:
    assert control.motor_speed(0.5, MotorSettings()) == 400
    assert control.motor_speed(0.5, MotorSettings(direction=-1)) == -400
    assert control.motor_speed(-1.0, MotorSettings(max_speed=600)) == -600


def test_pi_integral_is_clamped_and_cleared_at_rest() -> None:
    pi = control.VelocityPI()
    for _ in range(1000):
        pi, duty = pi.step(100.0, 0.0, 0.01, kp=0.001, ki=0.1, limit=0.3)
    assert pi.integral == 0.3
    assert duty == pytest.approx(0.1 + 0.3)
    pi, duty = pi.step(0.0, 50.0, 0.01, kp=0.001, ki=0.1, limit=0.3)
    assert (pi.integral, duty) == (0.0, 0.0)
