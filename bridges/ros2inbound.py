"""``flexbridge ros2 --inbound``: ROS 2 commands the instrument, as one more master.

A CRTK client or a ROS 2 node publishes, through zenoh-bridge-ros2dds (docs/ros2.md):

* ``<ns>/servo_jv``, ``sensor_msgs/msg/JointState``: the four joint velocities, named
  ``q1_bend q2_head q3_slider q4_rod`` in that order (rad/s, rad/s, m/s, rad/s);
* ``<ns>/state_command``, CRTK's ``crtk_msgs/msg/StringStamped``: ``enable``,
  ``disable``, ``pause``, ``resume``; ``home`` is answered from ``is_homed``;
* ``<ns>/teleop/set_scale``, ``std_msgs/msg/Float64``: the motion scale (the owner only);
* ``<ns>/console/operator_present``, ``std_msgs/msg/Bool``: the operator's presence,
  required for motion with ``--require-operator-present``.

For each instrument this process is a master of its own (:class:`RosMaster`, an
:class:`~flexbridge.master.actions.ActionMaster`): its liveliness token, seq and deadman,
``master.<id>`` under the security profile, the slave's link probes answered. Every rule
of ownership, neutral-input enable, limits and the watchdog stays the slave's: this is one
more master, never a bypass. Its own rules, each checked here, each refusal counted and
logged:

* the deadman is held only while a valid ``servo_jv`` arrived within ``max_age`` (below
  the slave's command timeout) and, when required, the operator is present; else zeros;
* once ROS has been silent for ``hold`` while this master owns TELEOP, it stops
  commanding: the slave's own watchdog faults the instrument (``command_timeout``);
* a message whose header stamp is older than ``max_stamp_age`` (a replayed latched
  ``enable``) or as far in the future (clocks apart) is refused. crtk_python_client sends
  its state commands unstamped (stamp 0): those are accepted, except within
  ``replay_window`` of this process's start or of a new Zenoh connection, when a latched
  writer's history is delivered again;
* a JointState with another joint's name, another count, or a value that is not finite
  or beyond the wire's bounds moves nothing.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flexbridge.bridges.ros2types import (
    BOOL,
    DEFAULT_NAMESPACE,
    FLOAT64,
    INBOUND_TOPICS,
    JOINT_STATE,
    STRING_STAMPED,
    RosTopic,
    from_cdr,
    ros_topics,
)
from flexbridge.common.client import NoReplyError, request_scale
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.security import endpoint_is_loopback, endpoint_is_secure
from flexbridge.common.states import JOINT_NAMES, Command, Vector
from flexbridge.master.actions import ActionFeed, ActionMaster, checked_velocity
from flexbridge.master.config import MasterConfig

log = logging.getLogger("flexbridge.ros2.inbound")

DEFAULT_ROS_MASTER_ID = "ros1"
"""The id ``flexbridge ros2 --inbound`` commands as unless told another."""

CRTK_COMMANDS = {
    "enable": Command.ENABLE,
    "disable": Command.DISABLE,
    "pause": Command.PAUSE,
    "resume": Command.RESUME,
}
"""The CRTK state commands passed on to the slave; ``home`` is answered here."""

REFUSALS = (
    "servo_jv_malformed",
    "servo_jv_names",
    "servo_jv_values",
    "servo_jv_stamp",
    "state_command_malformed",
    "state_command_unknown",
    "state_command_stamp",
    "state_command_replay_window",
    "home_not_homed",
    "set_scale_malformed",
    "set_scale_refused",
    "operator_present_malformed",
)
"""Every refusal the inbound counts (each also logged, the first and every 100th)."""


@dataclass(frozen=True, slots=True)
class InboundSettings:
    """The inbound's own bounds (``flexbridge ros2 --inbound`` flags)."""

    max_age_s: float = 0.06
    """A servo_jv moves the instrument this long after it arrives, then zeros."""
    hold_s: float = 0.5
    """ROS silent this long while this master owns TELEOP: stop commanding (the slave faults)."""
    max_stamp_age_s: float = 1.0
    """A header stamp older than this (or as far ahead) is refused."""
    replay_window_s: float = 1.5
    """Unstamped state commands are refused this long after a start or a new connection."""
    require_operator: bool = False
    """Motion needs the last ``console/operator_present`` to be true."""


