"""Encoder counts to joint travel: the drive train between a motor and what it moves.

A Pololu Romi magnetic encoder gives 12 counts per motor revolution with 4x quadrature
decoding; the gearbox divides the motor speed by ``gear_ratio``; the output drives a lead
screw, a spool or a rotating joint that moves ``units_per_output_rev`` per output turn
(mm for the gripper slider and the tendons, degrees for a rotation joint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexbridge.common.config import setting


@dataclass(frozen=True, slots=True)
class Transmission:
    """A motor's drive train.

    Attributes:
        counts_per_motor_rev: encoder counts per motor-shaft revolution, 4x decoded.
        gear_ratio: motor revolutions per output revolution.
        units_per_output_rev: travel per output revolution (mm or deg).
        direction: +1 or -1; the sign that makes positive counts positive travel.
        zero_counts: the count at which the travel is zero (the home position).
    """

    counts_per_motor_rev: float = setting(
        12.0, "encoder counts per motor revolution, 4x decoded (Romi: 12)", range=(1, 100_000)
    )
    gear_ratio: float = setting(
        120.0, "motor revolutions per output revolution", range=(0.01, 10_000)
    )
    units_per_output_rev: float = setting(
        1.0, "travel per output revolution (mm, or deg for a rotation)", range=(1e-6, 100_000)
    )
    direction: int = setting(1, "sign that makes positive counts positive travel", choices=(1, -1))
    zero_counts: int = setting(0, "encoder count at zero travel (home)", range=(-(2**40), 2**40))

    def __post_init__(self) -> None:
        """Reject a drive train that cannot convert counts to travel."""
        for name in ("counts_per_motor_rev", "gear_ratio", "units_per_output_rev"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: must be finite and > 0")
        if self.direction not in (1, -1):
            raise ValueError(f"direction = {self.direction!r}: must be 1 or -1")

    @property
    def units_per_count(self) -> float:
        """Travel of one encoder count: the resolution of the joint estimate."""
        return self.units_per_output_rev / (self.counts_per_motor_rev * self.gear_ratio)

    def travel(self, counts: int | float) -> float:
        """Travel (mm or deg) at an encoder reading."""
        return self.direction * (counts - self.zero_counts) * self.units_per_count

    def counts(self, travel: float) -> float:
        """The encoder reading (not rounded) at which the joint has moved ``travel``."""
        return self.zero_counts + self.direction * travel / self.units_per_count

    def rate(self, counts_per_s: float) -> float:
        """Joint speed (mm/s or deg/s) from an encoder count rate."""
        return self.direction * counts_per_s * self.units_per_count
