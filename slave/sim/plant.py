"""The plant behind the emulated boards: motors, encoders and the joints they move.

For each motor channel, every :meth:`Plant.step`:

1. duty = the board's current speed / 800, scaled by VIN over the nominal supply;
2. the shaft speed follows ``duty * max_speed`` as a first-order lag with the motor's
   time constant (exact for any step length);
3. the shaft angle integrates the speed; the encoder reports ``floor(revs * 12)`` (a
   Romi encoder, 4x decoded; its edges evenly spaced unless ``edge_error`` says not),
   or stays where it was while stuck, or counts only ``slip`` of the motion while
   slipping (a loose magnet or coupling); the time of its latest edge is interpolated
   within the step, as the kernel stamps a GPIO edge event;
4. the output travel (through the channel's :class:`Transmission`) is held inside the
   mechanism's hard stops: at a stop the shaft is held and its speed is zero;
5. the motor current, for the board's current sense, is the DC-motor relation
   ``I = I_stall (duty - speed / max_speed)`` plus the no-load current while driven:
   zero at free-running steady state, the stall current against a hard stop.

Every number is configuration of the simulation, not a claim about the prototype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flexbridge.common.kinematics.transmission import Transmission
from flexbridge.slave.motoron.protocol import SPEED_MAX
from flexbridge.slave.sim.motoron import MotoronEmulator


@dataclass(frozen=True, slots=True)
class MotorModel:
    """A DC gear-motor, seen at the motor shaft.

    Attributes:
        max_speed_rps: free-running shaft speed at full duty and nominal VIN (rev/s).
        time_constant_s: mechanical time constant of the speed response.
        stall_current_a: current at full duty with the shaft held.
        no_load_current_a: current while driven and free-running.
        nominal_vin_v: the supply at which ``max_speed_rps`` holds.
        counts_per_rev: encoder counts per shaft revolution, 4x decoded.
    """

    max_speed_rps: float = 150.0  # 9000 rpm at the motor shaft
    time_constant_s: float = 0.02
    stall_current_a: float = 1.6
    no_load_current_a: float = 0.1
    nominal_vin_v: float = 12.0
    counts_per_rev: int = 12
    edge_error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """Where each of a quadrature cycle's four edges lies off even spacing (in counts, each
    under 0.5): a real encoder's A and B are not exactly 90 degrees apart, nor its duty 50 %."""

    def count_at(self, position: float) -> int:
        """The count at ``position`` (in counts): the last edge at or below it."""
        n = math.floor(position)
        e = self.edge_error
        if not any(e):  # evenly spaced
            return n
        if position < n + e[n % 4]:
            return n - 1
        if position >= n + 1 + e[(n + 1) % 4]:
            return n + 1
        return n

    def edge_of(self, count: int) -> float:
        """Where (in counts) the edge into ``count`` from below lies."""
        e = self.edge_error
        return count + e[count % 4] if any(e) else float(count)