def stamp_seconds(header: Any) -> float:
    """A ROS header's stamp in seconds (0.0: unstamped)."""
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


def stamp_problem(stamp_s: float, now_epoch: float, max_age_s: float) -> str:
    """Why a stamped message is refused, or "" (unstamped: "" too, judged elsewhere)."""
    if stamp_s == 0.0:
        return ""
    age = now_epoch - stamp_s
    if age > max_age_s:
        return f"stamped {age:.3g} s ago (more than {max_age_s:g} s): a stale or replayed message"
    if age < -max_age_s:
        return (
            f"stamped {-age:.3g} s in the future: this machine's clock and the sender's "
            f"differ by more than {max_age_s:g} s (synchronize them)"
        )
    return ""


def joint_velocities(msg: Any) -> tuple[Vector | None, str, str]:
    """(the four velocities, "", "") or (None, refusal counter, why) of a JointState."""
    names = [str(n) for n in msg.name]
    if names != list(JOINT_NAMES):
        return (
            None,
            "servo_jv_names",
            f"joint names {names}: must be exactly {list(JOINT_NAMES)}, in that order",
        )
    values = [float(x) for x in msg.velocity]
    if len(values) != len(JOINT_NAMES):
        return None, "servo_jv_names", f"{len(values)} velocities for {len(JOINT_NAMES)} joints"
    velocity, why = checked_velocity(list(values))
    if velocity is None:
        return None, "servo_jv_values", why
    return velocity, "", ""


class RosFeed(ActionFeed):
    """The latest ROS command of one instrument, and the operator's presence."""

    def __init__(self, require_operator: bool, clock: Callable[[], float] = time.monotonic) -> None:
        """A feed that takes its actions by :meth:`offer`."""
        super().__init__(None, clock)
        self.require_operator = require_operator
        self.operator = False

    def action(self, now: float, max_age_s: float) -> tuple[Vector, bool]:
        """The latest velocity while fresh and (when required) the operator present."""
        if self.require_operator and not self.operator:
            return (0.0, 0.0, 0.0, 0.0), False
        return super().action(now, max_age_s)


