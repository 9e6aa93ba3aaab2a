"""The slave in-process, on the emulated boards and plant, with a fake clock.

Every path of the state machine as the running slave carries it out, every injected fault
ending in FAULT with its name, and reset succeeding only once the cause is gone.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Any

import msgpack
import pytest

from flexbridge.common.config import loads
from flexbridge.common.kinematics.bending import extension_displacement_mm
from flexbridge.common.messages import (
    JawMeasuredJs,
    JawScissor,
    MeasuredJs,
    ServoJv,
    SetpointJs,
    StateCommand,
)
from flexbridge.common.states import Command, FaultCause, FsmState
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.node import Slave
from flexbridge.slave.sim.bench import SimBench
from tests.slave.rig import Rig, TroubledEncoders

OPEN = (0.0, 0.0, 0.001, 0.0)  # open the gripper at 1 mm/s
BEND = (0.5, 0.0, 0.0, 0.0)


def test_init_configures_every_board_and_reaches_idle() -> None:
    rig = Rig()
    rig.tick()
    assert rig.state == "IDLE"
    for board in rig.bench.boards.values():
        assert board.status & 0x0200 == 0  # reset flag cleared
        assert board.error_mask == 0x061F
        assert board.command_timeout_units == 25  # 100 ms in 4 ms units
    assert rig.slave.supervisor.homed


def test_enable_needs_a_live_master_streaming_neutral_input() -> None:
    rig = Rig()
    rig.tick()
    reply = rig.command(Command.ENABLE)
    assert not reply.accepted
    assert "no servo_jv from m1" in reply.reason
    rig.send()  # streaming, but no liveliness token: not even heard
    assert rig.counter("rejected_no_token") == 1
    reply = rig.command(Command.ENABLE)
    assert not reply.accepted
    assert "no servo_jv from m1" in reply.reason
    rig.alive()
    rig.send(OPEN)
    reply = rig.command(Command.ENABLE)
    assert not reply.accepted
    assert "neutral" in reply.reason
    rig.send()
    reply = rig.command(Command.ENABLE)
    assert reply.accepted
    assert rig.state == "TELEOP"
    assert rig.slave.supervisor.machine.owner == "m1"


def test_commanded_motion_moves_the_plant_and_disable_stops_it() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(1.0)
    opened = rig.travel("gripper")
    assert opened == pytest.approx(1.0, abs=0.1)  # 1 mm/s for 1 s, less the ramp
    assert rig.slave.sensing.est is not None
    assert rig.slave.sensing.est.position[2] == pytest.approx(opened / 1000, abs=1e-5)
    assert rig.command(Command.DISABLE).accepted
    rig.run(0.1)
    assert rig.state == "IDLE"
    assert rig.speeds() == [0] * 6
    assert rig.travel("gripper") == pytest.approx(opened, abs=0.05)  # decel ramp + inertia


def test_bending_drives_both_tendons_antagonistically() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = BEND
    rig.run(1.0)
    pulled, paid = rig.travel("flexion"), rig.travel("extension")
    assert pulled > 1.0
    # the extension tendon pays out less than the flexion tendon pulls (taut) ...
    assert 0 < paid < pulled
    est = rig.slave.sensing.est
    assert est is not None
    # ... and about as much less as the geometry and pretension say
    target = extension_displacement_mm(est.position[0], rig.cfg.bending.geometry) - 0.2
    assert paid == pytest.approx(target, abs=0.15)


def test_a_new_command_is_applied_before_the_next_tick() -> None:
    rig = Rig()
    rig.enable()
    board = rig.bench.boards[0x11]
    rig.send(OPEN)
    rig.slave._early()  # what the loop does when the inbox wakes it between ticks
    assert board.target_speed(2) > 0
    assert rig.counter("commands_early") == 1


def test_joint_limit_zeroes_that_joint_only_and_is_not_a_fault() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = (0.0, 0.0, -0.001, 1.0)  # close a closed gripper, turn the rod
    rig.run(0.3)
    assert rig.state == "TELEOP"
    assert rig.slave.drive.output.limited[2] is True
    assert rig.slave.drive.output.applied[2] == 0.0
    assert rig.slave.drive.output.applied[3] == 1.0
    assert rig.travel("gripper") == pytest.approx(0.0, abs=0.01)
    assert rig.travel("rod") > 5.0  # deg
    assert rig.counter("limit_hits") == 1


def test_rotation_stops_at_its_configured_limit() -> None:
    cfg = loads(SlaveConfig, "[limits]\nrod_max_deg = 20.0\n")
    rig = Rig(cfg)
    rig.enable()
    rig.velocity = (0.0, 0.0, 0.0, 1.0)
    rig.run(1.5)
    assert rig.state == "TELEOP"
    assert 20.0 <= rig.travel("rod") < 22.0
    assert rig.slave.drive.output.limited[3]


def test_link_loss_faults_within_the_timeout_and_stops_every_motor() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.3)
    assert max(rig.speeds()) > 0
    last = rig.clock.t
    rig.streaming = False
    while rig.state == "TELEOP":
        rig.tick()
    assert rig.fault == "command_timeout"
    assert rig.clock.t - last <= 0.100 + 2 * rig.period
    assert rig.speeds() == [0] * 6
    assert rig.counter("watchdog_timeouts") == 1


def test_owner_liveliness_loss_faults() -> None:
    rig = Rig()
    rig.enable()
    rig.alive(present=False)
    rig.tick()
    assert rig.fault == "master_lost"
    assert rig.speeds() == [0] * 6


def test_other_masters_are_refused_and_counted() -> None:
    rig = Rig()
    rig.enable()
    rig.alive("m2")
    rig.send(OPEN, master="m2", seq=1)
    rig.run(0.2)
    assert rig.counter("rejected_not_owner") == 1
    assert rig.travel("gripper") == 0.0
    reply = rig.command(Command.DISABLE, sender="m2")
    assert not reply.accepted
    assert "owned by master m1" in reply.reason
    assert rig.state == "TELEOP"


def test_deadman_released_means_zero_velocity() -> None:
    rig = Rig()
    rig.enable()
    rig.deadman = False
    rig.velocity = OPEN
    rig.run(0.3)
    assert rig.state == "TELEOP"
    assert rig.travel("gripper") == 0.0
    assert rig.counter("deadman_released") > 0
    # releasing the deadman is not CRTK's pause: the instrument stays ENABLED, holding still
    assert rig.slave.reports.operating_state(rig.slave.snapshot(rig.clock.t)).state == "ENABLED"
    rig.deadman = True
    rig.run(0.05)
    assert rig.slave.reports.operating_state(rig.slave.snapshot(rig.clock.t)).state == "ENABLED"


def test_pause_holds_every_joint_until_resume_and_resume_needs_neutral_input() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.3)
    moved = rig.travel("gripper")
    assert moved > 0
    reply = rig.command(Command.PAUSE)
    assert reply.accepted and reply.state == "PAUSED" and reply.fsm_state == "TELEOP"
    rig.run(0.1)  # the boards' deceleration ramp
    assert rig.speeds() == [0] * 6
    held = rig.travel("gripper")
    assert held < moved + 0.05
    rig.run(0.3)  # the master keeps commanding OPEN: nothing moves
    assert rig.travel("gripper") == pytest.approx(held, abs=1e-3)  # coasting to rest
    assert rig.slave.reports.operating_state(rig.slave.snapshot(rig.clock.t)).state == "PAUSED"
    reply = rig.command(Command.RESUME)
    assert not reply.accepted and "neutral" in reply.reason
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.run(0.05)
    reply = rig.command(Command.RESUME)
    assert reply.accepted and reply.state == "ENABLED"
    rig.velocity = OPEN
    rig.run(0.2)
    assert rig.travel("gripper") > held + 0.05
    assert rig.command(Command.PAUSE, sender="m2").reason.startswith("the instrument is owned")


def test_malformed_and_stale_commands_are_dropped_and_counted() -> None:
    rig = Rig()
    rig.enable()
    inbox = rig.slave.inbox
    good = ServoJv(seq=10_000, stamp_mono=0.0, master="m1", velocity=OPEN, deadman=True)
    wire = good.to_wire()
    inbox.on_servo_jv("m1", b"\xc1garbage")
    inbox.on_servo_jv("m1", msgpack.packb({**wire, "velocity": [math.nan, 0, 0, 0]}))
    inbox.on_servo_jv("m1", msgpack.packb({**wire, "velocity": [0.0, 0, 0]}))
    inbox.on_servo_jv("m1", msgpack.packb({**wire, "v": 1}))
    inbox.on_servo_jv("m1", msgpack.packb({**wire, "v": 2.0}))
    nested: Any = 0
    for _ in range(1000):
        nested = [nested]
    inbox.on_servo_jv("m1", msgpack.packb({**wire, "velocity": nested}))
    assert rig.counter("rejected_malformed") == 6
    rig.send(OPEN, seq=1)  # older than what m1 already sent
    assert rig.counter("rejected_stale_seq") == 1
    rig.run(0.1)
    assert rig.travel("gripper") == 0.0


def test_a_restarted_master_may_start_its_seq_again() -> None:
    rig = Rig()
    rig.connect()
    rig.alive(present=False)
    rig.alive()
    rig.send(seq=1)
    assert rig.counter("rejected_stale_seq") == 0


def test_estop_from_anyone_faults_and_reset_needs_neutral_input() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.2)
    assert rig.command(Command.ESTOP, sender="console").accepted
    assert rig.fault == "estop"
    assert rig.speeds() == [0] * 6
    reply = rig.command(Command.RESET, sender="console")
    assert not reply.accepted  # m1 still pushes the SpaceMouse
    assert "neutral" in reply.reason
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.run(0.05)
    reply = rig.command(Command.RESET, sender="console")
    assert reply.accepted
    assert rig.state == "IDLE"  # through INIT's checks, never straight to TELEOP


def test_fault_refuses_everything_but_reset() -> None:
    rig = Rig()
    rig.enable()
    rig.command(Command.ESTOP)
    for command in (Command.ENABLE, Command.DISABLE):
        reply = rig.command(command)
        assert not reply.accepted
        assert "reset first" in reply.reason


def _fault_then_reset(rig: Rig, inject: tuple[object, ...], cause: str) -> None:
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.1)
    rig.bench.inject(*inject)  # type: ignore[arg-type]
    rig.run(0.5)
    assert rig.fault == cause, rig.slave.supervisor.machine.fault_detail
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.run(0.05)
    assert rig.speeds() == [0] * 6


@pytest.mark.parametrize(
    ("inject", "cause"),
    [
        (("nack", 0x11), "i2c_error"),
        (("corrupt", 0x12), "i2c_error"),
        (("brownout", 3.0), "no_power"),
        (("brownout", 7.5), "low_vin"),
        (("motor_fault", 0x10, 2), "motor_fault"),
    ],
)
def test_a_lasting_fault_blocks_reset_until_it_is_gone(
    inject: tuple[object, ...], cause: str
) -> None:
    rig = Rig()
    _fault_then_reset(rig, inject, cause)
    reply = rig.command(Command.RESET)
    assert reply.accepted  # the reset itself is carried out ...
    assert rig.state == "FAULT"  # ... but INIT's checks fail again
    rig.bench.inject("clear")
    assert rig.command(Command.RESET).accepted
    assert rig.state == "IDLE"
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.enable()
    assert rig.state == "TELEOP"


def test_a_missing_board_at_start_is_named() -> None:
    rig = Rig()
    rig.bench.inject("nack", 0x12)
    rig.tick()
    assert rig.fault == "board_missing"
    assert "0x12" in rig.slave.supervisor.machine.fault_detail
    rig.bench.inject("clear")
    assert rig.command(Command.RESET).accepted
    assert rig.state == "IDLE"


def test_a_spontaneous_board_reset_faults_and_reset_recovers() -> None:
    rig = Rig()
    _fault_then_reset(rig, ("reset", 0x11), "board_reset")
    assert rig.command(Command.RESET).accepted  # a reset is over once it happened
    assert rig.state == "IDLE"


def test_a_stuck_encoder_faults_while_driven() -> None:
    rig = Rig()
    _fault_then_reset(rig, ("stuck", "gripper"), "encoder_stuck")
    # at rest INIT cannot see a stuck encoder: reset succeeds, the next motion re-detects it
    assert rig.command(Command.RESET).accepted
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.5)
    assert rig.fault == "encoder_stuck"
    rig.bench.inject("clear")
    rig.velocity = (0.0, 0.0, 0.0, 0.0)
    rig.run(0.05)
    assert rig.command(Command.RESET).accepted
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.5)
    assert rig.state == "TELEOP"


def test_an_encoder_jump_faults() -> None:
    rig = Rig()
    rig.enable()
    rig.bench.plant.channels["head"].encoder_revs += 30  # 360 counts at once: no motor is so fast
    rig.tick()
    assert rig.fault == "encoder_jump"


def test_a_loop_overrun_beyond_its_bound_faults_the_running_loop() -> None:
    cfg = SlaveConfig()
    bench = SimBench(cfg)
    encoders = TroubledEncoders(bench)
    slave = Slave(cfg, bench, encoders)
    stop = threading.Event()
    loop = threading.Thread(target=slave.run, args=(stop,))
    loop.start()
    seq = iter(range(1, 10**6))

    def stream() -> None:
        while not stop.wait(0.01):
            msg = ServoJv(
                seq=next(seq), stamp_mono=0.0, master="m1", velocity=(0, 0, 0, 0), deadman=True
            )
            slave.inbox.on_servo_jv("m1", msg.encode())

    streamer = threading.Thread(target=stream)
    streamer.start()
    try:
        slave.inbox.on_liveliness("m1", True)
        enable = StateCommand(command=Command.ENABLE, sender="m1", stamp_epoch=0.0)
        deadline = time.monotonic() + 5
        while not slave.inbox.submit(enable).result(timeout=2).accepted:  # until streaming
            assert time.monotonic() < deadline
            time.sleep(0.02)
        encoders.delay_s = 0.080  # over the 50 ms bound
        deadline = time.monotonic() + 2.0
        while slave.supervisor.machine.state is FsmState.TELEOP and time.monotonic() < deadline:
            time.sleep(0.01)
        # the stall is inside a tick's encoder read: the next tick runs late (loop_overrun),
        # or, when the read stalled the boards past their own timeout, the board reads in
        # the same tick find it first (board_timeout); both must name the slave's stall
        assert slave.supervisor.machine.fault in (FaultCause.LOOP_OVERRUN, FaultCause.BOARD_TIMEOUT)
        assert "the slave stalled" in slave.supervisor.machine.fault_detail
        # the late tick is counted when it runs: after a board_timeout found in the stalled
        # tick itself, that is the next tick, which this thread can outrun on a busy machine
        deadline = time.monotonic() + 2.0
        while slave.stats.overruns == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert slave.stats.overruns >= 1
    finally:
        stop.set()
        loop.join(timeout=2)
        streamer.join(timeout=2)
    assert bench.all_stopped()


def test_two_board_build_bends_with_the_flexion_motor_alone() -> None:
    text = """
