"""The velocity estimate: a rate from the times of encoder edges, never counts per tick."""

from __future__ import annotations

import math

import pytest

from flexbridge.slave.velocity import EdgeRate, RateWindow
from tests.slave.rig import Rig

W = RateWindow(counts=4, window_s=0.010, stop_s=0.300)


def feed(rate: EdgeRate, counts_per_s: float, seconds: float, t0: float = 0.0) -> list[float]:
    """Turn at ``counts_per_s`` for ``seconds``, read every 5 ms; the estimates read."""
    out = []
    period = 1.0 / abs(counts_per_s)
    sign = 1 if counts_per_s > 0 else -1
    for k in range(1, round(seconds / 0.005) + 1):
        now = t0 + k * 0.005
        edges = math.floor((now - t0) / period)
        out.append(rate.update(sign * edges, t0 + edges * period, now))
    return out


def test_a_slow_joint_reads_its_rate_between_edges_not_zero_and_spikes() -> None:
    rate = EdgeRate(W)
    rate.update(0, 0.0, 0.0)
    # 20 counts/s: an edge every 50 ms, a read every 5 ms (nine reads in ten see no edge)
    readings = feed(rate, 20.0, 2.0)[20:]  # from the second edge on
    assert all(r == pytest.approx(20.0) for r in readings)


def test_a_fast_joint_averages_a_whole_quadrature_cycle() -> None:
    rate = EdgeRate(W)
    rate.update(0, 0.0, 0.0)
    readings = feed(rate, -1500.0, 0.5)[2:]
    assert all(r == pytest.approx(-1500.0, rel=1e-6) for r in readings)


def test_a_stopped_joint_reads_a_falling_rate_then_zero() -> None:
    rate = EdgeRate(W)
    rate.update(0, 0.0, 0.0)
    feed(rate, 200.0, 0.1)  # 20 counts, the last edge at 0.1 s
    assert rate.rate == pytest.approx(200.0)
    assert rate.update(20, 0.1, 0.102) == pytest.approx(200.0)  # the next edge is not due yet
    # overdue: at most one count in the time since the last edge
    assert rate.update(20, 0.1, 0.150) == pytest.approx(1 / 0.050)
    assert rate.update(20, 0.1, 0.300) == pytest.approx(1 / 0.200)
    assert rate.update(20, 0.1, 0.400) == 0.0  # stop_s without an edge: at rest


def test_a_reversal_reads_zero_and_no_rate_spans_the_turn() -> None:
    rate = EdgeRate(W)
    rate.update(0, 0.0, 0.0)
    for k in range(1, 6):
        rate.update(k, k * 0.01, k * 0.01)
    assert rate.rate == pytest.approx(100.0)
    assert rate.update(4, 0.055, 0.056) == 0.0  # crossed the last edge back: the turn
    assert rate.update(3, 0.065, 0.066) == pytest.approx(-100.0)  # the new way's own span


def test_an_encoder_chattering_on_one_edge_at_rest_reads_zero() -> None:
    rate = EdgeRate(W)
    rate.update(100, 0.0, 0.0)
    t = 5.0
    readings = []
    for k in range(40):
        t += 0.001
        readings.append(rate.update(101 if k % 2 == 0 else 100, t, t + 0.0005))
    assert readings[1:] == [0.0] * 39


def test_a_count_without_a_later_time_moves_the_count_not_the_rate() -> None:
    rate = EdgeRate(W)
    rate.update(0, 1.0, 1.0)
    for k in range(1, 5):
        rate.update(k, 1.0 + k * 0.01, 1.0 + k * 0.01)
    before = rate.rate
    assert rate.update(5, 1.0, 1.05) == before  # a source stamping an edge in the past


def test_the_slaves_head_velocity_is_steady_at_a_slow_turn() -> None:
    """The issue's case: the head at about 0.078 rad/s read 91 % zeros and spikes of 10x."""
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.078, 0.0, 0.0)
    rig.run(0.5)  # up to speed, two edges seen
    channel = rig.bench.plant.channels["head"]
    sensing = rig.slave.sensing
    t = rig.cfg.motors.head.transmission
    readings = []
    for _ in range(200):
        rig.tick()
        true_rps = t.direction * channel.speed_rps
        readings.append((sensing.rps["head"], true_rps))
    assert all(r != 0.0 for r, _ in readings)
    worst = max(abs(r - true) / abs(true) for r, true in readings)
    assert worst < 0.03
