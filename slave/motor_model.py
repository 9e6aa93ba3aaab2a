"""A DC motor through its drive train, as the plausibility checks predict it.

:func:`travel_rate` is the feed-forward's inverse (the travel rate a board speed drives);
:func:`is_held` tells a motor held still (a grasp, a hard stop) by its current.
"""

from __future__ import annotations

import math

from flexbridge.slave.config import MotorSettings
from flexbridge.slave.motoron import protocol as p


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
