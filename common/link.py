"""The link's figures over a sliding window: round trips, their jitter, and probe loss.

Pure bookkeeping, shared by the slave (which times its probes' answers) and the master
(which times the echo of its own commands): nothing here reads a clock, every method is
given ``now``. Not thread-safe; the caller holds its lock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import pairwise
from typing import Generic, TypedDict, TypeVar

from flexbridge.common.messages import LinkQuality


class LinkFields(TypedDict):
    """:class:`LinkStats` as the fields of ``LinkQuality`` that carry it."""

    samples: int
    rtt_p50_s: float | None
    rtt_p90_s: float | None
    jitter_s: float | None


@dataclass(frozen=True, slots=True)
class LinkStats:
    """The window's round trips.

    Attributes:
        samples: round trips in the window.
        rtt_p50_s: their median, None without samples.
        rtt_p90_s: their 90th percentile, None without samples.
        jitter_s: the mean absolute change between consecutive round trips (RFC 3550's
            idea, unsmoothed), None below two samples.
    """

    samples: int = 0
    rtt_p50_s: float | None = None
    rtt_p90_s: float | None = None
    jitter_s: float | None = None

    def fields(self) -> LinkFields:
        """The four as ``LinkQuality``'s fields of the same names."""
        return {
            "samples": self.samples,
            "rtt_p50_s": self.rtt_p50_s,
            "rtt_p90_s": self.rtt_p90_s,
            "jitter_s": self.jitter_s,
        }


def _quantile(ordered: list[float], q: float) -> float:
    """The nearest-rank ``q`` quantile of a sorted, non-empty list."""
    return ordered[min(len(ordered) - 1, max(0, round(q * (len(ordered) - 1))))]


V = TypeVar("V", int, float)


class _Window(Generic[V]):
    """Samples with the time each was taken, kept for ``window_s`` (at most ``max_samples``)."""

    def __init__(self, window_s: float, max_samples: int = 4096) -> None:
        """An empty window of ``window_s`` seconds."""
        if window_s <= 0:
            raise ValueError(f"window_s = {window_s}: must be positive")
        self.window_s = window_s
        self._samples: deque[tuple[float, V]] = deque(maxlen=max_samples)

    def _prune(self, now: float) -> list[V]:
        """The samples of the window that ends at ``now``, oldest first."""
        start = now - self.window_s
        while self._samples and self._samples[0][0] < start:
            self._samples.popleft()
        return [v for _, v in self._samples]


class RoundTrips(_Window[float]):
    """Round-trip times with the time each was measured, kept for ``window_s``."""

    def add(self, now: float, rtt_s: float) -> None:
        """One round trip of ``rtt_s`` completed at ``now`` (a negative one is dropped)."""
        if rtt_s >= 0.0:
            self._samples.append((now, rtt_s))

    def stats(self, now: float) -> LinkStats:
        """The figures of the window that ends at ``now``."""
        rtts = self._prune(now)
        if not rtts:
            return LinkStats()
        ordered = sorted(rtts)
        jitter = None
        if len(rtts) > 1:
            jitter = sum(abs(b - a) for a, b in pairwise(rtts)) / (len(rtts) - 1)
        return LinkStats(len(rtts), _quantile(ordered, 0.5), _quantile(ordered, 0.9), jitter)


class SeqLoss(_Window[int]):
    """The fraction of a sender's sequence numbers that never arrived, over a window."""

    def add(self, now: float, seq: int) -> None:
        """``seq`` arrived at ``now``; a seq at or below the last one starts afresh (a restart)."""
        if self._samples and seq <= self._samples[-1][1]:
            self._samples.clear()
        self._samples.append((now, seq))

    def loss(self, now: float) -> float:
        """Missing over expected in the window, 0 when fewer than two arrived."""
        seen = self._prune(now)
        if len(seen) < 2:
            return 0.0
        expected = seen[-1] - seen[0] + 1
        return max(0.0, 1.0 - len(seen) / expected)


def link_words(q: LinkQuality) -> str:
    """One end's view of the link in a few words (the monitor, the master's status line)."""
    if q.rtt_p50_s is None or q.rtt_p90_s is None:
        text = "rtt -"
    else:
        text = f"rtt {q.rtt_p50_s * 1000:.1f}/{q.rtt_p90_s * 1000:.1f} ms"
    if q.jitter_s is not None:
        text += f" jitter {q.jitter_s * 1000:.1f} ms"
    text += f" loss {q.loss:.0%}"
    if q.speed_scale is not None:
        text += f" speed {q.speed_scale:.0%}"
        if q.reason != "good":
            text += f" ({q.reason})"
    return text
