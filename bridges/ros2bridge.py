"""``flexbridge ros2``: the instrument's state as ROS 2 messages, for zenoh-bridge-ros2dds.

It subscribes to one instrument's ``measured_js``, ``setpoint_js``, ``jaw/measured_js``
and ``operating_state`` and republishes each as CDR (``sensor_msgs/msg/JointState``,
``crtk_msgs/msg/OperatingState``; :mod:`flexbridge.bridges.ros2types`) on
``<namespace>/<prefix>/<id>/<topic>``, encoding ``application/cdr``. zenoh-bridge-ros2dds
run with ``namespace: "/<namespace>"`` shows them to ROS 2 as ``/<prefix>/<id>/<topic>``
(docs/ros2.md). It never publishes on the instrument's own keys: the copies live under
another first chunk.

With ``--inbound`` it also carries ROS 2's commands the other way, as a master of its own
for each instrument (:mod:`flexbridge.bridges.ros2inbound`), and its session is a master's
(``master.<id>`` under the security profile).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import threading
from collections.abc import Sequence
from typing import Any

from flexbridge.bridges.ros2inbound import (
    DEFAULT_ROS_MASTER_ID,
    FreshConnections,
    Inbound,
    InboundSettings,
    RosFeed,
    RosMaster,
    plain_remote,
)
from flexbridge.bridges.ros2types import (
    DEFAULT_NAMESPACE,
    ROS_SOURCES,
    RosTopic,
    ros_forms,
    ros_topics,
)
from flexbridge.bridges.ros2types import typestore as ros_typestore
from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    positive_float,
    seconds,
)
from flexbridge.common.config import InstrumentSettings, ZenohSettings
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Message
from flexbridge.common.realtime import add_realtime_argument
from flexbridge.common.security import profile_for
from flexbridge.common.session import cdr_encoding, effective_endpoints, open_session, state_qos
from flexbridge.common.signals import stop_on_signals
from flexbridge.console.topics import STATE_TOPICS
from flexbridge.console.watch import LIVE_BACKLOG, Watch, presence_name
from flexbridge.master.config import MasterConfig
from flexbridge.master.runtime import configured, slave_command_timeout_ms

SOURCES = {t: STATE_TOPICS[t] for t in sorted(set(ROS_SOURCES.values()))}
"""The flexbridge topics the ROS topics are made from, and their message types."""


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
        """One state message: convert and put its CDR copies."""
        if topic not in SOURCES:
            return
        try:
            forms = ros_forms(msg, topic, self.keys.instrument)
            for suffix, _, cdr in forms:
                self._pubs[suffix].put(cdr)
        except (ProtocolError, ValueError, OSError):
            with self._lock:
                self.errors += 1
            return
        with self._lock:
            for suffix, _, _ in forms:
                self.counts[suffix] += 1

    def consume(self, _instrument: str, topic: str, _now: float, msg: Message) -> None:
        """A :class:`Watch`'s consumer: :meth:`message`."""
        self.message(topic, msg)

    def close(self) -> None:
        """Undeclare the publishers."""
        for pub in self._pubs.values():
            pub.undeclare()


def republish(
    stack: contextlib.ExitStack,
    state: Any,
    ros: Any,
    keys: Keys,
    *,
    namespace: str,
    identity: str,
) -> Republisher:
    """Republish ``keys``' state heard on session ``state`` as CDR on session ``ros``.

    The watch and the publishers are closed with ``stack`` (the watch first).
    """
    rep = Republisher(ros, keys, namespace)
    stack.callback(rep.close)
    watch = Watch(
        state,
        keys.prefix,
        keys.instrument,
        rep.consume,
        topics=SOURCES,
        presence=presence_name("ros2", identity),
        backlog=LIVE_BACKLOG,
    )
    stack.callback(watch.close)
    return rep


