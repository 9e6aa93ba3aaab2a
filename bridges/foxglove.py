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
Each instrument is also drawn in 3D (:mod:`flexbridge.bridges.model3d`: ``3d/transforms``,
``3d/scene``, ``3d/robot_description``; the URDF is an asset too,
``package://flexbridge/<instrument>.urdf``), and read-only parameters show the slave's
limits, the link and the state.

It never publishes to the instrument and offers Foxglove clients no way to move it: no
client-publish capability, and a set of a parameter changes nothing. The one thing that
acts is opt-in, ``--estop-service``: a service per instrument that sends ``estop`` (never
anything else), offered only on a loopback WebSocket and only where the slave's access
rules grant this process's identity estop (the SDK has no client authentication, so the
guard is at the two ends it controls); every call is in the slave's audit. It listens on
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
from pathlib import Path
from typing import Any

from flexbridge.bridges.model3d import (
    DEFAULT_RATE_HZ,
    ROBOT_DESCRIPTION,
    SCENE,
    SCHEMAS,
    TRANSFORMS,
    Model3d,
    add_rate_argument,
    deriver,
    fetch_geometry,
)
from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    seconds,
    split_host_port,
)
from flexbridge.common.client import NoReplyError, request_state
from flexbridge.common.config import load_section
from flexbridge.common.errors import ConfigError, MissingExtraError
from flexbridge.common.keys import DEFAULT_INSTRUMENT, DEFAULT_MASTER, DEFAULT_PREFIX, Keys
from flexbridge.common.kinematics.bending import BendingGeometry
from flexbridge.common.kinematics.body import PAPER_GEOMETRY, InstrumentBody, InstrumentGeometry
from flexbridge.common.kinematics.gripper import GripperGeometry
from flexbridge.common.messages import (
    Info,
    LinkQuality,
    Message,
    OperatingState,
    ServoJv,
    SetpointJs,
    StateCommandReply,
)
from flexbridge.common.security import endpoint_is_loopback, estop_refusal
from flexbridge.common.session import identity_id, open_session
from flexbridge.common.signals import stop_on_signals
from flexbridge.common.states import Command
from flexbridge.console.recover import RecoverError, recover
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


ESTOP_REQUEST_SCHEMA = {
    "title": "flexbridge.EstopRequest",
    "type": "object",
    "description": "Nothing to fill in: {} stops the instrument.",
    "properties": {},
}
ESTOP_REPLY_SCHEMA = {
    **json_schema(StateCommandReply),
    "title": "flexbridge.EstopReply",
}
PARAMETER_SET_REFUSED = "parameters are read-only: they show the slave's limits and the link"


