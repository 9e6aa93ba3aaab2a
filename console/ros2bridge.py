"""``flexbridge ros2``: the instrument's state as ROS 2 messages, for zenoh-bridge-ros2dds.

It subscribes to one instrument's ``measured_js``, ``setpoint_js``, ``jaw/measured_js``
and ``operating_state`` and republishes each as CDR (``sensor_msgs/msg/JointState``,
``crtk_msgs/msg/OperatingState``; :mod:`flexbridge.console.ros2types`) on
``<namespace>/<prefix>/<id>/<topic>``, encoding ``application/cdr``. zenoh-bridge-ros2dds
run with ``namespace: "/<namespace>"`` shows them to ROS 2 as ``/<prefix>/<id>/<topic>``
(docs/ros2.md). It never publishes on the instrument's own keys and never sends a
command: the copies live under another first chunk.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence
from typing import Any

from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    seconds,
)
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Message
from flexbridge.common.session import cdr_encoding, open_session, state_qos
from flexbridge.common.signals import stop_on_signals
from flexbridge.console.ros2types import DEFAULT_NAMESPACE, ROS_TOPICS, RosTopic, ros_topics, to_cdr
from flexbridge.console.ros2types import typestore as ros_typestore
from flexbridge.console.topics import STATE_TOPICS
from flexbridge.console.watch import LIVE_BACKLOG, Watch, presence_name


class Republisher:
    """Turns one instrument's state messages into CDR puts (one publisher per topic)."""

    def __init__(self, session: Any, keys: Keys, namespace: str = DEFAULT_NAMESPACE) -> None:
        """Declare a publisher for each ROS topic of ``keys``' instrument.

        Raises:
            ValueError: a namespace that would put the copies on the instrument's keys.
        """
        self.keys = keys
        self.topics: dict[str, RosTopic] = ros_topics(keys, namespace)
        for where in self.topics.values():
            if where.key.startswith(keys.base + "/"):
                raise ValueError(f"{where.key}: the ROS copies must not use the instrument's keys")
        self.counts: dict[str, int] = dict.fromkeys(self.topics, 0)
        self.errors = 0
        self._lock = threading.Lock()
        self._pubs = {
            name: session.declare_publisher(
                where.key, encoding=cdr_encoding(where.ros_type), **state_qos()
            )
            for name, where in self.topics.items()
        }

    def message(self, topic: str, msg: Message) -> None:
        """One state message: convert and put its CDR copy."""
        pub = self._pubs.get(topic)
        if pub is None:
            return
        try:
            converted = to_cdr(msg, self.keys.instrument)
            if converted is None:
                return
            pub.put(converted[1])
        except (ProtocolError, ValueError, OSError):
            with self._lock:
                self.errors += 1
            return
        with self._lock:
            self.counts[topic] += 1

    def close(self) -> None:
        """Undeclare the publishers."""
        for pub in self._pubs.values():
            pub.undeclare()


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge ros2``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Republish an instrument's state as ROS 2 messages (CDR) for "
        "zenoh-bridge-ros2dds; never publishes to the instrument.",
    )
    add_instrument_arguments(parser)
    parser.add_argument(
        "--namespace",
        default=DEFAULT_NAMESPACE,
        help="first chunk of the CDR copies' keys; run the ROS 2 bridge with namespace "
        f"/<this> (default {DEFAULT_NAMESPACE})",
    )
    parser.add_argument("--seconds", type=seconds, help="stop after this long (default: SIGINT)")
    add_console_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge ros2") -> int:
    """Entry point of ``flexbridge ros2``."""
    args = build_parser(prog).parse_args(argv)
    try:
        keys = Keys(instrument=args.instrument, prefix=args.prefix)
        ros_topics(keys, args.namespace)  # a bad namespace is refused before anything opens
    except ValueError as e:
        return error(prog, e, 2)
    # a ConfigError (a missing extra, a bad flag) or a SessionError ends in the dispatcher
    ros_typestore()
    settings, profile = console_network(args)
    with stop_on_signals() as stop, open_session(settings, "console", profile) as session:
        rep = Republisher(session, keys, args.namespace)
        topics = {t: STATE_TOPICS[t] for t in ROS_TOPICS}
        watch = Watch(
            session,
            keys.prefix,
            keys.instrument,
            lambda _i, topic, _now, msg: rep.message(topic, msg),
            topics=topics,
            presence=presence_name("ros2", profile.identity),
            backlog=LIVE_BACKLOG,
        )
        for where in rep.topics.values():
            print(f"ros2: {where.topic} ({where.ros_type}) on {where.key}", file=sys.stderr)
        print(f"ros2: republishing {keys.base}", file=sys.stderr, flush=True)
        stop.wait(args.seconds)
        watch.close()
        rep.close()
    counts = ", ".join(f"{t} {n}" for t, n in rep.counts.items())
    print(f"republished: {counts}; conversion errors {rep.errors}")
    return 0
