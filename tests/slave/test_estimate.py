"""The estimate: counts -> joints, jaw and forces; encoder health; the quadrature decoder."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest

from flexbridge.common.kinematics.bending import (
    PAPER_FLEXURE,
    extension_displacement_mm,
    flexion_displacement_mm,
)
from flexbridge.common.kinematics.gripper import TABLE_I, forward
from flexbridge.slave.config import MotorSettings, MotorTable, SlaveConfig
from flexbridge.slave.encoders import QuadratureDecoder, quadrature_step
from flexbridge.slave.estimate import estimate, grasp_force_n, slider_force_n

CFG = SlaveConfig()
ZERO = dict.fromkeys(("flexion", "extension", "head", "gripper", "rod"), 0)


def counts_for(motors: MotorTable, travel: dict[str, float]) -> dict[str, int]:
    return {r: round(m.transmission.counts(travel.get(r, 0.0))) for r, m in motors.enabled()}


def test_zero_counts_are_home() -> None:
    est = estimate(ZERO, CFG.motors, PAPER_FLEXURE, TABLE_I)
    assert est.position == (0.0, 0.0, 0.0, 0.0)
    assert est.jaw is not None
    assert est.jaw.theta_total_rad == pytest.approx(forward(0.0).theta_total_rad)


def test_joints_come_back_from_their_counts() -> None:
    theta = math.radians(40)
    s_f, s_e = flexion_displacement_mm(theta), extension_displacement_mm(theta)
    travel = {"flexion": s_f, "extension": s_e, "head": 30.0, "gripper": 4.0, "rod": -45.0}
    est = estimate(counts_for(CFG.motors, travel), CFG.motors, PAPER_FLEXURE, TABLE_I)
    # one count of a tendon is 0.013 mm: the bend comes back to a fraction of a degree
    assert est.position[0] == pytest.approx(theta, abs=math.radians(0.3))
    assert est.position[1] == pytest.approx(math.radians(30.0), abs=1e-3)
    assert est.position[2] == pytest.approx(0.004, abs=1e-6)
    assert est.position[3] == pytest.approx(math.radians(-45.0), abs=1e-3)
    assert est.jaw is not None
    assert est.jaw.delta_l_mm == pytest.approx(4.0, abs=1e-3)


def test_a_tendon_past_straight_is_clamped_not_an_error() -> None:
    counts = {**ZERO, "flexion": -5, "extension": -9}
    est = estimate(counts, CFG.motors, PAPER_FLEXURE, TABLE_I)
    assert est.position[0] == 0.0


def test_without_an_extension_motor_the_bend_comes_from_flexion() -> None:
    motors = dataclasses.replace(CFG.motors, extension=MotorSettings(enabled=False, board=0x13))
    s_f = flexion_displacement_mm(0.5)
    counts = counts_for(motors, {"flexion": s_f})
    est = estimate(counts, motors, PAPER_FLEXURE, TABLE_I)
    assert est.position[0] == pytest.approx(0.5, abs=0.01)
    assert est.bend_mismatch_rad == 0.0


def test_a_slider_beyond_the_linkage_reach_has_no_jaw() -> None:
    counts = {**ZERO, "gripper": round(CFG.motors.gripper.transmission.counts(12.5))}
    assert estimate(counts, CFG.motors, PAPER_FLEXURE, TABLE_I).jaw is None


def test_grasp_force_is_eq7_on_the_slider_force_and_only_while_closing() -> None:
    m = CFG.motors.gripper
    jaw = forward(2.0)
    f_in = slider_force_n(1.1, m)
    # (1.1 A - 0.1 A no load) * 0.0018 N m/A * 120 * 0.6 = 0.1296 N m; lead 1 mm
    assert f_in == pytest.approx(2 * math.pi * 0.1296 / 0.001)
    assert grasp_force_n(1.1, True, jaw, m) == pytest.approx(f_in * jaw.force_ratio)
    assert grasp_force_n(1.1, False, jaw, m) == 0.0
    assert grasp_force_n(0.05, True, jaw, m) == 0.0  # under the no-load current


def test_quadrature_steps() -> None:
    forward_cycle = [0b00, 0b01, 0b11, 0b10, 0b00]
    for a, b in itertools.pairwise(forward_cycle):
        assert quadrature_step(a, b) == 1
        assert quadrature_step(b, a) == -1
    assert quadrature_step(0b01, 0b01) == 0
    assert quadrature_step(0b00, 0b11) is None
    assert quadrature_step(0b01, 0b10) is None


def test_decoder_counts_four_per_cycle_and_counts_missed_edges() -> None:
    dec = QuadratureDecoder()
    levels = [(0, 1), (1, 1), (1, 0), (0, 0)] * 3
    for a, b in levels:
        dec.update(a, b)
    assert dec.count == 12
    for a, b in reversed(levels[:-1]):
        dec.update(a, b)
    dec.update(0, 0)
    assert dec.count == 0
    dec.update(1, 1)  # both lines changed: undecodable
    assert (dec.count, dec.errors) == (0, 1)
