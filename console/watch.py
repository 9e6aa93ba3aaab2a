"""Watching instruments: every state topic, the commands and the liveliness tokens.

:class:`Watch` subscribes on an open session to one instrument or to every instrument
under a prefix, keeps the latest of each message per instrument (an
:class:`InstrumentView`) and hands each message to an optional callback. It never
publishes and never queries: any number of watches can run, anywhere.

Zenoh's callbacks only note the arrival (the time, the key and the payload's bytes) and
queue it; one thread of the watch's own decodes, updates the views and calls the
callback, in arrival order. Zenoh's threads are never held by a slow consumer (a recorder
writing and compressing its file), and the decoding's allocations stay in one thread: a
recorder whose every Zenoh thread decoded and wrote (each with its own allocator arena)
took about 15 MB more memory. The arrivals that wait are bounded (``backlog``): once the
consumer is that far behind, the oldest waiting one is dropped for each that arrives and
counted (:attr:`Watch.dropped`), so memory stays bounded and what is handed on is never
older than the backlog. A live view keeps little (:data:`LIVE_BACKLOG`: what it shows is
at most about a second old, as Zenoh's own dropping kept it before); a recorder keeps
:data:`MAX_BACKLOG` and reports what it dropped. A consumer that raises on one message is
logged (with its traceback, the first time and every 100th) and counted
(:attr:`Watch.consumer_errors`), and the watch goes on with the next: one bad message never
ends a recording or a live view.

Figures a watcher can measure on its own clock:

* the command rate: ``servo_jv`` messages per second over the last 2 s;
* the command-to-echo time: from seeing a ``servo_jv`` to seeing the ``setpoint_js`` that
  echoes its seq, both on the watcher's clock. Near the master it is close to the
  master's round-trip time less the first leg; the master's own figure is in its status
  line.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import LinkQuality, Message, OperatingState, ServoJv, SetpointJs
from flexbridge.common.session import is_put
from flexbridge.console.topics import (
    ALIVE,
    TOPICS,
    selector,
    split_key,
    topic_of,
    topic_selector,
)

log = logging.getLogger(__name__)

OnMessage = Callable[[str, str, float, Any], None]
"""(instrument, topic, receive time (monotonic), message or alive dict)."""
CLOSE_S = 5.0
"""How long :meth:`Watch.close` waits for the messages that had arrived to be handed on."""
MAX_BACKLOG = 20_000
"""Messages a recorder's watch holds for a consumer that falls behind: about 38 s of one
instrument's whole traffic (530 messages a second); beyond it the oldest are dropped."""
LIVE_BACKLOG = 500
"""What a live view (a monitor, the Foxglove and ROS 2 bridges) lets wait: under a second
of one instrument's traffic, so what it shows is never seconds late."""


def presence_name(command: str, identity: str = "") -> str:
    """The name a console declares itself by: its certificate's id, else command-host-pid."""
    if identity:
        return identity.split(".", 1)[-1]
    host = re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())
    return f"{command}-{host}-{os.getpid()}"[:64].strip("-.") or command


def percentile(ordered: list[float], q: float) -> float:
    """The ``q`` quantile (nearest rank) of an ascending, non-empty list."""
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


