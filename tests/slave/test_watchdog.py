"""The pure safety judgments: silence, stalls, the boards' own timeout, encoder plausibility."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flexbridge.common.states import FaultCause, FsmState
from flexbridge.slave import (
    board_status,
    control,
    motor_model,
    motors,
    plausibility,
    silence,
    stall,
    verdict,
)
from flexbridge.slave.config import MotorSettings, SlaveConfig
from flexbridge.slave.cpustat import CpuClock, CpuTimes
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.plausibility import MotionCheck, MotionWatch
from flexbridge.slave.schedule import FixedRate

HEAD = SlaveConfig().motors.head
CHECK = MotionCheck(bound=3.0, credit=0.5, accel=140, decel=300)
TIMED_OUT = int(p.Status.COMMAND_TIMEOUT_LATCHED | p.Status.ERROR_ACTIVE)


def link(owner: str, *, silent_s: float, tick_late_s: float) -> verdict.Verdict | None:
    return silence.link_verdict(
        owner,
        alive=True,
        silent_s=silent_s,
        timeout_s=0.1,
        tick_late_s=tick_late_s,
        period_s=0.005,
    )


def board(state: FsmState, *, simulated: bool = False) -> verdict.Verdict | str | None:
    return board_status.board_timeout_action(
        state,
        TIMED_OUT,
        0x10,
        unfed_s=0.134,
        board_timeout_s=0.1,
        last_stall=(0.02, 0.120),
        simulated=simulated,
    )


def test_silence_within_the_timeout_is_fine_and_beyond_it_names_the_master() -> None:
    assert link("m1", silent_s=0.099, tick_late_s=0.0) is None
    v = link("m1", silent_s=0.104, tick_late_s=0.0005)
    assert v is not None
    assert v.cause is FaultCause.COMMAND_TIMEOUT
    assert v.counter == "watchdog_timeouts"
    assert "master m1 for 104 ms" in v.detail
    assert "the slave's loop was on time" in v.detail


def test_a_silence_the_slave_caused_by_running_late_is_judged_on_the_next_tick() -> None:
    # 130 ms since the last command, but this tick ran 40 ms late: 90 ms of real silence
    assert link("m1", silent_s=0.130, tick_late_s=0.040) is None
    # late, but the master was silent for longer than the timeout anyway
    v = link("m1", silent_s=0.200, tick_late_s=0.040)
    assert v is not None
    assert v.cause is FaultCause.COMMAND_TIMEOUT


def test_a_lost_token_is_master_lost_whatever_the_silence() -> None:
    v = silence.link_verdict(
        "m1", alive=False, silent_s=0.0, timeout_s=0.1, tick_late_s=0.0, period_s=0.005
    )
    assert v is not None
    assert (v.cause, v.counter) == (FaultCause.MASTER_LOST, "master_lost")


def test_an_overrun_faults_only_while_the_instrument_moves() -> None:
    assert stall.overrun_verdict(0.049, 0.05, FsmState.TELEOP) is None
    v = stall.overrun_verdict(0.080, 0.05, FsmState.TELEOP)
    assert v is not None
    assert v.cause is FaultCause.LOOP_OVERRUN
    assert "the slave stalled" in v.detail
    assert "80.0 ms late" in v.detail
    for state in (FsmState.IDLE, FsmState.INIT, FsmState.FAULT):
        assert stall.overrun_verdict(0.5, 0.05, state) is None


def test_a_board_timeout_is_cleared_in_idle_and_a_named_fault_in_teleop() -> None:
    assert board(FsmState.IDLE) == "clear"
    v = board(FsmState.TELEOP)
    assert isinstance(v, verdict.Verdict)
    assert v.cause is FaultCause.BOARD_TIMEOUT
    assert "board 0x10" in v.detail
    assert "nothing for 134 ms: the slave stalled" in v.detail
    assert "120 ms late" in v.detail
    assert "simulated" not in v.detail
    sim = board(FsmState.TELEOP, simulated=True)
    assert isinstance(sim, verdict.Verdict)
    assert "simulated bench" in sim.detail


def test_a_board_fed_in_time_that_timed_out_blames_the_bus() -> None:
    v = board_status.board_timeout_action(
        FsmState.TELEOP,
        TIMED_OUT,
        0x11,
        unfed_s=0.021,
        board_timeout_s=0.1,
        last_stall=None,
        simulated=False,
    )
    assert isinstance(v, verdict.Verdict)
    assert "did not arrive" in v.detail


def test_other_board_errors_are_not_a_timeout_to_clear() -> None:
    for extra in (
        p.Status.RESET,
        p.Status.MOTOR_FAULT_LATCHED,
        p.Status.NO_POWER,
        p.Status.CRC_ERROR,
    ):
        flags = TIMED_OUT | int(extra)
        action = board_status.board_timeout_action(
            FsmState.IDLE,
            flags,
            0x10,
            unfed_s=0.2,
            board_timeout_s=0.1,
            last_stall=None,
            simulated=False,
        )
        assert action is None  # fault_from_status names these
    assert (
        board_status.board_timeout_action(
            FsmState.IDLE,
            0,
            0x10,
            unfed_s=0.2,
            board_timeout_s=0.1,
            last_stall=None,
            simulated=False,
        )
        is None
    )


def test_frames_are_due_on_change_or_keepalive() -> None:
    assert motors.frame_due([10, 0], [0, 0], 0.001, 0.02)
    assert not motors.frame_due([0, 0], [0, 0], 0.019, 0.02)
    assert motors.frame_due([0, 0], [0, 0], 0.020, 0.02)


def test_the_ramp_follows_the_motoron_limits() -> None:
    ramp = p.ramp
    kw = {"accel": (140, 140), "decel": (300, 300)}
    assert ramp(0.0, 800.0, 0.010, **kw) == 140.0  # 140 per 10 ms
    assert ramp(0.0, 800.0, 0.100, **kw) == 800.0
    assert ramp(800.0, 0.0, 0.010, **kw) == 500.0  # deceleration toward zero
    assert ramp(100.0, -800.0, 0.010, **kw) == 0.0  # a change of sign stops first
    assert ramp(0.0, -800.0, 0.010, **kw) == -140.0
    assert ramp(0.0, 800.0, 0.001, accel=(0, 0), decel=(0, 0)) == 800.0  # no limit


@given(
    duty=st.floats(-0.95, 0.95).filter(lambda d: abs(d) > 0.02),
    vin=st.floats(6.0, 16.0),
    static=st.floats(0.0, 0.1),
)
def test_travel_rate_inverts_the_feedforward(duty: float, vin: float, static: float) -> None:
    m = dataclasses.replace(HEAD, static_duty=static)
    rate = motor_model.travel_rate(duty * 800, m, vin)
    if rate == 0.0:
        assert abs(duty) <= static
        return
    again = control.feedforward_duty(rate, m, vin)
    assert again == pytest.approx(duty, abs=1e-9)


def _run(
    target: int,
    seconds: float,
    *,
    seen: float,
    motor: MotorSettings = HEAD,
    stalled: bool = False,
    dt: float = 0.005,
) -> tuple[float, float | None, float]:
    """Drive ``target`` for ``seconds``; the encoder reports ``seen`` of the true travel.

    The true motor follows the board's ramp with its time constant (Euler steps of 0.1 ms,
    not the check's own exact lag). Returns (true travel, unseen travel at the fault or
    None, true travel at the fault).
    """
    w = MotionWatch()
    true, board, rate = 0.0, 0.0, 0.0
    fine = 0.0001
    for _ in range(round(seconds / dt)):
        step = 0.0
        for _ in range(round(dt / fine)):
            board = p.ramp(board, target, fine, accel=(140, 140), decel=(300, 300))
            rate += (
                (motor_model.travel_rate(board, motor, 12.0) - rate) * fine / motor.time_constant_s
            )
            step += rate * fine
        true += 0.0 if stalled else step
        w, unseen = plausibility.check_motion(
            w,
            segments=((dt, target),),
            measured=0.0 if stalled else step * seen,
            vin_v=12.0,
            motor=motor,
            limits=CHECK,
            held=stalled,
        )
        if unseen is not None:
            return true, unseen, true
    return true, None, true


@pytest.mark.parametrize("speed", [16, 48, 200, 800, -48, -800])
def test_a_stuck_encoder_faults_within_the_bound_at_any_duty(speed: int) -> None:
    _, unseen, at_fault = _run(speed, 5.0, seen=0.0)
    assert unseen is not None, f"speed {speed}: never detected"
    assert unseen >= 3.0
    # the joint really moved about the bound: at most one step of travel beyond it
    rate = abs(motor_model.travel_rate(speed, HEAD, 12.0))
    assert abs(at_fault) <= 3.0 + rate * 0.005 + 1e-9


@pytest.mark.parametrize("seen", [0.0, 0.2, 0.4])
def test_a_slipping_encoder_faults(seen: float) -> None:
    _, unseen, _ = _run(400, 5.0, seen=seen)
    assert unseen is not None


@pytest.mark.parametrize("seen", [0.55, 0.8, 1.0, 1.3])
def test_a_healthy_or_merely_slow_motor_never_faults(seen: float) -> None:
    true, unseen, _ = _run(400, 5.0, seen=seen)
    assert unseen is None
    assert abs(true) > 100  # it really moved a lot


def test_a_stalled_motor_is_not_expected_to_move() -> None:
    _, unseen, _ = _run(800, 5.0, seen=0.0, stalled=True)
    assert unseen is None


def test_an_encoder_jump_is_judged_over_the_time_between_reads() -> None:
    # 6 counts over the 5 ms between two reads is a plausible 1200 counts/s ...
    assert plausibility.jump_verdict("head", 6, 0.005, 5400.0) is None
    # ... the same 6 counts really read 0.8 ms apart would be too fast for any motor
    assert plausibility.jump_verdict("head", 6, 0.0008, 5400.0) is not None
    v = plausibility.jump_verdict("head", -360, 0.005, 5400.0)
    assert v is not None
    assert v.cause is FaultCause.ENCODER_JUMP
    assert "-360 counts" in v.detail
    assert "between reads" in v.detail


def test_the_schedule_is_absolute_and_skips_what_cannot_be_caught_up() -> None:
    s = FixedRate(0.005, 100.0)
    assert s.remaining(100.0) == pytest.approx(0.005)
    t = s.tick(100.0052)
    assert t.skipped == 0
    assert t.late_s == pytest.approx(0.0002)
    assert s.deadline == pytest.approx(100.010)  # no drift from the late tick
    t = s.tick(100.0321)  # 22 ms late: four ticks cannot be caught up
    assert t.skipped == 4
    assert t.late_s == pytest.approx(0.0221)
    assert s.deadline == pytest.approx(100.035)
    with pytest.raises(ValueError, match="period"):
        FixedRate(0.0, 0.0)


def test_the_side_that_was_silent_is_told_by_the_masters_own_stamps() -> None:
    s = silence.explain_silence("m1", seq_gap=1, stamp_gap_s=0.140, arrival_gap_s=0.142)
    assert (s.kind, s.side) == ("unsent", "master")
    assert "sent nothing for 140 ms" in s.text
    s = silence.explain_silence("m1", seq_gap=1, stamp_gap_s=0.010, arrival_gap_s=0.130)
    assert (s.kind, s.side) == ("held_up", "link")
    assert "arrived 130 ms apart" in s.text


def test_a_seq_that_jumped_tells_commands_lost_from_commands_never_sent() -> None:
    # a 2.3 s cut: the master kept sending at 100 Hz, and the first command to arrive after
    # it is stamped 2.3 s after the last one before: by the stamps alone, an idle master
    s = silence.explain_silence("m1", seq_gap=231, stamp_gap_s=2.3, arrival_gap_s=2.3)
    assert (s.kind, s.side) == ("lost", "link")
    assert "230 of its commands never arrived" in s.text
    s = silence.explain_silence("m1", seq_gap=-40, stamp_gap_s=5.0, arrival_gap_s=5.0)
    assert (s.kind, s.side) == ("unsent", "master")
    assert "new run" in s.text


def test_a_motor_is_held_when_its_current_says_so_and_the_sense_can_tell() -> None:
    m = HEAD  # stall current 1.6 A, no-load 0.1 A; the sense reads in steps of 0.161 A
    step = p.CURRENT_MA_PER_COUNT / 1000

    def held(counts: int, speed: int) -> bool:
        return motor_model.is_held(counts * step, speed, 12.0, m, fraction=0.5)

    assert held(6, 400)  # held at half duty: 0.9 A reads 6 steps
    assert not held(1, 400)  # turning freely: the no-load current, one step
    assert not held(3, 400)  # loaded, but well under what holding it would draw
    assert held(2, 80)  # held at 10 % duty: 0.26 A reads 2 steps
    assert not held(1, 80)
    # at 2 % duty holding it would add 0.03 A, under one step: it cannot be told, so free
    assert not held(1, 16)
    assert not held(6, 0)  # not driven: nothing to hold


def test_a_stall_is_blamed_on_whoever_took_the_time() -> None:
    window, cpus = 0.100, 2  # a 100 ms tick window on two CPUs: 200 ms of CPU time

    def cause(busy: float, idle: float, steal: float, own: float) -> str:
        return stall.stall_cause(CpuTimes(busy, idle, steal, own), window, cpus)

    assert cause(0.01, 0.19, 0.0, 0.005).startswith("the machine paused")
    assert "other programs kept the CPUs busy (92%" in cause(0.195, 0.005, 0.0, 0.01)
    assert "hypervisor" in cause(0.05, 0.05, 0.10, 0.0)
    assert "the slave's own threads held the CPU (70 ms)" in cause(0.08, 0.06, 0.0, 0.07)
    # the accounting lags: only half the window counted yet, all of it busy elsewhere
    assert "other programs kept the CPUs busy (97%" in cause(0.098, 0.0, 0.0, 0.003)
    assert stall.stall_cause(None, window, cpus).startswith("no CPU accounting")
    # the way out: the machine's pause is the machine's; others' load, realtime priority
    assert cause(0.01, 0.19, 0.0, 0.005).endswith(stall.MACHINE_PAUSED)
    assert cause(0.05, 0.05, 0.10, 0.0).endswith(stall.MACHINE_PAUSED)
    assert "--realtime-priority" not in cause(0.195, 0.005, 0.0, 0.01)  # it has it already
    unprioritized = stall.stall_cause(
        CpuTimes(0.195, 0.005, 0.0, 0.01), window, cpus, realtime=False
    )
    assert unprioritized.endswith(
        "start it with --realtime-priority 20 (docs/slave.md, "
        "Realtime scheduling) and other programs cannot hold it back"
    )
    v = stall.overrun_verdict(0.08, 0.05, FsmState.TELEOP, "the machine paused")
    assert v is not None
    assert v.detail.endswith("(bound 50 ms): the machine paused")


def test_the_cpu_clock_reads_this_machines_accounting() -> None:
    clock = CpuClock()
    first = clock.sample()
    sum(range(2_000_000))  # some CPU time of our own
    second = clock.sample()
    clock.close()
    assert first is not None
    assert second is not None
    lost = second - first
    assert lost.own > 0
    assert lost.busy >= 0
    assert lost.idle >= 0
    assert clock.sample() is None  # closed
    assert CpuClock("/nonexistent/stat").sample() is None


def test_travel_in_the_grasp_direction_is_never_unseen() -> None:
    closing = dataclasses.replace(CHECK, grasp_direction=1)  # +speed closes here
    w = MotionWatch()
    for _ in range(1000):
        w, unseen = plausibility.check_motion(
            w,
            segments=((0.005, 400),),
            measured=0.0,
            vin_v=12.0,
            motor=HEAD,
            limits=closing,
            held=False,
        )
        assert unseen is None
    w = MotionWatch()  # the other way the same encoder is judged as ever
    for _ in range(1000):
        w, unseen = plausibility.check_motion(
            w,
            segments=((0.005, -400),),
            measured=0.0,
            vin_v=12.0,
            motor=HEAD,
            limits=closing,
            held=False,
        )
        if unseen is not None:
            break
    assert unseen is not None


def test_motion_against_the_command_is_lag_not_evidence_against_the_encoder() -> None:
    """A reversal: the board already drives the new way, the motor still turns the old way
    for a time constant. That travel explains nothing, but it must not count as unseen
    travel on top of the commanded one (it once did, twice over, and a full-speed rod
    reversal faulted encoder_stuck)."""

    def step(measured: float) -> MotionWatch:
        return plausibility.check_motion(
            MotionWatch(speed=100.0),  # the board's ramp is past zero, the new way
            segments=((0.005, 300),),
            measured=measured,
            vin_v=12.0,
            motor=HEAD,
            limits=CHECK,
            held=False,
        )[0]

    still, back = step(0.0), step(-0.8)  # the motor still turning the old way
    assert still.unseen > 0.0
    assert back.unseen == pytest.approx(still.unseen)
