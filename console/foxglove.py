"""``flexbridge foxglove``: the instrument live in Foxglove, over the Foxglove WebSocket protocol.

A Foxglove WebSocket server (``foxglove-sdk``) with one channel per topic the console
watches, named ``/<prefix>/<instrument>/<topic>`` like the recordings' (leading slash
added), with the same JSON schemas (:func:`~flexbridge.console.topics.json_schema`),
and two channels of its own per instrument:

* ``.../state``: the slave's state on every ``operating_state`` (``fsm_state``, CRTK
  ``state``, ``fault``, ``owner``), for a state-transitions panel;
* ``.../rtt``: the command round trip, seeing a ``servo_jv`` to seeing the
  ``setpoint_js`` that echoes its seq, on this process's clock. It needs the commands:
  peer to peer, tell the master to connect here too; behind a router it always has them.

Every message is logged with its ``stamp_epoch`` (the receive time for one without it).
It never publishes to the instrument and offers Foxglove clients no way to: the server
advertises no client-publish, parameter or service capability. It listens on
``--listen HOST:PORT`` (``127.0.0.1:8765``); beyond loopback only with ``--insecure``
(the WebSocket is plain, and the data is the instrument's). Its Zenoh listener, if one
is wanted (for a master to bring its commands), is ``--zenoh-listen ENDPOINT``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    seconds,
    split_host_port,
)
from flexbridge.common.errors import ConfigError, MissingExtraError
from flexbridge.common.keys import DEFAULT_INSTRUMENT, DEFAULT_MASTER, DEFAULT_PREFIX
from flexbridge.common.messages import LinkQuality, Message, OperatingState, ServoJv, SetpointJs
from flexbridge.common.security import endpoint_is_loopback
from flexbridge.common.session import open_session
from flexbridge.common.signals import stop_on_signals
from flexbridge.console.topics import TOPICS, as_json, json_schema
from flexbridge.console.watch import LIVE_BACKLOG, Watch, presence_name

DEFAULT_LISTEN = "127.0.0.1:8765"


def object_schema(title: str, description: str, **fields: tuple[str, str]) -> dict[str, Any]:
    """A JSON schema of one flat object: each field (JSON type, description), all required."""
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {n: {"type": kind, "description": d} for n, (kind, d) in fields.items()},
        "required": list(fields),
    }


STATE_SCHEMA = object_schema(
    "FlexbridgeState",
    "The slave's state at each operating_state, for a state-transitions panel.",
    stamp_epoch=("number", "slave's wall clock (s since epoch)"),
    fsm_state=("string", "INIT, IDLE, TELEOP or FAULT"),
    state=("string", "CRTK: DISABLED, ENABLED, PAUSED, FAULT"),
    fault=("string", "the fault cause, empty outside FAULT"),
    owner=("string", "the owning master, empty when none"),
)
RTT_SCHEMA = object_schema(
    "FlexbridgeRoundTrip",
    "servo_jv seen -> its setpoint_js echo seen, on the Foxglove server's clock.",
    rtt_ms=("number", "round trip (ms)"),
    master=("string", "the command's master"),
    seq=("integer", "the command's seq"),
)


def _foxglove() -> Any:
    try:
        import foxglove  # noqa: PLC0415 - optional: the bridges extra
    except ImportError:
        raise MissingExtraError(
            "flexbridge foxglove needs foxglove-sdk: pip install 'flexbridge[bridges]'"
        ) from None
    return foxglove


class LiveView:
    """The channels of every instrument seen, fed from a :class:`Watch` callback."""

    def __init__(self, prefix: str, context: Any = None) -> None:
        """Channels are made on first use, in ``context`` (foxglove's default if None)."""
        self.prefix = prefix
        self.context = context
        self.fox = _foxglove()
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._sent: dict[tuple[str, str, int], float] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str, schema: dict[str, Any]) -> Any:
        """The channel of ``topic`` (a Foxglove topic name), made on first use."""
        with self._lock:
            found = self._channels.get(topic)
            if found is None:
                found = self._channels[topic] = self.fox.Channel(
                    topic, schema=schema, message_encoding="json", context=self.context
                )
            return found

    def _log(self, topic: str, schema: dict[str, Any], data: dict[str, Any], epoch: float) -> None:
        self.channel(topic, schema).log(data, log_time=round(epoch * 1e9))
        with self._lock:
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def message(self, instrument: str, topic: str, now: float, msg: Any) -> None:
        """One message from the Watch (``now``: its monotonic receive time)."""
        if not isinstance(msg, Message):
            return  # liveliness: the state channel says more
        base = f"/{self.prefix}/{instrument}"
        cls = type(msg)
        epoch = getattr(msg, "stamp_epoch", None) or time.time()
        sender = (
            msg.master
            if isinstance(msg, ServoJv)
            else msg.observer
            if isinstance(msg, LinkQuality)
            else None
        )
        name = f"{base}/{topic}" + (f"/{sender}" if sender else "")  # one channel per sender
        self._log(name, json_schema(cls), as_json(msg), epoch)
        if isinstance(msg, OperatingState):
            state = {
                "stamp_epoch": msg.stamp_epoch,
                "fsm_state": str(msg.fsm_state),
                "state": str(msg.state),
                "fault": str(msg.fault or ""),
                "owner": msg.owner or "",
            }
            self._log(f"{base}/state", STATE_SCHEMA, state, msg.stamp_epoch)
        elif isinstance(msg, ServoJv):
            with self._lock:
                self._sent[(instrument, msg.master, msg.seq)] = now
                if len(self._sent) > 4000:
                    for key in list(self._sent)[:2000]:
                        del self._sent[key]
        elif isinstance(msg, SetpointJs) and msg.master is not None and msg.seq is not None:
            with self._lock:
                t0 = self._sent.pop((instrument, msg.master, msg.seq), None)
            if t0 is not None:
                rtt = {"rtt_ms": (now - t0) * 1000.0, "master": msg.master, "seq": msg.seq}
                self._log(f"{base}/rtt", RTT_SCHEMA, rtt, msg.stamp_epoch)


