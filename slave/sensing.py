"""Sensing: the encoders read and timed, the motors' rates, the estimate, and plausibility.

Each read is stamped with the loop clock before and after it (:class:`ReadTime`): the
counts were taken somewhere in between, and a thread can wait for the GIL or a CPU on
either side of the read, for milliseconds on a busy machine. Each motor's rate comes
from the times of its encoder's edges (:mod:`.velocity`), which the source stamps
(the kernel, on the Pi), or else from the reads' midpoints. From two reads come the
joints' estimate (:mod:`.estimate`), and the plausibility checks of
:mod:`.plausibility` (a jump over the longest the interval can have been, motion that the
speeds sent should have made over its best estimate). A check that fails is returned as
what it found, never acted on here: the supervisor decides what it means.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from flexbridge.common.counters import Counter
from flexbridge.common.states import FaultCause
from flexbridge.slave import motor_model, plausibility, verdict
from flexbridge.slave.config import ROTATION_ROLES, SlaveConfig
from flexbridge.slave.encoders import EncoderError, EncoderSource
from flexbridge.slave.estimate import Estimate, estimate
from flexbridge.slave.motors import MotorBank
from flexbridge.slave.velocity import EdgeRate

GRASP_DIRECTION = {"gripper": -1}
"""Motors that close on what they hold, and which way: the gripper closes as dL shrinks."""


@dataclass(frozen=True, slots=True)
class ReadTime:
    """When an encoder read began and ended: the counts were taken in between."""

    before: float
    after: float

    @property
    def midpoint(self) -> float:
        """The best estimate of when the counts were taken."""
        return 0.5 * (self.before + self.after)

    def since(self, previous: ReadTime) -> float:
        """The best estimate of the time between two reads (their midpoints).

        The error of one interval is at most half of both reads' durations, and it does not
        add up: the midpoints' differences telescope over consecutive reads.
        """
        return self.midpoint - previous.midpoint

    def longest_since(self, previous: ReadTime) -> float:
        """The longest the time between two reads can have been."""
        return self.after - previous.before


@dataclass(frozen=True, slots=True)
class Implausible:
    """A motor that moved less than its speeds say: its encoder, unless its board explains.

    Attributes:
        role: the motor.
        board: the address of its board, whose status may explain it (stopped, failed).
        verdict: the encoder fault it is when the board does not.
    """

    role: str
    board: int
    verdict: verdict.Verdict


Finding = verdict.Verdict | Implausible
"""What a read can find: an encoder jump (a fault), or motion that went unseen."""


class Sensing:
    """The encoders' counts and the state derived from them, one read per cycle."""

    def __init__(
        self,
        cfg: SlaveConfig,
        bank: MotorBank,
        encoders: EncoderSource,
        clock: Callable[[], float],
    ) -> None:
        """Sensing for the motors of ``bank`` through ``encoders``; nothing read yet."""
        self.cfg = cfg
        self.bank = bank
        self.encoders = encoders
        self.clock = clock
        e, b = cfg.encoders, cfg.boards
        self.limits = {
            role: plausibility.MotionCheck(
                bound=e.unseen_travel_deg if role in ROTATION_ROLES else e.unseen_travel_mm,
                credit=e.speed_credit,
                accel=b.accel,
                decel=b.decel,
                jump_counts_per_s=m.free_speed_rps
                * m.transmission.counts_per_motor_rev
                * e.jump_margin,
                grasp_direction=GRASP_DIRECTION.get(role, 0),
            )
            for role, m in bank.motors.items()
        }
        self.est: Estimate | None = None
        self.counts: dict[str, int] = {}
        self.read_t = ReadTime(0.0, 0.0)
        """When the encoders were last read (loop clock)."""
        self.motion = {role: plausibility.MotionWatch() for role in bank.motors}
        self._sent = dict.fromkeys(bank.motors, 0)
        """Each motor's speed in effect at the last read (the start of the next interval)."""
        self.rps: dict[str, float] = dict.fromkeys(bank.motors, 0.0)
        """Each motor's shaft speed (rev/s, the joint's sign), from its edges' times."""
        window = cfg.encoders.rate_window()
        self.rates = {role: EdgeRate(window) for role in bank.motors}

    def _read(self) -> tuple[dict[str, int], dict[str, float], ReadTime]:
        """The counts, the times of their latest edges, and when they were read."""
        before = self.clock()
        try:
            counts = self.encoders.read()
            edges = self.encoders.edge_times()  # as of that read
        except Exception as e:
            raise EncoderError(f"encoders cannot be read: {type(e).__name__}: {e}") from e
        return counts, edges, ReadTime(before, self.clock())

    def prime(self) -> None:
        """INIT's read: every motor has a count, and the predictions start from rest.

        Raises:
            LookupError: a motor without an encoder reading.
            EncoderError: the encoders cannot be read.
        """
        self.counts, edges, self.read_t = self._read()
        missing = set(self.bank.motors) - set(self.counts)
        if missing:
            raise LookupError(f"no encoder reading for {', '.join(sorted(missing))}")
        self._rates(self.counts, edges, self.read_t)
        self.est = self._estimate(self.counts)
        self.at_rest()

    def at_rest(self, board: int | None = None) -> None:
        """The motors (of ``board``, or all) stopped: their predictions start again from rest."""
        for role, m in self.bank.motors.items():
            if board is None or m.board == board:
                self.motion[role] = plausibility.MotionWatch()
                self.bank.take_changes(role, float("inf"))
                self._sent[role] = self.bank.sent_speed(role)

    def sense(self, *, check: bool) -> Finding | None:
        """Read the encoders, update the rates and the estimate; ``check``: judge them too.

        Raises:
            EncoderError: the encoders cannot be read.
        """
        counts, edges, read = self._read()
        previous = self.read_t
        segments = {role: self._segments(role, previous, read) for role in self.bank.motors}
        found = None
        if self.counts and check:
            found = self._check(counts, segments, read.longest_since(previous))
        self._rates(counts, edges, read)
        self.counts, self.read_t = counts, read
        self.est = self._estimate(counts)
        return found

    def _rates(self, counts: dict[str, int], edges: dict[str, float], read: ReadTime) -> None:
        """Each motor's rate from its edges' times (the read's midpoint where not stamped)."""
        mid = read.midpoint
        for role, m in self.bank.motors.items():
            t = m.transmission
            counts_per_s = self.rates[role].update(counts[role], edges.get(role, mid), read.after)
            self.rps[role] = t.direction * counts_per_s / t.counts_per_motor_rev

    def _estimate(self, counts: dict[str, int]) -> Estimate:
        c = self.cfg
        return estimate(counts, c.motors, c.bending.geometry, c.gripper.geometry)

    def _segments(self, role: str, previous: ReadTime, read: ReadTime) -> list[tuple[float, int]]:
        """The speeds the motor's board was sent between two reads: (seconds, speed) in order.

        Each speed counts from when its frame was written (a command applied between
        ticks, a frame written late in a starved tick), not from the read before it.
        """
        start, end = previous.midpoint, read.midpoint
        segments = []
        speed, cursor = self._sent[role], start
        for written, new in self.bank.take_changes(role, end):
            at = min(end, max(cursor, written))
            if at > cursor:
                segments.append((at - cursor, speed))
            speed, cursor = new, at
        if end > cursor:
            segments.append((end - cursor, speed))
        self._sent[role] = speed
        return segments

    def _check(
        self,
        counts: dict[str, int],
        segments: dict[str, list[tuple[float, int]]],
        longest_dt: float,
    ) -> Finding | None:
        """Jumps over the longest the interval can have been; motion over its best estimate."""
        for role, m in self.bank.motors.items():
            delta = counts[role] - self.counts[role]
            limits = self.limits[role]
            jump = plausibility.jump_verdict(role, delta, longest_dt, limits.jump_counts_per_s)
            if jump is not None:
                return jump
            board = self.bank.boards[m.board]
            self.motion[role], unseen = plausibility.check_motion(
                self.motion[role],
                segments=segments[role],
                measured=m.transmission.rate(delta),  # the travel of delta counts
                vin_v=board.vin,
                motor=m,
                limits=limits,
                held=motor_model.is_held(
                    self.bank.current_a.get(role, 0.0),
                    self.motion[role].speed,
                    board.vin,
                    m,
                    fraction=self.cfg.encoders.held_fraction,
                ),
            )
            if unseen is not None:
                return Implausible(role, m.board, self._stuck(role, unseen))
        return None

    def _stuck(self, role: str, unseen: float) -> verdict.Verdict:
        unit = "deg" if role in ROTATION_ROLES else "mm"
        return verdict.Verdict(
            FaultCause.ENCODER_STUCK,
            f"{role} encoder stuck or slipping: the speeds sent should have moved it "
            f"{unseen:.2f} {unit} more than its encoder reports (bound "
            f"{self.limits[role].bound:g} {unit}; sent speed "
            f"{self.bank.sent_speed(role):+d} of 800)",
            Counter.ENCODER_FAULTS,
        )
