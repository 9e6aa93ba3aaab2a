"""The fixed-rate schedule of the control loop (and of the benchmark's bare loop).

Tick ``n`` is due at ``start + n * period``: an absolute schedule, so small delays never
accumulate into drift. A tick that runs more than a period late skips the ticks that can
no longer be caught up instead of running them back to back, and says how late it was.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Tick:
    """One tick that has come.

    Attributes:
        now: when it ran.
        late_s: how long after its deadline.
        period_s: the time since the previous tick ran.
        skipped: ticks given up because they could not be caught up.
    """

    now: float
    late_s: float
    period_s: float
    skipped: int


class FixedRate:
    """An absolute schedule at one period."""

    def __init__(self, period_s: float, start: float) -> None:
        """Ticks every ``period_s`` after ``start``."""
        if not period_s > 0:
            raise ValueError(f"period {period_s!r}: must be > 0")
        self.period_s = period_s
        self.start = start
        self._n = 1
        self._last = start

    @property
    def deadline(self) -> float:
        """When the next tick is due."""
        return self.start + self._n * self.period_s

    def remaining(self, now: float) -> float:
        """Seconds until the next tick (<= 0: it is due)."""
        return self.deadline - now

    def tick(self, now: float) -> Tick:
        """The tick that runs at ``now``; the schedule moves on to the next one."""
        late = now - self.deadline
        skipped = int(late / self.period_s) if late > self.period_s else 0
        self._n += 1 + skipped
        since, self._last = now - self._last, now
        return Tick(now, late, since, skipped)
