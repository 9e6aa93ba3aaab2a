"""Speed follows the link: the curve and the probes (pure, fake clock), and the slave in process.

The real impaired link (flexbridge netem between real processes) is in
``test_link_processes.py``.
"""

from __future__ import annotations

import dataclasses

import pytest

from flexbridge.common.link import LinkStats, RoundTrips, SeqLoss
from flexbridge.common.messages import LinkPong
from flexbridge.slave.config import LinkSettings
from flexbridge.slave.link import Prober, ScaleLimiter, link_scale
from tests.slave.rig import Rig

CFG = LinkSettings()


def stats(rtt_ms: float, jitter_ms: float = 0.0) -> LinkStats:
    return LinkStats(40, rtt_ms / 1000, rtt_ms / 1000, jitter_ms / 1000)


@pytest.mark.parametrize(
    ("rtt_ms", "jitter_ms", "scale", "reason"),
    [
        (1.0, 0.1, 1.0, "good"),
        (30.0, 10.0, 1.0, "good"),  # the bounds themselves are still good
        (90.0, 0.0, 0.625, "degraded: rtt p90 90 ms"),  # halfway from 30 to 150 ms
        (150.0, 0.0, 0.25, "degraded"),
        (299.0, 0.0, 0.25, "degraded"),  # the floor holds until the hard bound
        (301.0, 0.0, 0.0, "hold: rtt p90 301 ms > 300 ms"),
        (10.0, 30.0, 0.625, "degraded: jitter 30.0 ms"),
        (10.0, 101.0, 0.0, "hold: jitter"),
    ],
)
def test_the_curve_from_link_to_speed(
    rtt_ms: float, jitter_ms: float, scale: float, reason: str
) -> None:
    got, why = link_scale(CFG, stats(rtt_ms, jitter_ms), 0.0)
    assert got == pytest.approx(scale)
    assert why.startswith(reason)


def test_an_unmeasured_or_lossy_link_holds_and_scaling_off_never_does() -> None:
    assert link_scale(CFG, LinkStats(), 0.0) == (0.0, "unmeasured: no answer to the probes in 2 s")
    scale, why = link_scale(CFG, stats(1.0), 0.6)
    assert scale == 0.0 and why.startswith("hold: 60% of the probes unanswered")
    off = dataclasses.replace(CFG, enabled=False)
    assert link_scale(off, LinkStats(), 1.0)[0] == 1.0


def test_the_scale_falls_at_once_and_rises_slowly() -> None:
    lim = ScaleLimiter(recover_per_s=0.5)
    assert lim.step(0.0, 0.0, measured=False) == 0.0
    assert lim.step(0.1, 1.0) == 1.0  # the first measured link is taken as it is
    assert lim.step(0.2, 0.25) == 0.25  # a fall, at once
    assert lim.step(1.2, 1.0) == pytest.approx(0.75)  # then 0.5 per second
    assert lim.step(2.2, 1.0) == 1.0


def test_thresholds_that_do_not_rise_are_refused() -> None:
    with pytest.raises(ValueError, match="must rise"):
        LinkSettings(good_rtt_ms=200.0, floor_rtt_ms=150.0)


def test_round_trips_and_loss_over_the_window() -> None:
    trips = RoundTrips(window_s=1.0)
    for i, rtt in enumerate([0.010, 0.012, 0.010, 0.030]):
        trips.add(i * 0.1, rtt)
    s = trips.stats(0.35)
    assert s.samples == 4 and s.rtt_p50_s == pytest.approx(0.012)
    assert s.jitter_s == pytest.approx((0.002 + 0.002 + 0.020) / 3)
    assert trips.stats(5.0) == LinkStats()  # the window moved on
    loss = SeqLoss(window_s=1.0)
    for seq in (1, 2, 4, 5, 8):
        loss.add(seq * 0.01, seq)
    assert loss.loss(0.1) == pytest.approx(3 / 8)
    loss.add(0.2, 1)  # a restarted sender starts afresh
    assert loss.loss(0.2) == 0.0


