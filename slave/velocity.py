"""A motor's rate from the times of its encoder's edges, not from counts per tick.

A 12-count encoder turning slowly changes by a count every few ticks, so counts per tick
(the one-tick finite difference) is mostly 0 with a spike of a whole count over one
tick. Here each count change is timed (the kernel stamps every GPIO edge event; the sim
bench interpolates its own), and the rate is the counts between two edges over the
time between them:

* **Moving** (a new edge since the last read): the counts from a reference edge to the
  newest, over the time between them. The reference is the newest earlier edge at least
  ``counts`` counts or ``window_s`` seconds back, whichever comes first (the oldest kept
  when neither is reached yet), so a fast joint averages over a few counts (a whole
  quadrature cycle, which cancels the spacing error of its four edges) and a slow one over
  its last edge interval. The figure is the mean rate over that span: its lag is about
  half the span.
* **Between edges** (none since the last read): the rate stands while the next edge is
  not yet due; once it is overdue, the joint cannot be turning faster than one count in
  the time since the last edge, so the rate is at most that: a joint that stops reads a
  falling rate, never its last speed.
* **At rest**: no edge for ``stop_s`` seconds is zero. The slowest rate told from rest is
  one count per ``stop_s``. The first edge after rest reads the mean rate since the edge
  before it (low: nothing tells when the joint started); the second, its true rate.
* **A reversal** (the newest count moved the other way) reads zero, where the speed
  passed through it, and starts the history again from that edge: a rate never spans the
  turn, and an encoder chattering on one edge at rest reads zero.

A source that cannot time edges gives the reads' times instead: the same method, with
the read's timing error (its duration and the loop's jitter) in every edge time.
Everything here is pure: :meth:`EdgeRate.update` takes the reading and the time.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class RateWindow:
    """How :class:`EdgeRate` chooses its span.

    Attributes:
        counts: a span of this many counts is enough (4: a whole quadrature cycle).
        window_s: ... and so is this long a span, whatever its count.
        stop_s: no edge for this long reads zero.
    """

    counts: int = 4
    window_s: float = 0.010
    stop_s: float = 0.300


class EdgeRate:
    """One encoder's rate in counts per second, from the times of its count changes."""

    __slots__ = ("_edges", "_window", "direction", "rate")

    def __init__(self, window: RateWindow) -> None:
        """No edge seen yet: the rate is zero."""
        self._window = window
        self._edges: deque[tuple[float, int]] = deque()
        """(time, count) of the count's changes, oldest first: the span's candidates."""
        self.direction = 0
        """+1 or -1: the way the latest count change went (0 before any)."""
        self.rate = 0.0
        """The latest estimate (counts/s)."""

    def update(self, count: int, edge_t: float, now: float) -> float:
        """Take a reading: ``count``, the time of its latest change ``edge_t``, at ``now``.

        ``edge_t`` is ignored when ``count`` is the count already known (no new edge).
        Returns the rate (counts/s).
        """
        edges = self._edges
        if not edges:
            edges.append((edge_t, count))
            return self.rate
        last_t, last_c = edges[-1]
        if count != last_c and edge_t > last_t:
            self._edge(count, edge_t, last_c)
        elif count == last_c:
            self._between(now - last_t)
        else:  # a count change stamped no later than the last: keep the count, not the time
            edges[-1] = (last_t, count)
        return self.rate

    def _edge(self, count: int, edge_t: float, last_c: int) -> None:
        edges, w = self._edges, self._window
        direction = 1 if count > last_c else -1
        if self.direction and direction != self.direction:
            # a reversal: the edge crossed back is where the speed passed zero, and no span
            # across it is a rate (an encoder chattering on an edge at rest included)
            edges.clear()
            edges.append((edge_t, count))
            self.direction = direction
            self.rate = 0.0
            return
        self.direction = direction
        edges.append((edge_t, count))
        # the reference: the newest earlier edge far enough back (counts or time)
        ref = 0
        for i in range(len(edges) - 2, -1, -1):
            t, c = edges[i]
            if abs(count - c) >= w.counts or edge_t - t >= w.window_s:
                ref = i
                break
        for _ in range(ref):
            edges.popleft()
        t0, c0 = edges[0]
        self.rate = (count - c0) / (edge_t - t0)

    def _between(self, since_edge_s: float) -> None:
        if since_edge_s >= self._window.stop_s:
            self.rate = 0.0
            return
        if since_edge_s > 0 and abs(self.rate) * since_edge_s > 1.0:
            # the next edge is overdue: slower than one count in the time since the last
            self.rate = (1.0 if self.rate > 0 else -1.0) / since_edge_s
