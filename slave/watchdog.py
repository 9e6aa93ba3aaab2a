"""The slave's safety judgments, as pure functions: who went silent, who stalled, what lies.

Nothing here reads a clock or touches the hardware; the loop (:mod:`flexbridge.slave.node`)
measures and carries out. Each judgment returns a :class:`Verdict` naming the true cause
(the FAULT the loop enters) or None.

* **Command silence** (:func:`link_verdict`): the owner's liveliness token is gone
  (``master_lost``), or no valid ``servo_jv`` for longer than the command timeout
  (``command_timeout``). A command waiting in the inbox counts as heard: the loop takes it
  before it judges. A silence measured across the slave's own late tick is not the
  master's: it is judged again on the next, on-time tick.
* **Slave stall** (:func:`overrun_verdict`): a tick that ran later than the bound is a
  ``loop_overrun`` while the instrument moves (TELEOP); in other states every speed is
  already zero, so it is counted and reported only. :func:`stall_cause` says who took
  the time: other programs, the hypervisor, or nobody here (the machine paused).
* **The boards' own timeout** (:func:`board_timeout_action`): a board whose command
  timeout latched was not fed by the slave. In TELEOP that is a FAULT ``board_timeout``
  naming the gap; in IDLE, where every speed is zero already, it is cleared and counted.
* **Encoder plausibility** (:func:`check_motion`, :func:`jump_verdict`): the travel each
  motor should have made, from the speeds the slave sent (the board's ramp, the motor
  model and the drive train), is compared with what its encoder reports. Travel
  commanded but not seen accumulates; a stuck or slipping encoder is a FAULT once that
  reaches a bounded travel, whatever the duty.
* **The board keep-alive rule** (:func:`frame_due`): a board's speeds are sent when they
  change or when the keep-alive interval has passed.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from flexbridge.common.states import FaultCause, FsmState
from flexbridge.slave.config import MotorSettings
from flexbridge.slave.cpustat import CpuTimes
from flexbridge.slave.motoron import protocol as p


@dataclass(frozen=True, slots=True)
class Verdict:
    """A fault the loop must enter.

    Attributes:
        cause: the FAULT cause.
        detail: who or what, how long, how far.
        counter: the diagnostics counter the event raises ('' for none).
    """

    cause: FaultCause
    detail: str
    counter: str = ""


# --- command silence ---


def link_verdict(
    owner: str,
    *,
    alive: bool,
    silent_s: float,
    timeout_s: float,
    tick_late_s: float,
    period_s: float,
) -> Verdict | None:
    """In TELEOP: whether the owner went away or went silent for longer than the timeout.

    ``silent_s`` is the time since the owner's newest valid command arrived (a command
    still waiting in the inbox included). ``tick_late_s`` is how late this tick ran: a
    silence that only exceeds the timeout because the slave itself was late is not judged
    now (the Zenoh thread may hold a command the stalled process has not delivered yet).
    """
    if not alive:
        return Verdict(
            FaultCause.MASTER_LOST, f"master {owner}'s liveliness token is gone", "master_lost"
        )
    if silent_s <= timeout_s:
        return None
    if tick_late_s > period_s and silent_s - tick_late_s <= timeout_s:
        return None  # the slave was the one stalled: judge on the next tick
    return Verdict(
        FaultCause.COMMAND_TIMEOUT,
        f"no valid servo_jv from master {owner} for {silent_s * 1000:.0f} ms "
        f"(timeout {timeout_s * 1000:.0f} ms): the master or the link went silent; "
        f"the slave's loop was on time (this tick {max(0.0, tick_late_s) * 1000:.1f} ms late)",
        "watchdog_timeouts",
    )


@dataclass(frozen=True, slots=True)
class Silence:
    """Who was silent, told once the master is heard again after a ``command_timeout``.

    Attributes:
        kind: ``lost`` (the master kept sending: its seq jumped, so commands were sent and
            never arrived), ``unsent`` (its seq and its own stamps both show a pause: it
            sent nothing) or ``held_up`` (seq and stamps continuous, the arrival late: the
            link or the slave's receiving side held the commands up).
        text: the log line's words.
    """

    kind: str
    text: str

    @property
    def side(self) -> str:
        """``master`` when the master itself was silent, else ``link``."""
        return "master" if self.kind == "unsent" else "link"


def explain_silence(
    master: str, *, seq_gap: int, stamp_gap_s: float, arrival_gap_s: float
) -> Silence:
    """Who was silent, from the commands before and after a ``command_timeout``.

    ``seq_gap`` is the difference of the two commands' seq (1: none between them was
    sent), ``stamp_gap_s`` the gap between their stamps (the master's own clock: a
    difference, so clock offsets cancel), ``arrival_gap_s`` the gap between their arrivals
    at the slave. Stamps alone cannot tell a command lost from one never sent; the seq can.
    A seq that went back is a new run of the master: it stopped and started again.
    """
    if seq_gap < 1:
        return Silence(
            "unsent",
            f"master {master} resumed as a new run (its seq began again): it stopped; the "
            f"slave heard nothing for {arrival_gap_s * 1000:.0f} ms",
        )
    if seq_gap > 1:
        return Silence(
            "lost",
            f"master {master} resumed: {seq_gap - 1} of its commands never arrived (its seq "
            f"jumped by {seq_gap} over {stamp_gap_s * 1000:.0f} ms of its own stamps): it "
            f"kept sending and the link lost them; the slave heard nothing for "
            f"{arrival_gap_s * 1000:.0f} ms",
        )
    if stamp_gap_s >= 0.5 * arrival_gap_s:
        return Silence(
            "unsent",
            f"master {master} resumed: its own stamps and seq show it sent nothing for "
            f"{stamp_gap_s * 1000:.0f} ms (it stalled or stopped), the slave heard nothing "
            f"for {arrival_gap_s * 1000:.0f} ms",
        )
    return Silence(
        "held_up",
        f"master {master} resumed: it kept sending (its stamps {stamp_gap_s * 1000:.0f} ms "
        f"apart, its seq continuous) but its commands arrived {arrival_gap_s * 1000:.0f} ms "
        "apart: the link or the slave's receiving side held them up",
    )


# --- slave stall ---


MACHINE_PAUSED = (
    "not a fault of flexbridge or the instrument: the machine stopped running it; run again"
)
"""Said after a stall that the hypervisor or the host caused."""
NOT_REALTIME = (
    "the slave runs without realtime priority: start it with --realtime-priority 20 "
    "(docs/slave.md, Realtime scheduling) and other programs cannot hold it back"
)
"""Said after a stall that other programs caused, when the slave is not under SCHED_FIFO."""


def stall_cause(lost: CpuTimes | None, window_s: float, cpus: int, *, realtime: bool = True) -> str:
    """Who took the time a late tick lost, from the CPU accounting, and what to do about it.

    ``lost`` is the machine's CPU time between the previous tick and this one (summed over
    ``cpus`` CPUs), ``window_s`` that interval. The accounting counts in 10 ms steps, so
    only shares of a long window mean something. ``realtime``: whether the slave runs
    under SCHED_FIFO (if not, the way out of other programs' load is to ask for it).
    """
    if lost is None or window_s <= 0:
        return "no CPU accounting to tell who took the time"
    # shares of the time the accounting has caught up with (it lags by up to a tick
    # per CPU), or of the window's capacity when it has caught nothing yet
    accounted = lost.busy + lost.idle + lost.steal
    capacity = accounted if accounted > 0 else window_s * cpus
    others = max(0.0, lost.busy - lost.own)
    if lost.steal >= 0.3 * capacity:
        return f"the hypervisor took the CPUs (steal {lost.steal * 1000:.0f} ms); {MACHINE_PAUSED}"
    if lost.idle >= 0.5 * capacity:
        return (
            f"the machine paused: its CPUs were idle {lost.idle / capacity:.0%} of the "
            f"time while the slave was due (the host or hypervisor held it back); {MACHINE_PAUSED}"
        )
    if others >= 0.5 * capacity:
        advice = "" if realtime else f"; {NOT_REALTIME}"
        return f"other programs kept the CPUs busy ({others / capacity:.0%} of them){advice}"
    if lost.own >= 0.5 * window_s:
        # a pause of the whole machine is booked to whichever thread was on the CPU
        return (
            f"the slave's own threads held the CPU ({lost.own * 1000:.0f} ms): its own "
            "work, or the machine pausing while they ran"
        )
    return (
        f"unclear (CPUs {lost.busy / capacity:.0%} busy, {lost.idle / capacity:.0%} idle, "
        f"{lost.steal / capacity:.0%} stolen, slave {lost.own * 1000:.0f} ms)"
    )


def overrun_verdict(
    late_s: float, bound_s: float, state: FsmState, cause: str = ""
) -> Verdict | None:
    """A tick that ran ``late_s`` after its deadline: a FAULT only while the instrument moves."""
    if late_s <= bound_s or state is not FsmState.TELEOP:
        return None
    return Verdict(
        FaultCause.LOOP_OVERRUN,
        f"the slave stalled: a cycle ran {late_s * 1000:.1f} ms late "
        f"(bound {bound_s * 1000:g} ms)" + (f": {cause}" if cause else ""),
    )


# --- the boards' own command timeout ---

_OTHER_ERRORS = int(
    p.Status.PROTOCOL_ERROR
    | p.Status.CRC_ERROR
    | p.Status.MOTOR_FAULT_LATCHED
    | p.Status.NO_POWER_LATCHED
    | p.Status.RESET
    | p.Status.MOTOR_FAULTING
    | p.Status.NO_POWER
)


def only_timed_out(flags: int) -> bool:
    """The board's only error is its own command timeout."""
    return bool(flags & p.Status.COMMAND_TIMEOUT_LATCHED) and not flags & _OTHER_ERRORS


def board_timeout_action(
    state: FsmState,
    flags: int,
    address: int,
    *,
    unfed_s: float,
    board_timeout_s: float,
    last_stall: tuple[float, float] | None,
    simulated: bool,
) -> Verdict | Literal["clear"] | None:
    """What to do about a board that reports ``flags``: None, ``"clear"`` or a FAULT.

    Only a latched command timeout with no other error is judged here (every other flag
    is :func:`~flexbridge.slave.motors.fault_from_status`'s). ``unfed_s`` is the longest
    gap the slave left between two frames to that board recently; ``last_stall`` is
    ``(seconds ago, seconds late)`` of the slave's worst recent late tick.
    """
    if not only_timed_out(flags):
        return None
    if state is FsmState.IDLE:
        return "clear"
    if unfed_s >= board_timeout_s * 0.9:
        why = f"the slave sent it nothing for {unfed_s * 1000:.0f} ms: the slave stalled"
        if last_stall is not None:
            why += f" (a cycle ran {last_stall[1] * 1000:.0f} ms late {last_stall[0]:.1f} s ago)"
    else:
        why = (
            f"the slave fed it every {unfed_s * 1000:.0f} ms at most: its frames did not "
            "arrive (bus or wiring)"
        )
    if simulated:
        why += (
            "; simulated bench: its boards and plant run inside the slave's process, so a "
            "starved process starves them too"
        )
    return Verdict(
        FaultCause.BOARD_TIMEOUT,
        f"board 0x{address:02X} stopped its motors by its own "
        f"{board_timeout_s * 1000:.0f} ms command timeout; {why}",
    )


# --- the keep-alive rule ---


def frame_due(target: list[int], sent: list[int], since_sent_s: float, keepalive_s: float) -> bool:
    """A board's speeds are sent when they changed or the keep-alive interval has passed."""
    return target != sent or since_sent_s >= keepalive_s


# --- encoder plausibility ---


def travel_rate(board_speed: float, m: MotorSettings, vin_v: float | None) -> float:
    """The travel rate (mm/s or deg/s) a board speed drives: the feed-forward's inverse.

    ``duty = speed / 800`` (with the motor's direction), less the static duty that only
    overcomes friction, times the free speed at this supply, through the drive train.
    """
    duty = board_speed / p.SPEED_MAX * m.direction
    magnitude = abs(duty) - m.static_duty
    if magnitude <= 0:
        return 0.0
    rps = math.copysign(magnitude, duty) * m.free_speed_rps * m.supply_scale(vin_v)
    t = m.transmission
    return rps / t.gear_ratio * t.units_per_output_rev


def is_held(
    current_a: float,
    board_speed: float,
    vin_v: float | None,
    m: MotorSettings,
    *,
    fraction: float,
    resolution_a: float = p.CURRENT_MA_PER_COUNT / 1000,
) -> bool:
    """Whether a driven motor is held still (a grasp, a hard stop), judged by its current.

    A DC motor held still at duty d draws about ``d * stall_current_a`` (scaled by the
    supply); turning freely, little more than its no-load current. So a motor drawing,
    above its no-load current, at least ``fraction`` of what it would draw held, and at
    least one step of the current sense (``resolution_a``: less is not a measurement), is
    held. At a duty so low that holding it would not raise the current by a step, a hold
    cannot be told from free running: it counts as free.
    """
    duty = abs(board_speed) / p.SPEED_MAX
    if duty == 0.0:
        return False
    held_a = duty * m.stall_current_a * m.supply_scale(vin_v)
    return abs(current_a) - m.no_load_current_a >= max(fraction * held_a, resolution_a)


LAG_SPAN = (0.0, 1.0)
"""The motor's real time constant is known only as at most the configured one (a motor
turns up faster as it warms, or unloaded): the check predicts the travel for each of these
multiples of the configured one and believes the prediction that the encoder contradicts
least. A healthy motor lies between them; a stuck encoder contradicts them all."""


@dataclass(frozen=True, slots=True)
class MotionWatch:
    """One motor's plausibility state.

    Attributes:
        speed: the board's speed as its ramp makes it (the prediction).
        unseen: travel the speeds sent should have made and the encoder has not reported
            (mm or deg; never negative).
    """

    speed: float = 0.0
    unseen: float = 0.0
    rates: tuple[float, ...] = (0.0,) * len(LAG_SPAN)
    """The motor's travel rate (mm/s or deg/s) for each time constant it may have
    (:data:`LAG_SPAN`)."""


@dataclass(frozen=True, slots=True)
class MotionCheck:
    """The bounds of :func:`check_motion` for one motor.

    Attributes:
        bound: unseen travel that is a FAULT (mm or deg).
        credit: the encoder explains commanded travel at 1 / credit of what it reports,
            so a motor running as slowly as ``credit`` of its model's speed (load,
            friction, a low supply) never accumulates; below that it does.
        accel: the board's acceleration limit; decel its deceleration limit.
        jump_counts_per_s: a count rate no motor reaches (:func:`jump_verdict`).
        grasp_direction: +1 or -1, the direction of travel in which the motor closes on
            what it holds (the gripper closing); 0 for none.
    """

    bound: float
    credit: float
    accel: int
    decel: int
    jump_counts_per_s: float = math.inf
    grasp_direction: int = 0


def ramp_pieces(
    speed: float, target: float, dt: float, *, accel: int, decel: int
) -> tuple[float, list[tuple[float, float, float]]]:
    """The board's speed over ``dt`` toward ``target``, as linear pieces, exactly.

    The same rules as :func:`~flexbridge.slave.motoron.protocol.ramp` (deceleration while
    the speed shrinks toward zero, acceleration while it grows, a change of sign through
    zero), followed through every change of rule within ``dt``. Returns the speed at the
    end and the pieces ``(seconds, speed at start, speed at end)``.
    """
    pieces: list[tuple[float, float, float]] = []
    left = dt
    while left > 0 and speed != target:
        same_side = (speed > 0 and target > 0) or (speed < 0 and target < 0)
        if speed != 0 and not (same_side and abs(target) > abs(speed)):
            limit, goal = decel, (target if same_side else 0.0)
        else:
            limit, goal = accel, target
        if limit == 0:
            speed = goal  # no limit: the board jumps there
            continue
        per_s = limit / p.RAMP_PERIOD_S
        need = abs(goal - speed) / per_s
        if need > left:
            end = speed + math.copysign(per_s * left, goal - speed)
            pieces.append((left, speed, end))
            return end, pieces
        pieces.append((need, speed, goal))
        speed, left = goal, left - need
    if left > 0:
        pieces.append((left, speed, speed))
    return speed, pieces


def lagged(rate: float, r0: float, r1: float, h: float, tau: float) -> tuple[float, float]:
    """A first-order lag's travel over ``h`` and its rate at the end, exactly.

    The input rate goes linearly from ``r0`` to ``r1`` over ``h`` seconds; the output
    starts at ``rate`` and follows with time constant ``tau`` (0: no lag).
    """
    mean = 0.5 * (r0 + r1) * h
    if tau <= 0:
        return mean, r1
    slope = (r1 - r0) / h if h > 0 else 0.0
    offset = rate - r0 + slope * tau  # the transient's size at the start
    decay = math.exp(-h / tau)
    return mean - slope * tau * h + offset * tau * (1 - decay), r1 - slope * tau + offset * decay


def ramp_travel(
    watch: MotionWatch,
    segments: Sequence[tuple[float, int]],
    *,
    accel: int,
    decel: int,
    motor: MotorSettings,
    vin_v: float | None,
) -> tuple[tuple[float, ...], MotionWatch]:
    """The travel the speeds sent drive over ``segments``, and the prediction at the end.

    ``segments`` are ``(seconds, the speed the board was sent)`` in order; the board ramps
    from ``watch.speed`` through each, and the motor follows the board with its
    mechanical time constant (each of :data:`LAG_SPAN` times the configured one) from
    ``watch.rates``. The board's travel rate is piecewise linear in its speed (linear,
    less the static duty's dead band), so each ramp piece is cut at the dead band's
    edges, and each cut passes through the lag, exactly. Returns the travel for each time
    constant and the next watch (its unseen travel unchanged).
    """
    knee = motor.static_duty * p.SPEED_MAX
    taus = [k * motor.time_constant_s for k in LAG_SPAN]
    speed, rates = watch.speed, list(watch.rates)
    travel = [0.0] * len(taus)
    for seconds, target in segments:
        speed, pieces = ramp_pieces(speed, float(target), seconds, accel=accel, decel=decel)
        for h, v0, v1 in pieces:
            lo, hi = min(v0, v1), max(v0, v1)
            knees = sorted(k for k in (-knee, knee) if lo < k < hi)
            cuts = [v0, *(reversed(knees) if v1 < v0 else knees), v1]
            for a, b in itertools.pairwise(cuts):
                ra, rb = travel_rate(a, motor, vin_v), travel_rate(b, motor, vin_v)
                share = h if hi == lo else h * abs(b - a) / (hi - lo)
                for i, tau in enumerate(taus):
                    moved, rates[i] = lagged(rates[i], ra, rb, share, tau)
                    travel[i] += moved
    return tuple(travel), MotionWatch(speed, watch.unseen, tuple(rates))


def check_motion(
    watch: MotionWatch,
    *,
    segments: Sequence[tuple[float, int]],
    measured: float,
    vin_v: float | None,
    motor: MotorSettings,
    limits: MotionCheck,
    held: bool,
) -> tuple[MotionWatch, float | None]:
    """One step: the next watch and, when the unseen travel reached the bound, that travel.

    ``segments`` cover the time between the two encoder reads: ``(seconds, the speed the
    board was sent)`` in order, each speed from the moment it was written (a command
    applied between ticks, a frame written late in a starved tick), not from the read
    before it. ``measured`` is the travel the encoder reported between the reads. The
    motor follows the board with a time constant known only as a bound (:data:`LAG_SPAN`):
    of the predictions, the one the encoder contradicts least is believed, so a healthy
    motor turning ahead of or behind the configured time constant through a reversal is
    not suspect, while a stuck encoder (no motion) or one counting the wrong way
    contradicts every prediction alike. A ``held`` motor (:func:`is_held`: by an object
    or a stop) is not expected to move. Travel commanded in ``limits.grasp_direction``
    (the gripper closing) is never counted as unseen, because a gentle grasp at low duty
    cannot be told from a stuck encoder by the current; a stuck encoder there closes the
    jaws as the operator asks, and the next opening finds it.
    """
    if sum(seconds for seconds, _ in segments) <= 0:
        return watch, None
    expected, after = ramp_travel(
        watch,
        segments,
        accel=limits.accel,
        decel=limits.decel,
        motor=motor,
        vin_v=vin_v,
    )
    if held:  # not expected to move (the prediction runs on: a motor misjudged held while
        return after, None  # it accelerates from rest draws the current of one held)
    if any(e * limits.grasp_direction > 0 for e in expected):
        return after, None
    unseen = max(0.0, watch.unseen + min(_unseen(e, measured, limits.credit) for e in expected))
    if unseen >= limits.bound:
        return MotionWatch(after.speed, 0.0, after.rates), unseen
    return MotionWatch(after.speed, unseen, after.rates), None


def _unseen(expected: float, measured: float, credit: float) -> float:
    """The unseen travel one prediction adds: commanded travel the encoder did not explain.

    With nothing commanded, motion is the motor coasting on, and explains nothing away.
    Motion against the prediction explains nothing, and is no further evidence against
    the encoder than no motion at all.
    """
    along = (measured if expected > 0 else -measured) if expected != 0.0 else abs(measured)
    return abs(expected) - max(0.0, along) / credit


def jump_verdict(
    role: str, delta_counts: int, read_dt_s: float, max_counts_per_s: float
) -> Verdict | None:
    """A count change faster than the motor can turn, over the time between the two reads."""
    if read_dt_s <= 0 or abs(delta_counts) <= max_counts_per_s * read_dt_s + 1:
        return None
    return Verdict(
        FaultCause.ENCODER_JUMP,
        f"{role} encoder jumped {delta_counts:+d} counts in {read_dt_s * 1000:.1f} ms "
        f"between reads (at most {max_counts_per_s * read_dt_s:.0f} possible)",
        "encoder_faults",
    )