class LiveView:
    """The channels of every instrument seen, fed from a :class:`Watch` callback.

    Besides the topics: each instrument's 3D model (:mod:`flexbridge.bridges.model3d`),
    its read-only parameters (the limits from ``info``, the link and the state), and, when
    asked and granted, its estop service.
    """

    def __init__(
        self,
        prefix: str,
        context: Any = None,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        session: Any = None,
        identity: str = "",
        secure: bool = False,
        estop_service: bool = False,
        stop: threading.Event | None = None,
    ) -> None:
        """Channels are made on first use, in ``context`` (foxglove's default if None).

        ``session`` (with ``identity`` and ``secure``, its profile) asks each slave for its
        geometry and limits; without one the paper's geometry is drawn. ``estop_service``:
        offer each instrument's estop service where the slave's access rules grant this
        identity estop.
        """
        self.prefix = prefix
        self.context = context
        self.fox = _foxglove()
        self.rate_hz = rate_hz
        self.session = session
        self.identity = identity
        self.secure = secure
        self.estop_service = estop_service
        self.stop = stop
        self.server: Any = None
        """The WebSocket server, for services and parameter updates (set once it runs)."""
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._sent: dict[tuple[str, str, int], float] = {}
        self._models: dict[str, Model3d] = {}
        self.parameters: dict[str, Any] = {}
        self._published_params = 0.0
        self.counts: dict[str, int] = {}
        self.estop_calls = 0
        self.refused_parameter_sets = 0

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

    def model(self, instrument: str) -> Model3d:
        """The instrument's 3D model, made (and its geometry asked for) on first use."""
        with self._lock:
            found = self._models.get(instrument)
            if found is not None:
                return found
            base = f"/{self.prefix}/{instrument}"
            found = self._models[instrument] = Model3d(instrument, rate_hz=self.rate_hz)
        self.parameters[f"{base}/robot_description"] = found.description
        self.parameters[f"{base}/estop_service"] = (
            "asking the slave's access rules" if self.estop_service else "not asked for"
        )
        if self.session is not None:
            fetch_geometry(
                self.session,
                Keys(instrument, self.prefix),
                found,
                on_info=lambda info: self.on_info(instrument, info),
                stop=self.stop,
            )
        return found

    def urdf_asset(self, uri: str) -> bytes | None:
        """The asset handler: ``package://flexbridge/<instrument>.urdf``, else None."""
        head = "package://flexbridge/"
        if not (uri.startswith(head) and uri.endswith(".urdf")):
            return None
        with self._lock:
            found = self._models.get(uri[len(head) : -len(".urdf")])
        return found.description.encode() if found is not None else None

    def on_info(self, instrument: str, info: Info) -> None:
        """The slave's info: its limits become parameters; the estop service is decided."""
        base = f"/{self.prefix}/{instrument}"
        limits = info.config.get("limits")
        if isinstance(limits, dict):
            for name, value in limits.items():
                self.parameters[f"{base}/limits/{name}"] = value
        slider = info.model.get("slider_limits_m")
        if isinstance(slider, list):
            self.parameters[f"{base}/limits/slider_m"] = slider
        self.parameters[f"{base}/robot_description"] = self.model(instrument).description
        if self.estop_service:
            why = estop_refusal(info.config, self.identity, self.secure)
            if why is None and self.server is not None:
                self.server.add_services([self._estop(instrument)])
                state = f"offered: {base}/estop, as {self.identity}"
            else:
                state = f"not offered: {why}"
            self.parameters[f"{base}/estop_service"] = state
            print(f"foxglove: estop service {state}", file=sys.stderr, flush=True)
        self.publish_parameters(force=True)

    def _estop(self, instrument: str) -> Any:
        """The estop service of one instrument: estop, and nothing else, as this identity."""
        fox = self.fox
        keys = Keys(instrument, self.prefix)
        sender = identity_id(self.identity)

        def schema(s: dict[str, Any]) -> Any:
            data = json.dumps(s).encode()
            return fox.MessageSchema(
                encoding="json",
                schema=fox.Schema(name=s["title"], encoding="jsonschema", data=data),
            )

        def handler(request: Any) -> bytes:
            try:
                body = json.loads(bytes(request.payload) or b"{}")
            except ValueError:
                body = None
            if not isinstance(body, dict):
                raise ValueError("the request is a JSON object: {} (nothing to fill in)")
            with self._lock:
                self.estop_calls += 1
            try:
                reply = request_state(self.session, keys, Command.ESTOP, sender)
            except NoReplyError as e:
                print(
                    f"foxglove: estop for {instrument} from Foxglove client "
                    f"{request.client_id}: no answer ({e})",
                    file=sys.stderr,
                    flush=True,
                )
                raise RuntimeError(f"estop: no answer from the slave: {e}") from None
            print(
                f"foxglove: estop for {instrument} from Foxglove client {request.client_id}, as "
                f"{self.identity}: {'accepted' if reply.accepted else 'refused'}; the slave "
                f"is {reply.fsm_state}",
                file=sys.stderr,
                flush=True,
            )
            return json.dumps(as_json(reply)).encode()

        return fox.Service(
            f"/{self.prefix}/{instrument}/estop",
            schema=fox.ServiceSchema(
                "flexbridge.Estop",
                request=schema(ESTOP_REQUEST_SCHEMA),
                response=schema(ESTOP_REPLY_SCHEMA),
            ),
            handler=handler,
        )

    def refused_set(self) -> None:
        """Count a client's attempt to set a parameter."""
        with self._lock:
            self.refused_parameter_sets += 1

    def publish_parameters(self, *, force: bool = False) -> None:
        """Send the parameters to subscribed clients (at most twice a second unless forced)."""
        now = time.monotonic()
        if self.server is None or (not force and now - self._published_params < 0.5):
            return
        self._published_params = now
        self.server.publish_parameter_values(self.get_parameters(list(self.parameters)))

    def get_parameters(self, names: list[str]) -> list[Any]:
        """The parameters asked for (all when ``names`` is empty), as the SDK's."""
        params = dict(self.parameters)
        wanted = names or list(params)
        return [self.fox.Parameter(n, value=params[n]) for n in wanted if n in params]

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
        for topic_3d, data, stamp_epoch in self.model(instrument).see(msg):
            self._log(f"{base}/{topic_3d}", SCHEMAS[topic_3d][1], data, stamp_epoch)
        if isinstance(msg, OperatingState):
            state = {
                "stamp_epoch": msg.stamp_epoch,
                "fsm_state": str(msg.fsm_state),
                "state": str(msg.state),
                "fault": str(msg.fault or ""),
                "owner": msg.owner or "",
            }
            self._log(f"{base}/state", STATE_SCHEMA, state, msg.stamp_epoch)
            for field in ("fsm_state", "fault", "owner"):
                self.parameters[f"{base}/state/{field}"] = state[field]
            self.publish_parameters()
        elif isinstance(msg, LinkQuality) and msg.observer == "slave":
            link = {
                "speed_scale": msg.speed_scale if msg.speed_scale is not None else 1.0,
                "reason": msg.reason,
                "peer": msg.peer or "",
                "rtt_p90_ms": (msg.rtt_p90_s or 0.0) * 1000.0,
                "loss": msg.loss,
            }
            for field, value in link.items():
                self.parameters[f"{base}/link/{field}"] = value
            self.publish_parameters()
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