_INBOUND_MS_FLAGS: tuple[tuple[str, float, str], ...] = (
    (
        "max_age_s",
        10_000,
        "a servo_jv moves the instrument this long after it arrives, then zeros with the "
        "deadman released; below the slave's command timeout",
    ),
    (
        "hold_s",
        60_000,
        "ROS silent this long while it owns TELEOP: stop commanding, so the slave faults",
    ),
    (
        "max_stamp_age_s",
        3_600_000,
        "refuse a message stamped longer ago than this, or as far ahead",
    ),
    (
        "replay_window_s",
        60_000,
        "refuse unstamped state commands this long after the start or a new Zenoh "
        "connection, when latched history is replayed",
    ),
)
"""The inbound's bounds in ms on the command line: (InboundSettings field, most, help)."""


def _ms_dest(field: str) -> str:
    """``max_age_s`` -> ``max_age_ms`` (flag ``--max-age-ms``): a bound in s, given in ms."""
    return field.removesuffix("_s") + "_ms"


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
    inbound = parser.add_argument_group(
        "inbound (ROS 2 commands the instrument: servo_jv, state_command, teleop/set_scale, "
        "console/operator_present)"
    )
    inbound.add_argument(
        "--inbound",
        action="store_true",
        help="also take ROS 2's commands, as a master of its own for each instrument "
        "(--instrument may list several, comma-separated)",
    )
    inbound.add_argument(
        "--id",
        default=DEFAULT_ROS_MASTER_ID,
        help=f"the master id ROS commands as (default {DEFAULT_ROS_MASTER_ID}; "
        "certificate master.<id>)",
    )
    d = InboundSettings()
    for field, cap_ms, text in _INBOUND_MS_FLAGS:
        default_ms = getattr(d, field) * 1000
        inbound.add_argument(
            "--" + _ms_dest(field).replace("_", "-"),
            type=positive_float(cap_ms),
            default=default_ms,
            help=f"{text} (default {default_ms:g})",
        )
    inbound.add_argument(
        "--require-operator-present",
        action="store_true",
        help="move only while the last console/operator_present (std_msgs/Bool) is true",
    )
    inbound.add_argument(
        "--ros-connect",
        action="append",
        metavar="ENDPOINT",
        help="where zenoh-bridge-ros2dds listens, reached by a plain session of its own "
        "(loopback; repeatable). Without it the ROS keys share the instrument's session "
        "(under the security profile the bridge would then need TLS)",
    )
    inbound.add_argument("--config", metavar="FILE", help="master.toml (command rate, priority)")
    add_realtime_argument(inbound)
    add_console_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge ros2") -> int:
    """Entry point of ``flexbridge ros2``."""
    args = build_parser(prog).parse_args(argv)
    try:
        every = [Keys(instrument=i, prefix=args.prefix) for i in args.instrument.split(",")]
        for keys in every:
            ros_topics(keys, args.namespace)  # a bad namespace is refused before anything opens
    except ValueError as e:
        return error(prog, e, 2)
    if args.inbound:
        return run_inbound(args, every, prog)
    if len(every) > 1:
        return error(prog, "several instruments are for --inbound; run one ros2 per instrument", 2)
    keys = every[0]
    # a ConfigError (a missing extra, a bad flag) or a SessionError ends in the dispatcher
    ros_typestore()
    settings, profile = console_network(args)
    with (
        stop_on_signals() as stop,
        open_session(settings, "console", profile) as session,
        contextlib.ExitStack() as stack,
    ):
        rep = republish(
            stack, session, session, keys, namespace=args.namespace, identity=profile.identity
        )
        for where in rep.topics.values():
            print(f"ros2: {where.topic} ({where.ros_type}) on {where.key}", file=sys.stderr)
        print(f"ros2: republishing {keys.base}", file=sys.stderr, flush=True)
        stop.wait(args.seconds)
    counts = ", ".join(f"{t} {n}" for t, n in rep.counts.items())
    print(f"republished: {counts}; conversion errors {rep.errors}")
    return 0


