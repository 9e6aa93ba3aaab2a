"""The master: SpaceMouse -> filters -> mapping -> servo_jv over Zenoh, and the status line.

The loop waits for a HID report (up to the next fixed-rate slot), drains the device, and
publishes one command per batch of new reports, or one at ``publish_rate_hz`` when none
arrives, so the slave's watchdog is fed while the puck rests. Every command carries seq
(strictly increasing), stamp_mono (``time.monotonic()``), the master id and the deadman
flag, on ``servo_jv/<id>``; the master's token is ``alive/master/<id>``. A master refuses to
start under an id whose token is alive, and while it sees two slaves for its instrument it
neither enables nor moves.

Buttons: the enable button, pressed while the filtered input is at neutral, asks the
slave to ``enable``; the disable button asks ``disable``. Requests run on a worker thread
so the loop never waits for the network. With a deadman button configured the flag is
set only while it is held; without one, while the device delivers fresh input.

The master listens to ``operating_state`` and ``setpoint_js`` and keeps the slave's state,
fault and the command round-trip time (now minus the echoed stamp of its own command).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Any

from flexbridge.common.client import NoReplyError, PingAnswerer, request_state
from flexbridge.common.errors import IdentityInUseError, ProtocolError
from flexbridge.common.link import link_words
from flexbridge.common.messages import LinkQuality, ServoJv
from flexbridge.common.realtime import make_realtime, settle_heap
from flexbridge.common.session import Declarations, command_qos, payload_encoding, state_qos
from flexbridge.common.states import ZERO, Command, FsmState, Vector
from flexbridge.master.config import MasterConfig, button_bit
from flexbridge.master.input import SpaceMouseInput
from flexbridge.master.shaper import CommandShaper, command_fields
from flexbridge.master.view import SlaveView

log = logging.getLogger("flexbridge.master")

LINK_RATE_HZ = 5.0
"""How often the master publishes its link figures on ``link/quality/<id>``."""


class Master:
    """One master: a SpaceMouse input, its filters and mapping, and the command stream."""

    def __init__(
        self,
        cfg: MasterConfig,
        source: SpaceMouseInput,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        """A master reading ``source``; nothing is published until :meth:`attached`."""
        self.cfg = cfg
        self.wall_clock = wall_clock
        self.keys = cfg.instrument.keys
        self.source = source
        self.clock = clock
        self.id = cfg.master.id
        self.period_s = 1.0 / cfg.master.publish_rate_hz
        self.shaper = CommandShaper(cfg)
        self.velocity: Vector = ZERO
        self.deadman = False
        self.seq = 0
        self.slave = SlaveView(master=self.id, instrument=self.keys.instrument, clock=clock)
        self._buttons = 0
        self._bits = {
            "enable": button_bit(cfg.buttons.enable),
            "disable": button_bit(cfg.buttons.disable),
        }
        self._session: Any = None
        self._publisher: Any = None
        self._requests: deque[Command] = deque()
        self._wake = threading.Event()
        self._link_pub: Any = None
        self._last_link = -1e9
        self._link_seq = 0

    # --- the pure part of one step ---

    def update(self, now: float) -> Vector:
        """Filter the current axes and map them to joint velocities (also kept in self)."""
        self.velocity = self.shaper.velocities(self.source.axes(now), now)
        live = self.source.connected and not self.source.problem
        self.deadman = self.shaper.deadman(self.source.buttons, live=live)
        return self.velocity

    @property
    def at_neutral(self) -> bool:
        """Every filtered axis at zero."""
        return self.shaper.at_neutral

    def _buttons_changed(self) -> None:
        state, before = self.source.buttons, self._buttons
        self._buttons = state
        pressed = state & ~before
        enable, disable = self._bits["enable"], self._bits["disable"]
        if enable is not None and pressed >> enable & 1:
            if self.at_neutral:
                self.request(Command.ENABLE)
            else:
                self.slave.last_reply = (
                    "enable: release the SpaceMouse first (input not at neutral)"
                )
                log.warning(self.slave.last_reply)
        if disable is not None and pressed >> disable & 1:
            self.request(Command.DISABLE)

    # --- Zenoh ---

    def request(self, command: Command) -> None:
        """Ask the slave for a state change, from the worker thread."""
        if command is Command.ENABLE and self.slave.twin:
            self.slave.last_reply = (
                f"enable: refused here: {len(self.slave.slaves)} slaves declare instrument "
                f"{self.keys.instrument} ({', '.join(sorted(self.slave.slaves))}); stop one"
            )
            log.error("%s", self.slave.last_reply)
            return
        self._requests.append(command)
        self._wake.set()

    def _worker(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            while self._requests:
                command = self._requests.popleft()
                self.slave.last_reply = self._ask(command)

    def _ask(self, command: Command) -> str:
        if self._session is None:
            return f"{command}: no session"
        try:
            reply = request_state(self._session, self.keys, command, self.id, timeout_s=2.0)
        except (NoReplyError, ProtocolError) as e:
            log.warning("%s", e)
            return str(e)
        text = f"{command}: " + ("accepted" if reply.accepted else f"refused: {reply.reason}")
        log.info("%s", text)
        return text

    def link_quality(self, now: float) -> LinkQuality:
        """The master's own view of the link over the window (on ``link/quality/<id>``)."""
        # the next publication's seq (the status line shows it too)
        return self.slave.link_quality(now, self.wall_clock(), self._link_seq + 1)

    def _publish_link(self, now: float) -> None:
        if self._link_pub is None or now - self._last_link < 1.0 / LINK_RATE_HZ:
            return
        self._last_link = now
        try:
            msg = self.link_quality(now)
            self._link_seq = msg.seq
            self._link_pub.put(msg.encode())
        except Exception:  # the link figures must never stop the commands
            log.exception("publishing link/quality failed")

    @contextlib.contextmanager
    def attached(self, session: Any, identity_check_s: float = 0.5) -> Iterator[None]:
        """Declare the publisher, the liveliness token and the state subscribers.

        Raises:
            IdentityInUseError: a live master already holds this id (its token answers
                within ``identity_check_s``).
        """
        k, view = self.keys, self.slave
        token = k.alive_master(self.id)
        live = session.liveliness()
        with Declarations() as declared:
            try:
                declared.add(session.declare_subscriber(k.operating_state, view.on_state))
                self._refuse_id_in_use(live, token, identity_check_s)
                self._publisher = declared.add(
                    session.declare_publisher(
                        k.servo_jv(self.id), encoding=payload_encoding(ServoJv), **command_qos()
                    )
                )
                declared.add(live.declare_token(token))
                declared.add(
                    live.declare_subscriber(k.alive_slaves, view.on_slave_token, history=True)
                )
                declared.add(session.declare_subscriber(k.setpoint_js, view.on_setpoint))
                declared.add(PingAnswerer(session, k, self.id, self.clock, view.on_ping))
                declared.add(
                    session.declare_subscriber(k.link_quality("slave"), view.on_slave_link)
                )
                self._link_pub = declared.add(
                    session.declare_publisher(
                        k.link_quality(self.id),
                        encoding=payload_encoding(LinkQuality),
                        **state_qos(),
                    )
                )
                self._session = session
                yield
            finally:
                self._session = None
                self._publisher = None
                self._link_pub = None

    def _refuse_id_in_use(self, live: Any, token: str, wait_s: float) -> None:
        """Refuse an id that a live master holds.

        Behind a router the token itself answers; peer to peer only the slave sees the
        other master's token, and says so in ``operating_state.masters``.

        Raises:
            IdentityInUseError: a live master holds this id.
        """
        holders = [r for r in live.get(token, timeout=wait_s) if r.ok is not None]
        deadline = self.clock() + wait_s
        while not holders and self.slave.masters is None and self.clock() < deadline:
            time.sleep(0.02)
        if holders or self.id in (self.slave.masters or ()):
            raise IdentityInUseError(
                f"master id {self.id!r} is in use: a live master holds {token}; give this "
                "one another id (--id or [master] id)"
            )

    def publish(self, velocity: Vector, deadman: bool) -> None:
        """Put one servo_jv: the hand's velocities only with the deadman held (else zero)."""
        self.seq += 1
        velocity, deadman = command_fields(velocity, deadman, twin=self.slave.twin)
        msg = ServoJv(
            seq=self.seq,
            stamp_mono=self.clock(),
            master=self.id,
            velocity=velocity,
            deadman=deadman,
        )
        if self._publisher is not None:
            self._publisher.put(msg.encode())

    # --- the loop ---

    def run(self, stop: threading.Event, on_tick: Callable[[Master], None] | None = None) -> None:
        """Publish until ``stop``; then zero, and ``disable`` if this master owns the slave."""
        outcome = make_realtime(self.cfg.master.realtime_priority)
        (log.info if outcome.granted or outcome.priority <= 0 else log.warning)(
            "%s", outcome.describe()
        )
        settle_heap()
        worker_stop = threading.Event()
        worker = threading.Thread(
            target=self._worker, args=(worker_stop,), name="master-requests", daemon=True
        )
        worker.start()
        next_publish = self.clock()
        try:
            while not stop.is_set():
                timeout = max(0.0, next_publish - self.clock())
                taken = self.source.read(timeout)
                now = self.clock()
                velocity = self.update(now)
                if self.source.buttons != self._buttons:
                    self._buttons_changed()
                if taken or now >= next_publish:
                    self.publish(velocity, self.deadman)
                    next_publish = now + self.period_s
                self._publish_link(now)
                if on_tick is not None:
                    on_tick(self)
                if not self.source.connected:
                    stop.wait(min(self.period_s, max(0.0, next_publish - self.clock())))
        finally:
            for _ in range(3):
                self.publish(ZERO, False)
            owner = self.slave.state is FsmState.TELEOP and self.slave.owner == self.id
            if owner and self.disable_on_exit:
                self.slave.last_reply = self._disable_holding_still()
            worker_stop.set()
            self._wake.set()
            worker.join(timeout=3)

    def _disable_holding_still(self) -> str:
        """Ask ``disable`` while streaming zeros with the deadman released, until answered.

        A clean exit must end in IDLE, never in the watchdog's FAULT: on a busy machine
        the reply can take longer than the slave's command timeout, so the stream goes on
        (holding every joint still) until the slave has left TELEOP.
        """
        answer: list[str] = []
        done = threading.Event()

        def ask() -> None:
            answer.append(self._ask(Command.DISABLE))
            done.set()

        threading.Thread(target=ask, name="master-disable", daemon=True).start()
        while not done.wait(self.period_s):
            self.publish(ZERO, False)
        return answer[0]

    @property
    def disable_on_exit(self) -> bool:
        """Whether :meth:`run` ends with ``disable`` when this master owns the slave."""
        return True

    def status_line(self) -> str:
        """One line for the terminal: slave state, fault, the link, input."""
        s = self.slave
        fault = f" {s.fault}: {s.fault_detail}" if s.fault else ""
        owner = f" owner {s.owner}" if s.owner else ""
        device = (
            "input ok"
            if self.source.connected and not self.source.problem
            else f"NO INPUT ({self.source.problem})"
        )
        v = " ".join(f"{x:+.3f}" for x in self.velocity)
        dm = "deadman" if self.deadman else "released"
        twin = f" TWO SLAVES ({len(s.slaves)}): holding still" if s.twin else ""
        state = f"slave {s.state or '?'}{twin}{fault}{owner}"
        link = "link " + link_words(self.link_quality(self.clock()))
        if s.link is not None and s.link.speed_scale is not None:
            scale = s.link.speed_scale
            link += f" speed {scale:.0%}" + (f" ({s.link.reason})" if scale < 1.0 else "")
        return f"{state} | {link} | {device} | {dm} v [{v}] | {s.last_reply}"