def read_only_listener(view: LiveView) -> Any:
    """The server listener: parameters can be read from ``view``, never set."""
    from foxglove.websocket import ServerListener  # noqa: PLC0415 - optional: bridges extra

    class ReadOnlyParameters(ServerListener):
        def on_get_parameters(
            self, client: Any, param_names: list[str], request_id: str | None = None
        ) -> list[Any]:
            return view.get_parameters(param_names)

        def on_set_parameters(
            self, client: Any, parameters: list[Any], request_id: str | None = None
        ) -> list[Any]:
            # refused: the values stay what they are, and are sent back as they are
            view.refused_set()
            print(f"foxglove: client {client.id}: {PARAMETER_SET_REFUSED}", file=sys.stderr)
            return view.get_parameters([p.name for p in parameters])

    return ReadOnlyParameters()


JOINT_LABELS = ("q1 bend [rad]", "q2 head [rad]", "q3 slider [m]", "q4 rod [rad]")


def layout(
    prefix: str = DEFAULT_PREFIX, instrument: str = DEFAULT_INSTRUMENT, master: str = DEFAULT_MASTER
) -> str:
    """The Foxglove layout for one instrument (JSON), built with foxglove-sdk's layout types.

    The instrument in 3D (the scene on its transforms); joints; the jaw angle and grasp
    force; commanded (``master``'s ``servo_jv``) against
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
    view3d = fl.ThreeDeePanel(
        title=f"{instrument} in 3D",
        config=fl.ThreeDeeConfig(
            follow_tf=f"{instrument}/flexure_0",
            follow_mode="follow-position",
            camera_state=fl.ThreeDeeCameraState(
                distance=0.16, phi=60.0, theta_offset=-60.0, target_offset=(0.03, 0.0, 0.0)
            ),
            scene=fl.BaseRendererSceneSettings(
                transforms=fl.BaseRendererTransforms(
                    show_label=False, axis_size=0.003, enable_preloading=True
                )
            ),
            topics={
                f"{base}/{SCENE}": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            },
        ),
    )
    plots = fl.SplitContainer(direction="column", items=[item(joints), item(jaw)])
    content = fl.SplitContainer(
        direction="column",
        items=[
            item(fl.SplitContainer(direction="row", items=[item(view3d, 3), item(plots, 2)]), 3),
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
        "--from",
        dest="source",
        metavar="FILE.mcap",
        help="add the 3D model to a recording made without it (an older one, or --no-3d) "
        "and exit: a new file, the original left as it is",
    )
    parser.add_argument(
        "--out",
        metavar="OUT.mcap",
        help="with --from: the file to write (default NAME.3d.mcap beside it; never overwritten)",
    )
    parser.add_argument(
        "--geometry",
        metavar="SLAVE.toml",
        help="with --from: draw with this slave configuration's [gripper.geometry], "
        "[bending.geometry] and [body] (default: the paper's)",
    )
    parser.add_argument(
        "--master",
        default=DEFAULT_MASTER,
        help=f"the master the layout plots (default {DEFAULT_MASTER}, a master's default id)",
    )
    add_rate_argument(parser)
    parser.add_argument(
        "--estop-service",
        action="store_true",
        help="offer Foxglove an estop service per instrument (never enable): only on "
        "loopback, and only where the slave's access rules grant this process's identity "
        "estop (an operator, or a monitor in stop_buttons); every call is in the audit",
    )
    add_console_arguments(parser, listen_flag="--zenoh-listen")
    return parser


def _check_rate(rate_hz: float) -> None:
    if not (rate_hz > 0 and rate_hz <= 1000):
        raise ConfigError(f"--3d-rate {rate_hz:g}: must be above 0 and at most 1000")


def _check_exposure(args: argparse.Namespace, loopback: bool, profile: Any) -> None:
    """Refuse a WebSocket beyond loopback unless told, and an estop service that is unguarded."""
    if not loopback and not args.insecure:
        raise ConfigError(
            f"--listen {args.ws_listen}: beyond loopback the Foxglove WebSocket is "
            "plain and shows the instrument to anyone who reaches it; pass --insecure "
            "on a network you trust, or keep it on 127.0.0.1 and tunnel (ssh -L)"
        )
    if not args.estop_service:
        return
    if not loopback:
        raise ConfigError(
            f"--estop-service with --listen {args.ws_listen}: a Foxglove client carries "
            "no credentials, so the estop service listens on loopback only (even with "
            "--insecure); tunnel to it (ssh -L)"
        )
    if not (profile.settings.enabled and profile.identity):
        raise ConfigError(
            "--estop-service needs the security profile (--certs DIR --identity NAME): "
            "the service acts as that identity, which the slave's rules must grant estop"
        )


def add_model(prog: str, args: argparse.Namespace) -> int:
    """``--from``: a recording made whole with the 3D model added, in a new file."""
    from flexbridge.console.record import RecordError, check_recording  # noqa: PLC0415 - cycle

    _check_rate(args.rate_3d)
    src = Path(args.source)
    stem = src.name[: -len(".mcap")] if src.name.endswith(".mcap") else src.name
    dst = Path(args.out) if args.out else src.with_name(stem + ".3d.mcap")
    geometry = PAPER_GEOMETRY
    if args.geometry is not None:
        geometry = InstrumentGeometry(
            load_section(InstrumentBody, args.geometry, "body"),
            load_section(BendingGeometry, args.geometry, "bending.geometry"),
            load_section(GripperGeometry, args.geometry, "gripper.geometry"),
        )
        problem = geometry.body.problem(geometry.gripper)
        if problem:
            raise ConfigError(f"--geometry {args.geometry}: body.{problem}")
    try:
        check_recording(src)
        found = recover(src, dst, deriver(args.rate_3d, geometry))
    except (RecordError, RecoverError) as e:
        return error(prog, e, 2)
    ending = "; it ended inside a record (a crash): the torn tail was dropped" * found.torn
    print(f"wrote {dst}: {found.messages} messages on {found.channels} channels{ending}")
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge foxglove") -> int:
    """Entry point of ``flexbridge foxglove``."""
    args = build_parser(prog).parse_args(argv)
    # a ConfigError (a bad flag, a missing extra) is one line and exit 2 from the dispatcher
    if args.layout:
        sys.stdout.write(layout(args.prefix, args.instrument, args.master))
        return 0
    if args.source is not None:
        return add_model(prog, args)
    if args.out is not None or args.geometry is not None:
        raise ConfigError("--out and --geometry go with --from FILE.mcap")
    host, port = parse_listen(args.ws_listen)
    _check_rate(args.rate_3d)
    fox = _foxglove()
    settings, profile = console_network(args)
    _check_exposure(args, endpoint_is_loopback(f"ws/{host}:{port}"), profile)
    instrument = None if args.all else args.instrument
    capabilities = [fox.Capability.Parameters]
    if args.estop_service:
        capabilities.append(fox.Capability.Services)
    with stop_on_signals() as stop, open_session(settings, "console", profile) as session:
        view = LiveView(
            args.prefix,
            rate_hz=args.rate_3d,
            session=session,
            identity=profile.identity,
            secure=profile.settings.enabled,
            estop_service=args.estop_service,
            stop=stop,
        )
        try:
            server = fox.start_server(
                name="flexbridge",
                host=host,
                port=port,
                capabilities=capabilities,
                server_listener=read_only_listener(view),
                asset_handler=view.urdf_asset,
            )
        except Exception as e:  # the SDK reports a port in use as a RuntimeError of its own
            return error(prog, f"cannot listen on {host}:{port}: {e}", 1)
        view.server = server
        try:
            if instrument:  # advertised before the first message
                base = f"/{args.prefix}/{instrument}"
                view.channel(f"{base}/state", STATE_SCHEMA)
                view.channel(f"{base}/rtt", RTT_SCHEMA)
                for topic in (TRANSFORMS, SCENE, ROBOT_DESCRIPTION):
                    view.channel(f"{base}/{topic}", SCHEMAS[topic][1])
                view.model(instrument)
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
    if view.estop_calls or view.refused_parameter_sets:
        print(
            f"estop calls {view.estop_calls}, parameter sets refused {view.refused_parameter_sets}"
        )
    return 0