# --- --inbound: ROS 2 commands the instrument (flexbridge.bridges.ros2inbound) ---


def inbound_config(args: Any, keys: Keys) -> MasterConfig:
    """One instrument's inbound master: the master's own config (:func:`configured`).

    Raises:
        ConfigError: a bad file, id, priority or endpoint.
    """
    instrument = InstrumentSettings(id=keys.instrument, prefix=keys.prefix)
    return dataclasses.replace(configured(args), instrument=instrument)


def run_inbound(args: Any, every: list[Keys], prog: str) -> int:
    """``flexbridge ros2 --inbound``: both directions for each instrument in ``every``."""
    settings = InboundSettings(
        **{f: getattr(args, _ms_dest(f)) / 1000.0 for f, _, _ in _INBOUND_MS_FLAGS},
        require_operator=args.require_operator_present,
    )
    if settings.hold_s <= settings.max_age_s:
        return error(prog, "--hold-ms must be longer than --max-age-ms", 2)
    ros_typestore()  # a missing extra is said before anything opens
    configs = [inbound_config(args, keys) for keys in every]
    cfg = configs[0]
    profile = profile_for(cfg.security, "master", args.id)
    _, connect = effective_endpoints(cfg.zenoh, "master", profile)
    ros_settings = ZenohSettings(connect=tuple(args.ros_connect)) if args.ros_connect else None
    exposed = plain_remote(list(args.ros_connect or connect))
    if exposed and not cfg.security.insecure:
        return error(
            prog,
            f"--inbound would take commands over {exposed[0]} without TLS: anyone who reaches "
            "it could move the instrument. Run it beside zenoh-bridge-ros2dds on loopback, "
            "use the security profile (--certs, tls/ endpoints), or, on an isolated bench "
            "only, pass --insecure",
            2,
        )
    inbounds: list[Inbound] = []
    with (
        stop_on_signals() as stop,
        open_session(cfg.zenoh, "master", profile) as session,
        contextlib.ExitStack() as stack,
    ):
        ros = session
        if ros_settings is not None:  # the ROS bridge's own plain session, on loopback
            ros = stack.enter_context(open_session(ros_settings, "console"))
        connections = FreshConnections(ros)
        stack.callback(connections.close)
        threads = []
        for c in configs:
            master = RosMaster(c, RosFeed(settings.require_operator), settings)
            stack.enter_context(master.attached(session))
            timeout_ms = slave_command_timeout_ms(session, c)
            if timeout_ms is not None and args.max_age_ms >= timeout_ms:
                return error(
                    prog,
                    f"--max-age-ms {args.max_age_ms:g} must be below {c.instrument.keys.base}'s "
                    f"command timeout ({timeout_ms:g} ms)",
                    2,
                )
            inbound = Inbound(ros, master, args.namespace, connections, instrument_session=session)
            stack.callback(inbound.close)
            republish(
                stack,
                session,
                ros,
                master.keys,
                namespace=args.namespace,
                identity=profile.identity,
            )
            inbounds.append(inbound)
            for where in inbound.topics.values():
                print(
                    f"ros2: from ROS {where.topic} ({where.ros_type}) on {where.key}",
                    file=sys.stderr,
                )
            timeout = "unknown (no slave answered)" if timeout_ms is None else f"{timeout_ms:g} ms"
            print(
                f"ros2: {master.keys.base} commanded as master {master.id} (slave's command "
                f"timeout {timeout})",
                file=sys.stderr,
            )
            thread = threading.Thread(
                target=master.run, args=(stop,), name=f"ros2-{master.keys.instrument}"
            )
            threads.append(thread)
        for thread in threads:
            thread.start()
        print("ros2: inbound and republishing", file=sys.stderr, flush=True)
        stop.wait(args.seconds)
        stop.set()
        for thread in threads:
            thread.join(timeout=5.0)
    for inbound in inbounds:
        print(inbound.summary())
    return 0
