"""The motion scale and the teleop report, on the in-process slave with a fake clock.

The owner's velocities are multiplied by the scale before the limits; only TELEOP's owner
may change it, within ``[teleop]``'s bounds; each session starts at the default. The
``teleop`` message says who owns, whether the operator is present, whether the instrument
follows, and the scale.
"""

from __future__ import annotations

import pytest

from flexbridge.common.config import loads
from flexbridge.common.errors import ConfigError, ProtocolError
from flexbridge.common.messages import SetScale, SetScaleReply, Teleop
from flexbridge.common.states import Command
from flexbridge.slave.config import SlaveConfig
from tests.slave.rig import Rig

ROD = (0.0, 0.0, 0.0, 1.0)


def ask(rig: Rig, scale: float, sender: str = Rig.MASTER) -> SetScaleReply:
    request = SetScale(scale=scale, sender=sender, stamp_epoch=0.0)
    future = rig.slave.inbox.submit_scale(request)
    rig.tick()
    return future.result(timeout=0)


def teleop(rig: Rig) -> Teleop:
    return rig.slave.reports.teleop(rig.slave.snapshot(rig.clock.t))


def test_the_owner_scales_its_commands_and_the_limits_still_apply() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = ROD
    rig.run(0.2)
    assert rig.slave.drive.output.applied[3] == pytest.approx(1.0)
    reply = ask(rig, 0.5)
    assert reply.accepted and reply.scale == 0.5
    rig.run(0.2)
    assert rig.slave.drive.output.applied[3] == pytest.approx(0.5)
    assert rig.counter("scale_changes") == 1
    # a command beyond the speed cap, scaled, is still capped (rod_max_speed 3 rad/s)
    rig.velocity = (0.0, 0.0, 0.0, 10.0)
    rig.run(0.05)
    assert rig.slave.drive.output.applied[3] == pytest.approx(3.0)


def test_only_the_owner_in_teleop_sets_the_scale_within_its_bounds() -> None:
    rig = Rig()
    rig.tick()
    refused = ask(rig, 0.5)
    assert not refused.accepted and "only the owner of TELEOP" in refused.reason
    rig.enable()
    other = ask(rig, 0.5, sender="m2")
    assert not other.accepted and "owner m1" in other.reason
    for bad in (0.05, 1.5):  # default bounds [0.1, 1.0]
        reply = ask(rig, bad)
        assert not reply.accepted and "outside [0.1, 1]" in reply.reason
        assert reply.scale == 1.0
    assert rig.counter("rejected_set_scale") == 4
    assert rig.slave.drive.scale == 1.0


def test_each_session_starts_at_the_configured_scale() -> None:
    cfg = loads(SlaveConfig, "[teleop]\nscale = 0.5\nscale_max = 2.0\n")
    rig = Rig(cfg)
    rig.enable()
    assert teleop(rig).scale == 0.5
    assert ask(rig, 2.0).accepted
    assert rig.command(Command.DISABLE).accepted
    assert rig.slave.drive.scale == 0.5
    rig.enable()
    assert teleop(rig).scale == 0.5


def test_a_scale_outside_its_bounds_is_refused_at_load() -> None:
    with pytest.raises(ConfigError, match="scale = 2 must lie between"):
        loads(SlaveConfig, "[teleop]\nscale = 2.0\n")


def test_the_report_follows_the_owner_the_deadman_and_pause() -> None:
    rig = Rig()
    rig.tick()
    idle = teleop(rig)
    assert (idle.master, idle.operator_present, idle.following) == (None, False, False)
    rig.enable()
    rig.run(0.05)
    now = teleop(rig)
    assert (now.master, now.operator_present, now.following) == ("m1", True, True)
    assert (now.scale_min, now.scale_max) == (0.1, 1.0)
    rig.deadman = False
    rig.run(0.05)
    released = teleop(rig)
    assert (released.operator_present, released.following) == (False, False)
    rig.deadman = True
    rig.run(0.05)
    assert rig.command(Command.PAUSE).accepted
    paused = teleop(rig)
    assert (paused.operator_present, paused.following) == (True, False)
    rig.streaming = False
    rig.run(0.3)  # silence: FAULT, nobody follows
    assert rig.state == "FAULT"
    assert teleop(rig).master is None and not teleop(rig).following


def test_the_teleop_report_is_published_when_it_changes() -> None:
    rig = Rig()
    sent: list[bytes] = []

    class Pub:
        def __init__(self, key: str) -> None:
            self.key = key

        def put(self, payload: bytes) -> None:
            if self.key == rig.slave.keys.teleop:
                sent.append(payload)

    rig.slave.outbox.open({k: Pub(k) for k in rig.slave.reports.published_keys()})
    rig.tick()
    rig.enable()
    for _ in range(30):  # far less than the state period: only a change publishes
        rig.tick()
        rig.slave.publish(rig.clock.t)
    before = len(sent)
    assert Teleop.decode(sent[-1]).following
    rig.deadman = False
    for _ in range(10):
        rig.tick()
        rig.slave.publish(rig.clock.t)
    changed = [Teleop.decode(p) for p in sent[before:]]
    assert len(changed) == 1 and not changed[0].following


def test_set_scale_payloads_are_checked() -> None:
    rig = Rig()
    key = rig.slave.keys.set_scale("m1")
    with pytest.raises(ProtocolError, match="the key is 'm1'"):
        rig.slave.inbox.set_scale(key, SetScale(scale=0.5, sender="m2", stamp_epoch=0).encode())
    with pytest.raises(ProtocolError):
        rig.slave.inbox.set_scale(key, b"\x81\xa1v\x02")
    with pytest.raises(ProtocolError, match="scale"):
        SetScale(scale=float("nan"), sender="m1", stamp_epoch=0)
    assert rig.counter("rejected_set_scale") == 2