def test_an_answer_counts_only_for_a_probe_sent_and_only_once() -> None:
    prober = Prober(CFG)
    ping = prober.ping(10.0)
    pong = LinkPong(master="m1", seq=ping.seq, nonce=ping.nonce, stamp_mono=99.0)
    assert prober.answer(pong, "m2", 10.01) == "rejected_identity"  # the key names another
    forged = dataclasses.replace(pong, nonce=ping.nonce ^ 1)
    assert prober.answer(forged, "m1", 10.001) == "rejected_link_pong"  # cannot answer early
    future = LinkPong(master="m1", seq=ping.seq + 1, nonce=0, stamp_mono=0.0)
    assert prober.answer(future, "m1", 10.001) == "rejected_link_pong"  # never sent
    assert prober.answer(pong, "m1", 10.02) is None
    assert prober.answer(pong, "m1", 10.021) == "rejected_link_pong"  # a replay
    s, loss = prober.view("m1", 10.5)
    assert s.samples == 1 and s.rtt_p50_s == pytest.approx(0.02) and loss == 0.0


def test_probes_left_unanswered_are_loss_from_the_masters_first_answer() -> None:
    prober = Prober(CFG)
    early = prober.ping(0.0)  # before the master was there: not its loss
    del early
    answered = prober.ping(0.05)
    prober.answer(
        LinkPong(master="m1", seq=answered.seq, nonce=answered.nonce, stamp_mono=0), "m1", 0.06
    )
    for i in range(2, 10):
        prober.ping(i * 0.05)  # unanswered
    _, loss = prober.view("m1", 0.45 + CFG.hold_rtt_ms / 1000)
    assert loss == pytest.approx(8 / 9)


# --- the slave in process, with the rig's master answering the probes ---


def _cut_to(rig: Rig, q4: float) -> float:
    rig.velocity = (0.0, 0.0, 0.0, q4)
    rig.run(0.3)
    return rig.slave.drive.output.applied[3]


def test_the_slave_scales_the_speed_limits_with_the_round_trip() -> None:
    rig = Rig()
    rig.enable()
    assert _cut_to(rig, 3.0) == pytest.approx(3.0)  # full speed on a good link
    rig.rtt = 0.090  # the master's answers now take 90 ms
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.run(2.5)  # a full window
    assert rig.slave.link.scale == pytest.approx(0.625, abs=0.03)
    assert _cut_to(rig, -3.0) == pytest.approx(-3.0 * rig.slave.link.scale, rel=0.02)
    assert _cut_to(rig, 0.5) == pytest.approx(0.5)  # below the scaled limit: untouched
    assert rig.state == "TELEOP"


def test_a_link_over_the_bound_holds_still_without_a_fault_and_recovers_slowly() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.0, 0.0, 3.0)
    rig.rtt = 0.400
    rig.run(1.0)
    assert rig.slave.link.scale == 0.0 and rig.slave.link.reason.startswith("hold")
    assert rig.slave.drive.output.applied == (0.0, 0.0, 0.0, 0.0)
    assert rig.state == "TELEOP" and rig.counter("link_holds") == 1
    rig.rtt = 0.0
    rig.run(2.5)  # the slow answers leave the window
    rig.run(1.0)
    assert 0.2 < rig.slave.link.scale < 1.0  # rising at 0.5 per second
    rig.run(2.0)
    assert rig.slave.link.scale == 1.0


def test_a_master_that_stops_answering_is_held_then_faulted_only_when_silent() -> None:
    rig = Rig()
    rig.enable()
    rig.answering = False
    rig.run(2.6)  # commands still arrive: held, not FAULT
    assert rig.slave.link.scale == 0.0 and rig.state == "TELEOP"
    rig.streaming = False  # now the commands stop too: the watchdog's FAULT, unchanged
    rig.run(0.3)
    assert rig.state == "FAULT" and rig.fault == "command_timeout"
