"""The slave's safety on the emulated bench with a fake clock: honest causes, bounded travel.

Stuck and slipping encoders on every joint at low and high duty, a board timeout that a
stall latched (cleared in IDLE, a named FAULT in TELEOP), a command waiting in the inbox
heard before silence is judged, a late tick not blamed on the master, setpoint_js that
says when nothing is applied, and state requests answered by the loop.
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from flexbridge.common.messages import ServoJv, SetpointJs, StateCommand, StateCommandReply
from flexbridge.common.states import Command
from flexbridge.slave.config import ROTATION_ROLES, SlaveConfig
from flexbridge.slave.control import tendon_slopes
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.node import Slave
from tests.slave.rig import Rig, TroubledEncoders

CFG = SlaveConfig()
# (role whose encoder fails, joint velocity that drives it: low duty, high duty)
CASES = {
    "flexion": ((0.05, 0, 0, 0), (1.5, 0, 0, 0)),
    "extension": ((0.05, 0, 0, 0), (1.5, 0, 0, 0)),
    "head": ((0, 0.1, 0, 0), (0, 3.0, 0, 0)),
    "gripper": ((0, 0, 0.0001, 0), (0, 0, 0.002, 0)),
    "rod": ((0, 0, 0, -0.1), (0, 0, 0, -3.0)),
}


def bound(role: str) -> float:
    e = CFG.encoders
    return e.unseen_travel_deg if role in ROTATION_ROLES else e.unseen_travel_mm


def duty_of(rig: Rig, role: str) -> float:
    m = rig.slave.bank.motors[role]
    return abs(rig.slave.bank.sent_speed(role)) / 800 * m.direction


@pytest.mark.parametrize("role", list(CASES))
@pytest.mark.parametrize("level", [0, 1], ids=["low-duty", "high-duty"])
def test_a_stuck_encoder_faults_within_the_documented_travel(role: str, level: int) -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = CASES[role][level]
    rig.run(0.2)  # moving, at speed
    assert rig.state == "TELEOP"
    duty = duty_of(rig, role)
    assert duty > 0 if level else 0 < duty < 0.1  # low: below the old 0.15 check
    start = rig.travel(role)
    rig.bench.inject("stuck", role)
    while rig.state == "TELEOP":
        rig.tick()
        assert rig.clock.t < 1e4
    assert rig.fault == "encoder_stuck", rig.slave.supervisor.machine.fault_detail
    assert role in rig.slave.supervisor.machine.fault_detail
    moved = abs(rig.travel(role) - start)
    # the documented worst case (docs/slave.md): the bound plus one cycle at the joint's speed
    per_cycle = abs(_travel_rate(rig, role, duty)) * rig.period
    assert moved <= bound(role) + per_cycle + 1e-9, (moved, bound(role), per_cycle)
    assert rig.speeds() == [0] * 6


@pytest.mark.parametrize("role", ["head", "flexion", "gripper"])
def test_an_encoder_stuck_before_a_start_from_rest_faults_within_the_bound(role: str) -> None:
    rig = Rig()
    rig.enable()
    start = rig.travel(role)
    rig.bench.inject("stuck", role)
    rig.velocity = CASES[role][1]
    while rig.state == "TELEOP":
        rig.tick()
        assert rig.clock.t < 1e4
    assert rig.fault == "encoder_stuck", rig.slave.supervisor.machine.fault_detail
    # from rest, one more cycle: a motor starting draws the current of one held, and a
    # held motor's travel is not judged (docs/slave.md)
    per_cycle = abs(_travel_rate(rig, role, 1.0)) * rig.period
    assert abs(rig.travel(role) - start) <= bound(role) + 2 * per_cycle


def _travel_rate(rig: Rig, role: str, duty: float) -> float:
    m = rig.slave.bank.motors[role]
    t = m.transmission
    return duty * m.free_speed_rps / t.gear_ratio * t.units_per_output_rev


@pytest.mark.parametrize("role", ["head", "gripper", "flexion"])
def test_a_slipping_encoder_faults(role: str) -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = CASES[role][1]
    rig.run(0.2)
    rig.bench.inject("slip", role, 0.3)
    rig.run(1.0)
    assert rig.fault == "encoder_stuck"
    assert "stuck or slipping" in rig.slave.supervisor.machine.fault_detail


def test_slow_motion_at_very_low_duty_for_long_is_not_a_fault() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.02, 0.0, 0.0)  # about 1 deg/s, a few speed units
    rig.run(10.0)
    assert rig.state == "TELEOP"
    assert rig.travel("head") > 8.0


def test_a_board_timeout_latched_by_a_stall_in_idle_is_cleared_and_counted() -> None:
    rig = Rig()
    rig.connect()
    assert rig.state == "IDLE"
    rig.clock.t += 0.150  # the slave stalled: nothing reached the boards for 150 ms
    rig.bench.advance()
    assert any(b.status & p.Status.COMMAND_TIMEOUT_LATCHED for b in rig.bench.boards.values())
    rig.run(0.2)  # every board's status is read within a round
    assert rig.state == "IDLE"
    assert rig.counter("board_timeouts_cleared") >= 1
    assert not any(b.status & p.Status.COMMAND_TIMEOUT_LATCHED for b in rig.bench.boards.values())
    reply = rig.command(Command.ENABLE)  # and the instrument is usable again
    assert reply.accepted, reply.reason


def test_a_board_timeout_in_teleop_is_a_fault_that_names_the_stall() -> None:
    rig = Rig()
    rig.enable()
    rig.clock.t += 0.150
    for _ in range(10):
        if rig.state != "TELEOP":
            break
        rig.clock.t += rig.period
        rig.send()
        rig.slave.tick(rig.clock.t, late_s=0.150 if _ == 0 else 0.0)
    assert rig.fault == "board_timeout", rig.slave.supervisor.machine.fault_detail
    detail = rig.slave.supervisor.machine.fault_detail
    assert "the slave stalled" in detail
    assert "simulated bench" in detail  # the sim's boards share the stalled process


def test_a_command_waiting_in_the_inbox_is_heard_before_silence_is_judged() -> None:
    rig = Rig()
    rig.enable()
    rig.streaming = False
    last = rig.clock.t
    rig.clock.t = last + 0.099
    rig.send()  # arrives at 99 ms, still waiting when the tick at 101 ms runs
    rig.clock.t = last + 0.101
    rig.slave.tick(rig.clock.t)
    assert rig.state == "TELEOP"


def test_a_silence_caused_by_the_slaves_own_late_tick_is_not_the_masters() -> None:
    rig = Rig()
    rig.enable()
    rig.streaming = False
    rig.run(0.060)  # the master paused for 60 ms: within the timeout
    assert rig.state == "TELEOP"
    rig.clock.t += 0.045  # then the slave itself ran 45 ms late: 105 ms since a command
    rig.slave.tick(rig.clock.t, late_s=0.045)
    assert rig.state == "TELEOP"  # judged again on the next, on-time tick
    rig.streaming = True
    rig.run(0.05)  # the master's commands, delivered after the stall
    assert rig.state == "TELEOP"


def test_a_real_silence_is_named_as_the_masters() -> None:
    rig = Rig()
    rig.enable()
    rig.streaming = False
    rig.run(0.2)
    assert rig.fault == "command_timeout"
    detail = rig.slave.supervisor.machine.fault_detail
    assert "master m1" in detail
    assert "the slave's loop was on time" in detail


def _setpoint(rig: Rig) -> SetpointJs:
    return SetpointJs.decode(rig.slave.reports.setpoint(rig.slave.snapshot(rig.clock.t)).encode())


def test_setpoint_says_no_command_is_applied_outside_teleop() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.5, 0.0, 0.0)
    rig.run(0.1)
    s = _setpoint(rig)
    assert s.seq is not None
    assert s.master == "m1"
    rig.command(Command.DISABLE)
    s = _setpoint(rig)
    assert (s.seq, s.cmd_stamp_mono, s.master) == (None, None, None)
    assert s.velocity == (0.0, 0.0, 0.0, 0.0)
    rig.command(Command.ENABLE)
    rig.command(Command.ESTOP)
    s = _setpoint(rig)
    assert (s.seq, s.master) == (None, None)


def test_after_a_fault_nothing_sent_before_it_is_applied() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 1.0, 0.0, 0.0)
    rig.run(0.1)
    rig.streaming = False
    rig.run(0.2)
    assert rig.fault == "command_timeout"
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.streaming = True
    rig.run(0.05)
    assert rig.command(Command.RESET).accepted
    rig.run(0.05)
    assert rig.command(Command.ENABLE).accepted
    rig.tick()
    assert rig.speeds() == [0] * 6  # the old velocity is not applied again
    assert _setpoint(rig).velocity == (0.0, 0.0, 0.0, 0.0)


def test_a_state_request_is_answered_by_the_loop_through_its_responder() -> None:
    rig = Rig()
    rig.connect()
    answers: list[tuple[StateCommandReply | None, str]] = []
    rig.slave.inbox.submit(
        StateCommand(command=Command.ENABLE, sender="m1", stamp_epoch=0.0),
        lambda reply, error: answers.append((reply, error)),
    )
    assert answers == []  # queued: the Zenoh thread returned at once
    rig.tick()
    assert len(answers) == 1
    reply = answers[0][0]
    assert reply is not None
    assert reply.accepted
    rig.slave.inbox.submit(
        StateCommand(command=Command.DISABLE, sender="m1", stamp_epoch=0.0),
        lambda reply, error: answers.append((reply, error)),
    )
    rig.slave.shutdown()  # a request still waiting when the slave stops is refused
    assert answers[-1] == (None, "the slave is stopping")


def test_the_documented_bend_bound_is_a_few_degrees() -> None:
    # 0.2 mm of flexion tendon, near straight, is about 3 degrees of bend
    slope_mm_per_rad, _ = tendon_slopes(0.0, CFG.bending.geometry)
    assert 2.0 < math.degrees(CFG.encoders.unseen_travel_mm / slope_mm_per_rad) < 5.0


def test_after_a_timeout_the_masters_next_command_tells_who_was_silent() -> None:
    rig = Rig()
    rig.enable()
    rig.streaming = False
    rig.run(0.2)
    assert rig.fault == "command_timeout"
    rig.streaming = True  # the master comes back, stamping its commands with its clock
    rig.run(0.05)
    assert rig.counter("silences_master_side") == 1
    assert rig.counter("silences_link_side") == 0
    assert rig.counter("silences_unsent") == 1


def test_commands_lost_on_the_way_are_told_by_the_masters_seq() -> None:
    rig = Rig()
    rig.enable()
    rig.streaming = False  # the link goes silent while the master keeps sending:
    rig.run(0.2)
    assert rig.fault == "command_timeout"
    rig.seq += 20  # 20 commands, at 100 Hz, that never arrived
    rig.streaming = True
    rig.run(0.05)
    assert rig.counter("silences_lost") == 1
    assert rig.counter("silences_link_side") == 1
    assert rig.counter("silences_master_side") == 0


def test_commands_held_up_on_the_way_are_the_links_fault() -> None:
    rig = Rig()
    rig.enable()
    rig.streaming = False
    sent = rig.clock.t
    rig.run(0.2)
    assert rig.fault == "command_timeout"
    # the master had kept sending: its next command carries a stamp from just after the
    # last one that arrived, but it arrives only now
    rig.seq += 1
    late = ServoJv(
        seq=rig.seq, stamp_mono=sent + 0.01, master="m1", velocity=(0, 0, 0, 0), deadman=True
    )
    rig.slave.inbox.on_servo_jv("m1", late.encode())
    rig.tick()
    assert rig.counter("silences_link_side") == 1
    assert rig.counter("silences_held_up") == 1


def test_encoders_that_cannot_be_read_fault_with_the_reason_and_stop_the_motors() -> None:
    rig = Rig()
    encoders = TroubledEncoders(rig.bench)
    rig.slave = Slave(rig.cfg, rig.bench, encoders, clock=rig.clock)
    rig.enable()
    rig.velocity = (0.0, 1.0, 0.0, 0.0)
    rig.run(0.1)
    assert max(map(abs, rig.speeds())) > 0
    encoders.fail = True
    rig.tick()
    assert rig.fault == "internal_error"
    assert "encoders cannot be read: OSError" in rig.slave.supervisor.machine.fault_detail
    rig.run(0.05)
    assert rig.speeds() == [0] * 6


@pytest.mark.parametrize("speed_m_s", [0.00005, 0.0002, 0.001])
def test_a_slow_gentle_grasp_is_not_a_stuck_encoder(speed_m_s: float) -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.0, 0.001, 0.0)
    rig.run(1.0)
    grip = rig.bench.plant.channels["gripper"]
    grip.travel_min = grip.travel - 0.02  # an object between the jaws, just closer
    rig.velocity = (0.0, 0.0, -speed_m_s, 0.0)
    rig.run(5.0)  # squeezing it all that time, at a low duty for the slow ones
    assert rig.state == "TELEOP", rig.slave.supervisor.machine.fault_detail
    assert grip.travel == pytest.approx(grip.travel_min)


def test_a_gripper_encoder_stuck_while_closing_is_found_at_the_next_opening() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.0, 0.001, 0.0)
    rig.run(1.5)  # open about 1.5 mm
    rig.bench.inject("stuck", "gripper")
    rig.velocity = (0.0, 0.0, -0.001, 0.0)
    rig.run(1.0)  # closing: the jaws do what the operator asks, the estimate stays
    assert rig.state == "TELEOP"
    start = rig.travel("gripper")
    rig.velocity = (0.0, 0.0, 0.001, 0.0)
    while rig.state == "TELEOP":
        rig.tick()
        assert rig.clock.t < 1e4
    assert rig.fault == "encoder_stuck"
    assert rig.travel("gripper") - start <= CFG.encoders.unseen_travel_mm + 0.01


def _reversals(rig: Rig, seconds: float, seed: int, *, stuck_at: float | None = None) -> float:
    """Full-speed rod reversals every 0.4 s on a starved slave; the rod's worst unseen travel.

    Commands come at 100 Hz and are applied as they arrive, between ticks (as the loop's
    early wake-up does); one tick in five runs 5-40 ms late. ``stuck_at``: the rod's
    encoder sticks then.
    """
    rng = random.Random(seed)
    slave, start = rig.slave, rig.clock.t
    rig.streaming = False
    next_send, worst = start, 0.0
    while rig.clock.t - start < seconds and rig.state == "TELEOP":
        late = rng.uniform(0.005, 0.040) if rng.random() < 0.2 else 0.0
        tick_t = rig.clock.t + rig.period + late
        while next_send < tick_t:
            rig.clock.t = max(rig.clock.t, next_send)
            rig.send((0.0, 0.0, 0.0, -3.0 if int((next_send - start) / 0.4) % 2 else 3.0))
            slave.inbox.wake.clear()
            slave._early()
            next_send += 0.01
        if stuck_at is not None and rig.clock.t - start >= stuck_at:
            rig.bench.inject("stuck", "rod")
            stuck_at = None
        rig.clock.t = tick_t
        slave.tick(tick_t, late)
        rig._answer_probe()
        assert slave.link.scale == 1.0  # at full speed throughout
        worst = max(worst, slave.sensing.motion["rod"].unseen)
    return worst


@pytest.mark.parametrize("sim_tau_s", [0.005, 0.012, 0.02])
def test_full_speed_reversals_on_a_starved_slave_are_not_a_stuck_encoder(sim_tau_s: float) -> None:
    """The issue's spurious encoder_stuck: the check once took a speed written between two
    reads to have been in effect since the first, and the motor to follow its board
    without lag; on a starved slave with reversals that made 3-5 deg of unseen travel out
    of a 3 deg bound. The motor's real time constant may be anything up to the configured
    one (20 ms)."""
    sim = dataclasses.replace(CFG.sim, time_constant_s=sim_tau_s)
    for seed in range(3):
        rig = Rig(dataclasses.replace(CFG, sim=sim))
        rig.enable()
        worst = _reversals(rig, 4.0, seed)
        assert rig.state == "TELEOP", rig.slave.supervisor.machine.fault_detail
        assert worst < 0.6 * bound("rod"), worst


def test_a_rod_encoder_stuck_during_reversals_on_a_starved_slave_still_faults() -> None:
    rig = Rig()
    rig.enable()
    _reversals(rig, 4.0, seed=1, stuck_at=1.3)
    assert rig.fault == "encoder_stuck", rig.slave.supervisor.machine.fault_detail
    assert "rod encoder stuck" in rig.slave.supervisor.machine.fault_detail