@dataclass
class InstrumentView:
    """What a watcher knows of one instrument."""

    latest: dict[str, Message] = field(default_factory=dict)
    received_at: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    rejected: int = 0
    slave_alive: bool | None = None
    masters: set[str] = field(default_factory=set)
    commands: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    sent: dict[tuple[str, int], float] = field(default_factory=dict)
    echo_s: deque[float] = field(default_factory=lambda: deque(maxlen=500))
    limits: str | None = None
    """The joint limits from the slave's ``info`` (fetched once by the monitor)."""
    links: dict[str, LinkQuality] = field(default_factory=dict)
    """Each end's latest view of the link, by observer (``slave`` or a master's id)."""
    links_at: dict[str, float] = field(default_factory=dict)
    """When each of those arrived (this watcher's clock)."""
    limits_asked_at: float = -1e9

    def masters_seen(self) -> list[str]:
        """Every master known to be connected, sorted.

        The slave's own list (``operating_state.masters``: peer to peer the only source,
        since peers do not relay liveliness tokens) with the tokens this watcher sees itself.
        """
        state = self.latest.get("operating_state")
        known = set(self.masters)
        if isinstance(state, OperatingState):
            known.update(state.masters)
        return sorted(known)

    def command_rate(self, now: float) -> float:
        """servo_jv per second over the last 2 s."""
        recent = [t for t in self.commands if now - t <= 2.0]
        return len(recent) / 2.0

    def echo_ms(self) -> tuple[float, float] | None:
        """(p50, p99) command-to-echo time in ms, or None before any echo."""
        if not self.echo_s:
            return None
        ordered = sorted(self.echo_s)
        return percentile(ordered, 0.5) * 1000, percentile(ordered, 0.99) * 1000


