"""Speed follows the link: the slave's probes, their answers, and the curve to a speed scale.

The slave learns the round trip by measuring it itself. It puts a :class:`LinkPing` with
a random nonce about 20 times a second; every master answers at once on its own key with
a :class:`LinkPong` that carries the nonce back; the slave takes the time between its own
send and the answer's arrival on its own monotonic clock. Nothing a master says about
time is used. An answer can only arrive after its ping has been received, so no sender
(an impostor included) can make the round trip look shorter than the link makes it: a
forged, replayed or delayed answer is refused or makes the link look worse, which lowers
the speed limits and never raises them.

:func:`link_scale` turns the window's figures into the fraction of the speed limits the
slave allows; :class:`ScaleLimiter` lets it fall at once and rise slowly. Pure but for
:class:`Prober`'s lock (its answers come from Zenoh's threads).
"""

from __future__ import annotations

import secrets
import threading
from collections import deque
from dataclasses import dataclass

from flexbridge.common.counters import Counter
from flexbridge.common.link import LinkStats, RoundTrips
from flexbridge.common.messages import LinkPing, LinkPong
from flexbridge.slave.config import LinkSettings

MAX_PEERS = 32
"""Masters whose answers are timed (the slave's own limit on masters, MAX_MASTERS)."""


def _curve(x: float, good: float, floor: float, floor_fraction: float) -> float:
    """1 up to ``good``, linear down to ``floor_fraction`` at ``floor``, flat after."""
    if x <= good:
        return 1.0
    if x >= floor:
        return floor_fraction
    return 1.0 - (1.0 - floor_fraction) * (x - good) / (floor - good)


def link_scale(cfg: LinkSettings, stats: LinkStats, loss: float) -> tuple[float, str]:
    """The fraction of the speed limits allowed for these figures, and why.

    No answers in the window is 0 (``unmeasured``): a link the slave cannot measure is
    treated as a bad one.
    """
    if not cfg.enabled:
        return 1.0, "scaling off"
    if stats.samples == 0 or stats.rtt_p90_s is None:
        return 0.0, f"unmeasured: no answer to the probes in {cfg.window_s:g} s"
    rtt_ms = stats.rtt_p90_s * 1000.0
    jitter_ms = (stats.jitter_s or 0.0) * 1000.0
    holds = (
        (rtt_ms > cfg.hold_rtt_ms, f"rtt p90 {rtt_ms:.0f} ms > {cfg.hold_rtt_ms:g} ms"),
        (jitter_ms > cfg.hold_jitter_ms, f"jitter {jitter_ms:.0f} ms > {cfg.hold_jitter_ms:g} ms"),
        (loss > cfg.hold_loss, f"{loss:.0%} of the probes unanswered > {cfg.hold_loss:.0%}"),
    )
    for over, why in holds:
        if over:
            return 0.0, f"hold: {why}"
    by_rtt = _curve(rtt_ms, cfg.good_rtt_ms, cfg.floor_rtt_ms, cfg.floor_fraction)
    by_jitter = _curve(jitter_ms, cfg.good_jitter_ms, cfg.floor_jitter_ms, cfg.floor_fraction)
    scale = min(by_rtt, by_jitter)
    if scale >= 1.0:
        return 1.0, "good"
    worse = f"rtt p90 {rtt_ms:.0f} ms" if by_rtt <= by_jitter else f"jitter {jitter_ms:.1f} ms"
    return scale, f"degraded: {worse}"


class ScaleLimiter:
    """The applied scale: follows a fall at once, a rise at ``recover_per_s`` at most.

    The first measured link is taken as it is (a slave that has just started has nothing
    to recover from); every later rise is slow, so that a link that has just misbehaved
    must stay good for a while before the joints get their full speed back.
    """

    def __init__(self, recover_per_s: float, start: float = 0.0) -> None:
        """Start at ``start`` (0: nothing moves until the link has been measured)."""
        self.recover_per_s = recover_per_s
        self.value = start
        self._t: float | None = None
        self._measured = False

    def step(self, now: float, target: float, measured: bool = True) -> float:
        """The scale at ``now`` toward ``target`` (``measured``: from a measured link)."""
        dt = 0.0 if self._t is None else max(0.0, now - self._t)
        self._t = now
        if measured and not self._measured:
            self._measured = True
            self.value = target
        elif target <= self.value:
            self.value = target
        else:
            self.value = min(target, self.value + self.recover_per_s * dt)
        return self.value


@dataclass(frozen=True, slots=True)
class _Sent:
    seq: int
    nonce: int
    t: float