class RosMaster(ActionMaster):
    """A master fed by ROS: zeros when stale, silence once ROS is silent in TELEOP."""

    def __init__(
        self,
        cfg: MasterConfig,
        feed: RosFeed,
        settings: InboundSettings,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """A master of ``cfg``'s instrument, fed by ``feed``."""
        super().__init__(cfg, feed, settings.max_age_s, clock=clock)
        self.settings = settings
        self.silenced = 0
        """Commands not sent because ROS was silent for ``hold`` while owning TELEOP."""
        self._owned_since: float | None = None

    def owns_teleop(self) -> bool:
        """Whether this master owns the instrument in TELEOP (as last reported)."""
        return self.slave.state == "TELEOP" and self.slave.owner == self.id

    def silent(self, now: float) -> bool:
        """ROS has been silent for ``hold`` since the last command or since TELEOP began."""
        if not self.owns_teleop():
            self._owned_since = None
            return False
        if self._owned_since is None:
            self._owned_since = now
        heard = max(self.feed.at or -math.inf, self._owned_since)
        return now - heard > self.settings.hold_s

    def publish(self, velocity: Vector, deadman: bool) -> None:
        """Put one command, unless ROS went silent in TELEOP (then the slave faults)."""
        if self.silent(self.clock()):
            if self.silenced == 0 or self.silenced % 1000 == 0:
                log.warning(
                    "%s: ROS silent on servo_jv for more than %g s in TELEOP: no more "
                    "commands, the slave's watchdog faults the instrument",
                    self.keys.base,
                    self.settings.hold_s,
                )
            self.silenced += 1
            return
        self.silenced = 0
        super().publish(velocity, deadman)


class FreshConnections:
    """When this session last gained a Zenoh peer or router, polled on a thread of its own.

    A latched writer's history is delivered again on a new route.
    """

    def __init__(self, session: Any, clock: Callable[[], float] = time.monotonic) -> None:
        """Watch ``session``'s connections (call :meth:`close` to stop)."""
        self.session = session
        self.clock = clock
        self._known: set[str] = set()
        self._stop = threading.Event()
        self._poll()  # the peers at the start are what the start's window covers
        self.since = clock()
        self._thread = threading.Thread(target=self._run, name="ros2-connections", daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        try:
            info = self.session.info
            now = {str(z) for z in info.peers_zid()} | {str(z) for z in info.routers_zid()}
        except Exception:  # a closing session
            return
        if now - self._known:
            self.since = self.clock()
        self._known = now

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self._poll()

    def close(self) -> None:
        """Stop watching."""
        self._stop.set()
        self._thread.join(timeout=1.0)


class Inbound:
    """One instrument's inbound: the ROS subscribers, their checks, and its master."""

    def __init__(
        self,
        session: Any,
        master: RosMaster,
        namespace: str = DEFAULT_NAMESPACE,
        connections: FreshConnections | None = None,
        *,
        wall_clock: Callable[[], float] = time.time,
        instrument_session: Any = None,
    ) -> None:
        """Declare the subscribers on the keys zenoh-bridge-ros2dds routes ROS 2 to.

        ``session`` reaches the ROS bridge; ``instrument_session`` (default: the same)
        reaches the slave, where the scale is asked for.
        """
        self.session = instrument_session if instrument_session is not None else session
        self.master = master
        self.feed: RosFeed = master.feed  # type: ignore[assignment]
        self.settings = master.settings
        self.keys: Keys = master.keys
        self.connections = connections
        self.wall_clock = wall_clock
        self.refused: Counter[str] = Counter()
        self.accepted: Counter[str] = Counter()
        self.topics: dict[str, RosTopic] = ros_topics(self.keys, namespace, INBOUND_TOPICS)
        for where in self.topics.values():
            if where.key.startswith(self.keys.base + "/"):
                raise ValueError(f"{where.key}: ROS's keys must not be the instrument's own")
        handlers = {
            "servo_jv": self._servo_jv,
            "state_command": self._state_command,
            "teleop/set_scale": self._set_scale,
            "console/operator_present": self._operator_present,
        }
        self._subs = [
            session.declare_subscriber(self.topics[name].key, self._guarded(name, handler))
            for name, handler in handlers.items()
        ]

    def _guarded(self, name: str, handler: Callable[[bytes], None]) -> Callable[[Any], None]:
        def callback(sample: Any) -> None:
            try:
                handler(bytes(sample.payload.to_bytes()))
            except Exception:  # a callback must never die: log and go on
                log.exception("%s: handling a ROS %s failed", self.keys.base, name)

        return callback

    def refuse(self, counter: str, why: str) -> None:
        """Count and log one refused ROS message."""
        self.refused[counter] += 1
        n = self.refused[counter]
        if n == 1 or n % 100 == 0:
            log.warning("%s: refused (%s, %d so far): %s", self.keys.base, counter, n, why)

    def _stamp(self, header: Any, counter: str) -> tuple[float, bool]:
        stamp = stamp_seconds(header)
        why = stamp_problem(stamp, self.wall_clock(), self.settings.max_stamp_age_s)
        if why:
            self.refuse(counter, why)
            return stamp, False
        return stamp, True

    def _decoded(self, cdr: bytes, ros_type: str, counter: str) -> Any:
        """``cdr`` as a ``ros_type`` message; None, refused under ``counter``, when it is not."""
        try:
            return from_cdr(cdr, ros_type)
        except ValueError as e:
            self.refuse(counter, str(e))
            return None

    def _servo_jv(self, cdr: bytes) -> None:
        msg = self._decoded(cdr, JOINT_STATE, "servo_jv_malformed")
        if msg is None:
            return
        _, fresh = self._stamp(msg.header, "servo_jv_stamp")
        if not fresh:
            return
        velocity, counter, why = joint_velocities(msg)
        if velocity is None:
            self.refuse(counter, why)
            return
        self.accepted["servo_jv"] += 1
        self.feed.offer(velocity)

    def _state_command(self, cdr: bytes) -> None:
        msg = self._decoded(cdr, STRING_STAMPED, "state_command_malformed")
        if msg is None:
            return
        text = str(msg.string).strip().lower()
        stamp, fresh = self._stamp(msg.header, "state_command_stamp")
        if not fresh:
            return
        if stamp == 0.0 and self.connections is not None:
            since = self.master.clock() - self.connections.since
            if since < self.settings.replay_window_s:
                self.refuse(
                    "state_command_replay_window",
                    f"unstamped {text!r} {since:.2f} s after a new connection: a latched "
                    "writer's history arrives then; send it again, or stamp it",
                )
                return
        if text == "home":
            if self.master.slave.is_homed:
                self.accepted["home"] += 1
                log.info("%s: home: already homed (operating_state says so)", self.keys.base)
            else:
                self.refuse("home_not_homed", "home: the instrument cannot home itself")
            return
        command = CRTK_COMMANDS.get(text)
        if command is None:
            self.refuse(
                "state_command_unknown",
                f"state_command {text[:40]!r}: must be one of {', '.join(CRTK_COMMANDS)} or home",
            )
            return
        self.accepted[text] += 1
        log.info("%s: ROS asks %s", self.keys.base, command)
        self.master.request(command)

    def _set_scale(self, cdr: bytes) -> None:
        msg = self._decoded(cdr, FLOAT64, "set_scale_malformed")
        if msg is None:
            return
        scale = float(msg.data)
        if not math.isfinite(scale):
            self.refuse("set_scale_malformed", f"scale {scale}: not finite")
            return

        def ask() -> None:
            try:
                reply = request_scale(self.session, self.keys, scale, self.master.id)
            except (NoReplyError, ProtocolError) as e:
                self.refuse("set_scale_refused", str(e))
                return
            if reply.accepted:
                self.accepted["set_scale"] += 1
                log.info("%s: scale %g in force", self.keys.base, reply.scale)
            else:
                self.refuse("set_scale_refused", f"set_scale {scale:g}: {reply.reason}")

        threading.Thread(target=ask, name="ros2-set-scale", daemon=True).start()

    def _operator_present(self, cdr: bytes) -> None:
        try:
            present = bool(from_cdr(cdr, BOOL).data)
        except ValueError as e:
            self.refuse("operator_present_malformed", str(e))
            return
        if present != self.feed.operator:
            log.info("%s: operator %s", self.keys.base, "present" if present else "absent")
        self.feed.operator = present

    def summary(self) -> str:
        """What came and what was refused, in one line."""
        came = ", ".join(f"{k} {v}" for k, v in sorted(self.accepted.items())) or "nothing"
        refused = ", ".join(f"{k} {v}" for k, v in sorted(self.refused.items())) or "none"
        return (
            f"{self.keys.base}: accepted {came}; refused {refused}; commands moving "
            f"{self.master.moved}, held {self.master.held}"
        )

    def close(self) -> None:
        """Undeclare the subscribers."""
        for sub in self._subs:
            sub.undeclare()


def plain_remote(endpoints: list[str]) -> list[str]:
    """The endpoints that leave loopback without TLS (ROS's commands would cross them)."""
    return [e for e in endpoints if not endpoint_is_secure(e) and not endpoint_is_loopback(e)]