@dataclass
class Channel:
    """One motor on one board, with its drive train and the travel's hard stops."""

    name: str
    board: MotoronEmulator
    motor: int
    transmission: Transmission
    travel_min: float
    travel_max: float
    model: MotorModel = field(default_factory=MotorModel)
    wiring: int = 1
    """+1 or -1: the sign from the board's speed to the shaft's count direction."""
    speed_rps: float = 0.0
    revs: float = 0.0
    counts: int = 0
    stuck: bool = False
    slip: float = 1.0
    """Fraction of the shaft's motion the encoder counts (1: healthy)."""
    current_a: float = 0.0
    edge_t: float | None = None
    """When the encoder's count last changed (plant time); None before its first edge."""
    encoder_revs: float = 0.0
    """The shaft angle the encoder believes (equal to ``revs`` while healthy)."""
    _bounds: tuple[float, float, float, float] | None = field(
        default=None, repr=False, compare=False
    )
    """(travel_min, travel_max, and their shaft angles): recomputed when a stop moves."""

    def revs_bounds(self) -> tuple[float, float]:
        """The shaft angles (revolutions) of the two hard stops, lower first."""
        b = self._bounds
        if b is None or b[0] != self.travel_min or b[1] != self.travel_max:
            lo, hi = sorted((self.revs_at(self.travel_min), self.revs_at(self.travel_max)))
            b = self._bounds = (self.travel_min, self.travel_max, lo, hi)
        return b[2], b[3]

    def __post_init__(self) -> None:
        """Start at zero travel, which must lie between the stops."""
        if (
            not self.travel_min
            <= self.transmission.travel(self.transmission.zero_counts)
            <= self.travel_max
        ):
            raise ValueError(f"{self.name}: zero travel lies outside its hard stops")
        self.revs = self.transmission.zero_counts / self.model.counts_per_rev
        self.encoder_revs = self.revs
        self.counts = self.model.count_at(self.transmission.zero_counts)

    def heal_encoder(self) -> None:
        """End a stuck or slipping encoder: it reads the true shaft angle again."""
        self.stuck, self.slip = False, 1.0
        self.encoder_revs = self.revs
        self.counts = self.model.count_at(self.revs * self.model.counts_per_rev)

    @property
    def travel(self) -> float:
        """Where the joint is now (mm or deg), from the true shaft angle."""
        return self.transmission.travel(self.revs * self.model.counts_per_rev)

    def revs_at(self, travel: float) -> float:
        """The shaft angle (revolutions) at which the joint has moved ``travel``."""
        return self.transmission.counts(travel) / self.model.counts_per_rev


class Plant:
    """Every simulated motor channel, stepped together."""

    def __init__(self, channels: list[Channel], t: float = 0.0) -> None:
        """A plant of ``channels`` (names must be unique), its clock at ``t`` seconds."""
        self.channels = {c.name: c for c in channels}
        if len(self.channels) != len(channels):
            raise ValueError("two plant channels share a name")
        self.t = t
        """The plant's time: where the last step ended (the encoders' edges are stamped in it)."""

    def counts(self, name: str) -> int:
        """The encoder reading of channel ``name`` (the simulated encoder source)."""
        return self.channels[name].counts

    def step(self, dt: float) -> None:
        """Advance every channel by ``dt`` seconds (boards first, so duty is current)."""
        if dt <= 0:
            return
        for board in {id(c.board): c.board for c in self.channels.values()}.values():
            board.advance(self.t + dt)  # the board's ramp at this step's end, not the clock's
        for c in self.channels.values():
            self._step_channel(c, dt, self.t)
        self.t += dt

    @staticmethod
    def _step_channel(c: Channel, dt: float, start: float) -> None:
        m = c.model
        duty = c.wiring * c.board.current_speed(c.motor) / SPEED_MAX
        duty *= c.board.vin_volts / m.nominal_vin_v
        duty = max(-1.0, min(1.0, duty))
        target = duty * m.max_speed_rps
        c.speed_rps = target + (c.speed_rps - target) * math.exp(-dt / m.time_constant_s)
        revs = c.revs + c.speed_rps * dt
        lo, hi = c.revs_bounds()
        if not lo <= revs <= hi:
            revs = min(hi, max(lo, revs))
            c.speed_rps = 0.0
        if not c.stuck:
            before = c.encoder_revs * m.counts_per_rev
            c.encoder_revs += (revs - c.revs) * c.slip
            after = c.encoder_revs * m.counts_per_rev
            counts = m.count_at(after)
            if counts != c.counts and after != before:
                edge = m.edge_of(counts if after > before else counts + 1)
                c.edge_t = start + dt * min(1.0, max(0.0, (edge - before) / (after - before)))
            c.counts = counts
        c.revs = revs
        driven = duty != 0.0
        current = m.stall_current_a * (duty - c.speed_rps / m.max_speed_rps)
        if driven:
            current += math.copysign(m.no_load_current_a, duty)
        c.current_a = current
        c.board.set_motor_current(c.motor, current)
