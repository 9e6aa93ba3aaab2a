"""The monitor's text view: the jaw with its grasp force, and each end's view of the link."""

from __future__ import annotations

from flexbridge.common.messages import JawScissor, LinkQuality
from flexbridge.common.states import CrtkState, FsmState
from flexbridge.console.monitor import render
from flexbridge.console.watch import InstrumentView
from tests.messages import link_quality, operating_state


def _link(observer: str, scale: float | None, reason: str) -> LinkQuality:
    return link_quality(
        observer=observer,
        peer="m1" if observer == "slave" else "lap1",
        rtt_p50_s=0.2015,
        rtt_p90_s=0.2045,
        jitter_s=0.0013,
        speed_scale=scale,
        reason=reason,
    )


def test_the_view_shows_the_grasp_force_and_the_link_with_its_speed_scale() -> None:
    v = InstrumentView()
    v.latest["operating_state"] = operating_state(
        state=CrtkState.ENABLED, fsm_state=FsmState.TELEOP, owner="m1", masters=("m1",)
    )
    v.received_at["operating_state"] = 10.0
    v.latest["jaw/scissor"] = JawScissor(
        stamp_mono=1.0,
        stamp_epoch=1.0,
        delta_l=0.002,
        theta_total=0.66,
        theta_jaw=0.33,
        width=0.0145,
        grasp_force=3.25,
    )
    v.links = {
        "m1": _link("m1", None, "command echoes timed"),
        "slave": _link("slave", 0.25, "degraded: rtt p90 204 ms"),
    }
    v.links_at = {"m1": 10.0, "slave": 10.0}
    text = render("lap1", v, now=10.1)
    jaw = next(line for line in text.splitlines() if line.startswith("jaw"))
    assert "angle" in jaw and "grasp force 3.25 N" in jaw
    lines = [line for line in text.splitlines() if line.startswith("link")]
    assert lines[0].startswith("link slave") and "rtt 201.5/204.5 ms" in lines[0]
    assert "speed 25% (degraded: rtt p90 204 ms)" in lines[0]
    assert lines[1].startswith("link m1") and "speed" not in lines[1]
    v.links_at["m1"] = 5.0  # a master's view that stopped coming is marked stale
    assert "(last 5 s ago)" in render("lap1", v, now=10.1)


def test_the_masters_are_the_slaves_own_list_where_no_token_reaches_the_monitor() -> None:
    # peer to peer the masters' liveliness tokens reach the slave, not a monitor
    v = InstrumentView()
    v.latest["operating_state"] = operating_state(masters=("master1", "master2"))
    v.received_at["operating_state"] = 10.0
    assert "masters ['master1', 'master2']" in render("lap1", v, now=10.1)
    v.masters = {"master3"}  # behind a router the tokens come too
    assert "masters ['master1', 'master2', 'master3']" in render("lap1", v, now=10.1)
    v.latest["operating_state"] = operating_state()
    v.masters = set()
    assert "masters -" in render("lap1", v, now=10.1)
