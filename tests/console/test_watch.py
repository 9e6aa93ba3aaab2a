"""The watch behind every console: arrivals queued by Zenoh's callbacks, handed on by its own
thread in order, bounded for a consumer that falls behind, and delivered whole on close."""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Iterator
from typing import Any

from flexbridge.common.keys import Keys
from flexbridge.common.messages import MeasuredJs
from flexbridge.common.session import open_session
from flexbridge.console.watch import Watch
from tests.conftest import connector, has_subscribers, listener
from tests.messages import EXAMPLES
from tests.processes import wait_for

KEYS = Keys("lap1")


def _measured(i: int) -> bytes:
    example = EXAMPLES[MeasuredJs]
    assert isinstance(example, MeasuredJs)
    return dataclasses.replace(example, stamp_mono=float(i)).encode()


@contextlib.contextmanager
def _watched(endpoint: str, on: Any, **kw: Any) -> Iterator[tuple[Watch, Any]]:
    """A watch of lap1 with ``on``, and a publisher of measured_js that it hears."""
    with open_session(listener(endpoint)) as pub_session, open_session(connector(endpoint)) as sub:
        watch = Watch(sub, "flexbridge", "lap1", on, **kw)
        pub = pub_session.declare_publisher(KEYS.measured_js)
        wait_for(lambda: has_subscribers(pub), 10.0, "the watch's subscriber")
        yield watch, pub


def test_messages_reach_the_callback_in_order_on_the_watchs_own_thread(
    loopback_endpoint: str,
) -> None:
    got: list[tuple[str, float]] = []
    threads: set[str] = set()

    def on(_instrument: str, topic: str, _now: float, msg: Any) -> None:
        threads.add(threading.current_thread().name)
        if topic == "measured_js":
            got.append((topic, msg.stamp_mono))

    with _watched(loopback_endpoint, on) as (watch, pub):
        for i in range(200):
            pub.put(_measured(i))
        wait_for(lambda: len(got) == 200, 10.0, "200 measured_js")
        watch.close()
    assert [t for _, t in got] == [float(i) for i in range(200)]
    assert threads == {"watch"}  # never Zenoh's threads
    assert watch.dropped == 0


def test_a_consumer_that_falls_behind_costs_the_oldest_messages_counted_not_memory(
    loopback_endpoint: str,
) -> None:
    release, stuck = threading.Event(), threading.Event()
    got: list[float] = []

    def on(_instrument: str, topic: str, _now: float, msg: Any) -> None:
        if topic == "measured_js":
            stuck.set()
            release.wait(20.0)  # a recorder stuck on its disk, a monitor on its terminal
            got.append(msg.stamp_mono)

    with _watched(loopback_endpoint, on, backlog=10) as (watch, pub):
        pub.put(_measured(0))
        assert stuck.wait(10.0)  # the consumer holds the first
        for i in range(1, 100):
            pub.put(_measured(i))
        wait_for(lambda: watch.dropped >= 89, 10.0, "the arrivals beyond the backlog")
        time.sleep(0.2)  # any still on their way
        assert watch.backlog_peak == 10
        release.set()
        wait_for(lambda: len(got) == 11, 10.0, "the first and the ten kept")
        watch.close()
    # of those that waited only the newest ten were kept, in order; the rest were counted
    assert got == [0.0] + [float(i) for i in range(90, 100)]
    assert watch.dropped == 89


def test_closing_hands_on_everything_that_had_arrived(loopback_endpoint: str) -> None:
    got: list[float] = []

    def on(_instrument: str, topic: str, _now: float, msg: Any) -> None:
        if topic == "measured_js":
            time.sleep(0.002)  # slower than they come: a backlog when close is called
            got.append(msg.stamp_mono)

    with _watched(loopback_endpoint, on) as (watch, pub):
        for i in range(300):
            pub.put(_measured(i))
        wait_for(lambda: watch.arrived == 300, 10.0, "every put handed to the watch")
        watch.close()
        assert len(got) == 300  # close waited for the queue, not only the first


def test_a_consumer_that_raises_on_one_message_is_counted_and_the_watch_goes_on(
    loopback_endpoint: str, caplog: Any
) -> None:
    got: list[float] = []

    def on(_instrument: str, topic: str, _now: float, msg: Any) -> None:
        if topic == "measured_js":
            if msg.stamp_mono == 0.0:
                raise ValueError("a consumer's bug on one message")
            got.append(msg.stamp_mono)

    with _watched(loopback_endpoint, on) as (watch, pub):
        for i in range(5):
            pub.put(_measured(i))
        wait_for(lambda: len(got) == 4, 10.0, "the messages after the one that raised")
        watch.close()
    assert got == [1.0, 2.0, 3.0, 4.0]
    assert watch.consumer_errors == 1
    assert "a consumer's bug on one message" in caplog.text  # logged with its traceback