class Prober:
    """The probes sent and the answers timed, per master (thread-safe)."""

    def __init__(self, cfg: LinkSettings) -> None:
        """No probe sent yet."""
        self.cfg = cfg
        self._lock = threading.Lock()
        self._seq = 0
        keep = max(8, int(cfg.ping_rate_hz * cfg.window_s * 2))
        self._sent: deque[_Sent] = deque(maxlen=keep)
        self._by_seq: dict[int, _Sent] = {}
        self._trips: dict[str, RoundTrips] = {}
        self._answered: dict[str, set[int]] = {}
        self._first: dict[str, int] = {}
        """Each master's first answered probe: it cannot have answered the ones before."""

    def ping(self, now: float) -> LinkPing:
        """The next probe, sent at ``now``."""
        with self._lock:
            self._seq += 1
            sent = _Sent(self._seq, secrets.randbits(64), now)
            if len(self._sent) == self._sent.maxlen:
                old = self._sent[0]
                self._by_seq.pop(old.seq, None)
                for seen in self._answered.values():
                    seen.discard(old.seq)
            self._sent.append(sent)
            self._by_seq[sent.seq] = sent
            return LinkPing(stamp_mono=now, seq=sent.seq, nonce=sent.nonce)

    def answer(self, pong: LinkPong, key_id: str | None, now: float) -> Counter | None:
        """Time one answer; the counter of the rule it breaks, or None when it counts."""
        if pong.master != key_id:
            return Counter.REJECTED_IDENTITY
        with self._lock:
            sent = self._by_seq.get(pong.seq)
            if sent is None or sent.nonce != pong.nonce:
                return Counter.REJECTED_LINK_PONG  # never sent, too old, or forged
            seen = self._answered.get(pong.master)
            if seen is None:
                if len(self._answered) >= MAX_PEERS:
                    return Counter.REJECTED_TOO_MANY_MASTERS
                seen = self._answered[pong.master] = set()
                self._trips[pong.master] = RoundTrips(self.cfg.window_s)
                self._first[pong.master] = pong.seq
            if pong.seq in seen:
                return Counter.REJECTED_LINK_PONG  # a replay
            seen.add(pong.seq)
            self._trips[pong.master].add(now, now - sent.t)
            return None

    def forget(self, master: str) -> None:
        """Drop a master's answers (its token went away)."""
        with self._lock:
            self._trips.pop(master, None)
            self._answered.pop(master, None)
            self._first.pop(master, None)

    def view(self, master: str, now: float) -> tuple[LinkStats, float]:
        """``master``'s round trips in the window, and the fraction of probes it left unanswered.

        A probe counts as unanswered once it is older than ``hold_rtt_ms`` (an answer
        slower than that would hold the joints anyway), and only from the master's first
        answer on (before it, the master was not there to hear it).
        """
        with self._lock:
            trips = self._trips.get(master)
            stats = trips.stats(now) if trips is not None else LinkStats()
            seen = self._answered.get(master, set())
            first = self._first.get(master, self._seq + 1)
            start, due = now - self.cfg.window_s, now - self.cfg.hold_rtt_ms / 1000.0
            probes = [s for s in self._sent if start <= s.t <= due and s.seq >= first]
            missed = sum(1 for s in probes if s.seq not in seen)
            return stats, (missed / len(probes) if probes else 0.0)


@dataclass(frozen=True, slots=True)
class LinkVerdict:
    """One judgment of the followed master's link.

    Attributes:
        scale: the fraction of the speed limits applied from now on.
        reason: why (``good``, ``degraded: ...``, ``hold: ...``, ``unmeasured: ...``).
        stats: the window's round trips.
        loss: the fraction of probes left unanswered.
        changed: the reason's kind differs from the last verdict's (worth a log line).
    """

    scale: float
    reason: str
    stats: LinkStats
    loss: float
    changed: bool


class LinkGuard:
    """The probes, the answers and the applied scale, judged every 1/ping_rate."""

    def __init__(self, cfg: LinkSettings) -> None:
        """Nothing measured yet: the scale is 0 (1 with scaling off)."""
        self.cfg = cfg
        self.prober = Prober(cfg)
        self.limiter = ScaleLimiter(cfg.recover_per_s, 0.0 if cfg.enabled else 1.0)
        self.reason = "unmeasured: no probe answered yet" if cfg.enabled else "scaling off"
        self.last_ping: LinkPing | None = None
        """The last probe sent (an in-process master answers it)."""
        self._last = -1e9

    @property
    def scale(self) -> float:
        """The scale applied now."""
        return self.limiter.value

    def due(self, now: float) -> LinkPing | None:
        """The probe to send at ``now``, or None before its time."""
        if now - self._last < 1.0 / self.cfg.ping_rate_hz - 1e-4:
            return None
        self._last = now
        self.last_ping = self.prober.ping(now)
        return self.last_ping

    def judge(self, peer: str | None, now: float) -> LinkVerdict:
        """Judge ``peer``'s link (no peer: unmeasured) and step the applied scale."""
        stats, loss = self.prober.view(peer, now) if peer else (LinkStats(), 0.0)
        target, reason = link_scale(self.cfg, stats, loss)
        scale = self.limiter.step(now, target, measured=stats.samples > 0)
        if scale < target:
            reason = f"recovering to {target:.0%}: {reason}"
        changed = reason.split(":")[0] != self.reason.split(":")[0]
        self.reason = reason
        return LinkVerdict(scale, reason, stats, loss, changed)
