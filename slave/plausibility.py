"""Encoder plausibility: what each encoder reports, against the travel its motor was driven.

The travel each motor should have made, from the speeds the slave sent (the board's ramp,
the motor model of :mod:`.motor_model` and the drive train), is compared with what its
encoder reports (:func:`check_motion`). Travel commanded but not seen accumulates; a stuck
or slipping encoder is a FAULT once that reaches a bounded travel, whatever the duty. An
encoder that moves more in a cycle than any motor could is a jump (:func:`jump_verdict`).
Pure functions: nothing here reads a clock or touches the hardware.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from flexbridge.common.counters import Counter
from flexbridge.common.states import FaultCause
from flexbridge.slave.config import MotorSettings
from flexbridge.slave.motor_model import travel_rate
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.verdict import Verdict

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
        Counter.ENCODER_FAULTS,
    )