class Watch:
    """Subscriptions for one instrument (``instrument``) or all (None)."""

    def __init__(
        self,
        session: Any,
        prefix: str,
        instrument: str | None,
        on_message: OnMessage | None = None,
        *,
        topics: dict[str, type[Message]] | None = None,
        clock: Callable[[], float] = time.monotonic,
        presence: str | None = None,
        backlog: int = MAX_BACKLOG,
    ) -> None:
        """Subscribe now; :meth:`close` undeclares.

        ``presence``: declare ``alive/monitor/<presence>`` for the instrument watched (not
        with every instrument), so that ``flexbridge list`` shows this monitor.
        ``backlog``: how many arrivals may wait for a consumer that falls behind.
        """
        self.prefix = prefix
        self.instrument = instrument
        self.on_message = on_message
        self.clock = clock
        self.views: dict[str, InstrumentView] = {}
        self.lock = threading.Lock()
        self.topics = TOPICS if topics is None else topics
        self.backlog = backlog
        self.dropped = 0
        """Messages dropped because the consumer was ``backlog`` behind."""
        self.backlog_peak = 0
        """The most messages that waited for the consumer at once."""
        self.arrived = 0
        """Every message Zenoh handed this watch (delivered, waiting or dropped)."""
        self.consumer_errors = 0
        """Arrivals whose handling raised (logged; the watch went on with the next)."""
        self._arrivals: deque[tuple[Callable[[str, Any, float], None], str, Any, float] | None]
        self._arrivals = deque(maxlen=backlog)
        self._ready = threading.Event()
        self._queue_lock = threading.Lock()
        self._worker = threading.Thread(target=self._deliver, name="watch", daemon=True)
        self._worker.start()
        self._subs: list[Any] = []
        if presence and instrument:
            token = Keys(instrument, prefix=prefix).alive("monitor", presence)
            self._subs.append(session.liveliness().declare_token(token))
        for topic, cls in self.topics.items():
            self._subs.append(
                session.declare_subscriber(
                    selector(prefix, instrument, topic_selector(topic)),
                    self._arrival(self._handler(topic, cls), payload=True),
                )
            )
        self._subs.append(
            session.liveliness().declare_subscriber(
                selector(prefix, instrument, "alive/**"),
                self._arrival(self._on_alive, payload=False),
                history=True,
            )
        )

    def _arrival(
        self, handle: Callable[[str, Any, float], None], *, payload: bool
    ) -> Callable[[Any], None]:
        """Zenoh's callback: the arrival, queued for :meth:`_deliver` (payload or put/delete)."""

        def on_sample(sample: Any) -> None:
            now = self.clock()
            data = bytes(sample.payload.to_bytes()) if payload else is_put(sample)
            self._put((handle, str(sample.key_expr), data, now), arrival=True)

        return on_sample

    def _put(
        self,
        item: tuple[Callable[[str, Any, float], None], str, Any, float] | None,
        *,
        arrival: bool = False,
    ) -> None:
        """Queue one arrival (the oldest waiting one dropped and counted when full)."""
        arrivals = self._arrivals
        with self._queue_lock:  # Zenoh calls from several threads: the counts under it
            self.arrived += arrival
            if len(arrivals) == arrivals.maxlen:
                self.dropped += 1  # append drops the oldest
            arrivals.append(item)
            self.backlog_peak = max(self.backlog_peak, len(arrivals))
        self._ready.set()

    def _deliver(self) -> None:
        """The watch's thread: each arrival decoded and handed on, in order, until closed."""
        arrivals = self._arrivals
        while True:
            self._ready.wait()
            self._ready.clear()
            while arrivals:
                item = arrivals.popleft()
                if item is None:
                    return
                handle, key, data, now = item
                try:
                    handle(key, data, now)
                except Exception:  # any consumer's failure: logged, counted, and the next goes on
                    self.consumer_errors += 1
                    n = self.consumer_errors
                    if n == 1 or n % 100 == 0:
                        log.exception("watch: handling %s failed (%d so far); going on", key, n)

    def view(self, instrument: str) -> InstrumentView:
        """The view of one instrument (created empty on first use)."""
        found = self.views.get(instrument)
        if found is None:
            found = self.views[instrument] = InstrumentView()
        return found

    def _handler(self, topic: str, cls: type[Message]) -> Callable[[str, Any, float], None]:
        def on_message(key: str, payload: Any, now: float) -> None:
            where = split_key(self.prefix, key)
            if where is None or topic_of(where[1]) != topic:
                return
            instrument = where[0]
            try:
                msg = cls.decode(payload)
            except ProtocolError:
                with self.lock:
                    self.view(instrument).rejected += 1
                return
            with self.lock:
                v = self.view(instrument)
                v.latest[topic], v.received_at[topic] = msg, now
                v.counts[topic] = v.counts.get(topic, 0) + 1
                if isinstance(msg, ServoJv):
                    v.commands.append(now)
                    v.sent[(msg.master, msg.seq)] = now
                    if len(v.sent) > 4000:
                        for old in list(v.sent)[:2000]:
                            del v.sent[old]
                elif isinstance(msg, LinkQuality):
                    v.links[msg.observer], v.links_at[msg.observer] = msg, now
                elif isinstance(msg, SetpointJs) and msg.master is not None and msg.seq is not None:
                    t0 = v.sent.pop((msg.master, msg.seq), None)
                    if t0 is not None:
                        v.echo_s.append(now - t0)
            if self.on_message is not None:
                self.on_message(instrument, topic, now, msg)

        return on_message

    def _on_alive(self, key: str, alive: Any, now: float) -> None:
        where = split_key(self.prefix, key)
        if where is None:
            return
        instrument, topic = where
        with self.lock:
            v = self.view(instrument)
            if topic.startswith("alive/slave/"):
                v.slave_alive = alive
            elif topic.startswith("alive/master/"):
                (v.masters.add if alive else v.masters.discard)(topic.removeprefix("alive/master/"))
        if self.on_message is not None:
            self.on_message(instrument, ALIVE, now, {"key": key, "alive": alive})

    def close(self) -> None:
        """Undeclare every subscription and the presence token; hand on what had come.

        What had arrived before is delivered (a recorder writes everything it heard), then
        the watch's thread ends.
        """
        for sub in self._subs:
            with contextlib.suppress(Exception):  # closing must not fail on a closed session
                sub.undeclare()
        self._subs = []
        if self._worker.is_alive():
            self._put(None)
            if threading.current_thread() is not self._worker:  # closed from its own callback
                self._worker.join(timeout=CLOSE_S)

    def drain(self, timeout: float = CLOSE_S) -> bool:
        """Wait until every arrival so far has been handed on (tests, summaries)."""
        done = threading.Event()
        self._put((lambda *_: done.set(), "", None, 0.0))
        return done.wait(timeout)