[motors.extension]
enabled = false
[motors.head]
board = 16
channel = 2
[motors.gripper]
board = 17
channel = 1
[motors.rod]
board = 17
channel = 2
"""
    cfg = loads(SlaveConfig, text)
    assert cfg.motors.boards == (0x10, 0x11)
    rig = Rig(cfg)
    rig.enable()
    rig.velocity = BEND
    rig.run(0.5)
    assert rig.state == "TELEOP"
    assert rig.travel("flexion") > 0.5
    assert rig.slave.sensing.est is not None
    assert rig.slave.sensing.est.position[0] > 0.1
    assert "extension" not in rig.bench.plant.channels


def test_velocity_loop_tracks_better_than_feedforward_under_low_vin() -> None:
    # feed-forward assumes the configured motor constant; a motor 30 % slower than
    # configured lags, and the PI loop closes most of that gap
    def opened(pi: bool) -> float:
        cfg = SlaveConfig()
        slow = dataclasses.replace(cfg.sim, time_constant_s=0.02)
        cfg = dataclasses.replace(
            cfg,
            sim=slow,
            velocity_loop=dataclasses.replace(cfg.velocity_loop, enabled=pi),
        )
        rig = Rig(cfg)
        # the plant's motor is slower than the slave believes
        rig.bench.plant.channels["gripper"].model = dataclasses.replace(
            rig.bench.plant.channels["gripper"].model, max_speed_rps=105.0
        )
        rig.enable()
        rig.velocity = (0.0, 0.0, 0.0005, 0.0)
        rig.run(2.0)
        return rig.travel("gripper")

    open_loop, closed_loop = opened(False), opened(True)
    assert open_loop < 0.8
    assert abs(closed_loop - 1.0) < abs(open_loop - 1.0) / 2


def test_telemetry_messages_are_valid_and_echo_the_command() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(0.5)
    out = dict(rig.slave.reports.messages(rig.slave.snapshot(rig.clock.t)))
    k = rig.cfg.instrument.keys
    setpoint = SetpointJs.decode(out[k.setpoint_js])
    assert setpoint.seq == rig.seq
    assert setpoint.master == "m1"
    assert setpoint.velocity == OPEN
    measured = MeasuredJs.decode(out[k.measured_js])
    assert measured.velocity[2] == pytest.approx(0.001, rel=0.1)
    jaw = JawMeasuredJs.decode(out[k.jaw_measured_js])
    scissor = JawScissor.decode(out[k.jaw_scissor])
    assert jaw.name == ("jaw",)
    assert jaw.position == (scissor.theta_total,)
    assert scissor.theta_total > 0
    assert jaw.velocity[0] > 0  # opening
    assert jaw.effort == (0.0,) and scissor.grasp_force == 0.0  # opening: no grasp
    assert setpoint.stamp_mono == rig.clock.t
    assert abs(setpoint.stamp_epoch - time.time()) < 60
    diag = rig.slave.reports.diagnostics(rig.slave.snapshot(rig.clock.t, health=True))
    assert [b.address for b in diag.boards] == [0x10, 0x11, 0x12]
    assert all(b.vin == pytest.approx(12.0, abs=0.1) for b in diag.boards)


def test_grasp_force_appears_when_the_jaws_squeeze() -> None:
    rig = Rig()
    rig.enable()
    rig.velocity = OPEN
    rig.run(1.0)
    # an object between the jaws: the slider cannot close any further
    grip = rig.bench.plant.channels["gripper"]
    grip.travel_min = grip.travel - 0.05
    rig.velocity = (0.0, 0.0, -0.001, 0.0)
    rig.run(0.5)
    assert rig.state == "TELEOP"  # a stalled gripper is a grasp, not a stuck encoder
    jaw = JawMeasuredJs.decode(
        dict(rig.slave.reports.messages(rig.slave.snapshot(rig.clock.t)))[
            rig.cfg.instrument.keys.jaw_measured_js
        ]
    )
    assert len(jaw.effort) == 1
    assert jaw.effort[0] > 1.0