JOINT_LABELS = ("q1 bend [rad]", "q2 head [rad]", "q3 slider [m]", "q4 rod [rad]")


def layout(
    prefix: str = DEFAULT_PREFIX, instrument: str = DEFAULT_INSTRUMENT, master: str = DEFAULT_MASTER
) -> str:
    """The Foxglove layout for one instrument (JSON), built with foxglove-sdk's layout types.

    Joints; the jaw angle and grasp force; commanded (``master``'s ``servo_jv``) against
    applied (``setpoint_js``) velocities; the command round trip; the link as the slave
    sees it (its speed scale, round trip and jitter); the state.
    """
    _foxglove()
    import foxglove.layouts as fl  # noqa: PLC0415 - optional: the bridges extra

    base = f"/{prefix}/{instrument}"

    def plot(series: list[tuple[str, str]]) -> Any:
        return fl.PlotPanel(
            config=fl.PlotConfig(paths=[fl.PlotSeries(value=v, label=lab) for v, lab in series])
        )

    def item(content: Any, proportion: float = 1) -> Any:
        return fl.SplitItem(proportion=proportion, content=content)

    joints = plot(
        [(f"{base}/measured_js.position[{i}]", lab) for i, lab in enumerate(JOINT_LABELS)]
    )
    jaw = plot(
        [
            (f"{base}/jaw/measured_js.position[0]", "jaw angle [rad]"),
            (f"{base}/jaw/measured_js.effort[0]", "grasp force [N]"),
        ]
    )
    velocity = plot(
        [
            (f"{base}/servo_jv/{master}.velocity[{i}]", f"commanded {JOINT_LABELS[i]}/s")
            for i in range(4)
        ]
        + [(f"{base}/setpoint_js.velocity[{i}]", f"applied {JOINT_LABELS[i]}/s") for i in range(4)]
    )
    rtt = plot([(f"{base}/rtt.rtt_ms", "command round trip [ms]")])
    link = plot(
        [
            (f"{base}/link/quality/slave.speed_scale", "speed scale (slave)"),
            (f"{base}/link/quality/slave.rtt_p90_s", "link rtt p90 [s] (slave)"),
            (f"{base}/link/quality/slave.jitter_s", "link jitter [s] (slave)"),
        ]
    )
    state = fl.StateTransitionsPanel(
        config=fl.StateTransitionsConfig(
            paths=[
                fl.StateTransitionsSeries(value=f"{base}/state.fsm_state", label="state"),
                fl.StateTransitionsSeries(value=f"{base}/state.state", label="CRTK"),
            ]
        )
    )
    content = fl.SplitContainer(
        direction="column",
        items=[
            item(fl.SplitContainer(direction="row", items=[item(joints), item(jaw)]), 2),
            item(
                fl.SplitContainer(
                    direction="row", items=[item(velocity, 2), item(rtt), item(link)]
                ),
                2,
            ),
            item(state),
        ],
    )
    text: str = fl.Layout(content=content).to_json()
    return json.dumps(json.loads(text), indent=2) + "\n"


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port).

    Raises:
        ConfigError: not a host and a port 0-65535.
    """
    if "/" in text:  # a Zenoh endpoint (tcp/HOST:PORT) where the WebSocket's HOST:PORT goes
        raise ConfigError(
            f"--listen {text}: the Foxglove WebSocket's HOST:PORT (for example "
            f"{DEFAULT_LISTEN}), not a Zenoh endpoint; Zenoh's own listener is "
            "--zenoh-listen ENDPOINT"
        )
    found = split_host_port(text)
    if found is None:
        raise ConfigError(f"--listen {text}: must be HOST:PORT, for example {DEFAULT_LISTEN}")
    return found


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge foxglove``."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Serve the instrument live to Foxglove (Foxglove WebSocket protocol); "
        "never publishes to the instrument.",
    )
    add_instrument_arguments(parser, every=True)
    parser.add_argument(
        "--listen",
        dest="ws_listen",
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"where Foxglove connects (default {DEFAULT_LISTEN}; ws://HOST:PORT)",
    )
    parser.add_argument("--seconds", type=seconds, help="stop after this long (default: SIGINT)")
    parser.add_argument(
        "--layout",
        action="store_true",
        help="print the Foxglove layout for --instrument (and --master) and exit",
    )
    parser.add_argument(
        "--master",
        default=DEFAULT_MASTER,
        help=f"the master the layout plots (default {DEFAULT_MASTER}, a master's default id)",
    )
    add_console_arguments(parser, listen_flag="--zenoh-listen")
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge foxglove") -> int:
    """Entry point of ``flexbridge foxglove``."""
    args = build_parser(prog).parse_args(argv)
    # a ConfigError (a bad flag, a missing extra) is one line and exit 2 from the dispatcher
    if args.layout:
        sys.stdout.write(layout(args.prefix, args.instrument, args.master))
        return 0
    host, port = parse_listen(args.ws_listen)
    if not endpoint_is_loopback(f"ws/{host}:{port}") and not args.insecure:
        raise ConfigError(
            f"--listen {args.ws_listen}: beyond loopback the Foxglove WebSocket is "
            "plain and shows the instrument to anyone who reaches it; pass --insecure "
            "on a network you trust, or keep it on 127.0.0.1 and tunnel (ssh -L)"
        )
    fox = _foxglove()
    settings, profile = console_network(args)
    instrument = None if args.all else args.instrument
    try:
        server = fox.start_server(name="flexbridge", host=host, port=port, capabilities=[])
    except Exception as e:  # the SDK reports a port in use as a RuntimeError of its own
        return error(prog, f"cannot listen on {host}:{port}: {e}", 1)
    try:
        with stop_on_signals() as stop, open_session(settings, "console", profile) as session:
            view = LiveView(args.prefix)
            for name in ("state", "rtt"):  # advertised before the first message
                if instrument:
                    schema = STATE_SCHEMA if name == "state" else RTT_SCHEMA
                    view.channel(f"/{args.prefix}/{instrument}/{name}", schema)
            watch = Watch(
                session,
                args.prefix,
                instrument,
                view.message,
                topics=dict(TOPICS),
                presence=presence_name("foxglove", profile.identity),
                backlog=LIVE_BACKLOG,
            )
            print(
                f"foxglove: serving {args.prefix}/{instrument or '*'} on ws://{host}:"
                f"{server.port} (open it in Foxglove: Open connection, Foxglove WebSocket)",
                file=sys.stderr,
                flush=True,
            )
            stop.wait(args.seconds)
            watch.close()
    finally:
        server.stop()
    print("served: " + ", ".join(f"{t} {n}" for t, n in sorted(view.counts.items())))
    return 0
