"""What Zenoh's threads hand to the slave's loop: validated inputs and typed events.

Both inputs are validated here, in one place: a ``servo_jv`` (decoded, its key's id, the
master's liveliness token, its seq against the last one and its own stamps) and a state
command (decoded, its key's sender and the commands that key may carry). What passes is
kept for the loop: the owner's newest command in a one-slot mailbox, every master's latest
for the neutral checks, and a queue of events (state requests with the query that answers
them, owner losses, a twin slave). Every method is thread-safe and brief: the callbacks
never wait and never touch the hardware.
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field

from flexbridge.common.counters import Counter
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import (
    ServoJv,
    SetScale,
    SetScaleReply,
    StateCommand,
    StateCommandReply,
)
from flexbridge.slave.counters import Counters

log = logging.getLogger("flexbridge.slave")

MAX_MASTERS = 32
"""Masters whose latest input the slave tracks; more are dropped and counted. A slot is
held only by a master whose liveliness token is present, and freed when it goes."""
SEQ_RATE_MAX_HZ = 2000.0
"""A master's seq may not run ahead of its own stamps faster than this (plus SEQ_SLACK):
a seq far ahead of the last one is a forgery or a corruption, never a gap in the link."""
SEQ_SLACK = 64


@dataclass(frozen=True, slots=True)
class Arrival:
    """A validated command and when it arrived (loop clock)."""

    command: ServoJv
    t: float


@dataclass(slots=True)
class StateRequest:
    """A state command waiting for the loop; ``respond`` answers its Zenoh query."""

    command: StateCommand
    identity: str | None = None
    """The certificate name the access rules bind to the key it came on (None: no TLS)."""
    reply: Future[StateCommandReply] = field(default_factory=Future)
    respond: Callable[[StateCommandReply | None, str], None] | None = None

    def answer(self, reply: StateCommandReply | None, error: str = "") -> None:
        """Complete the request (``reply`` None: refused with ``error``)."""
        if reply is not None:
            self.reply.set_result(reply)
        else:
            self.reply.set_exception(RuntimeError(error))
        if self.respond is not None:
            try:
                self.respond(reply, error)
            except Exception:  # a query whose asker is gone
                log.debug("could not answer a state_command query", exc_info=True)


@dataclass(slots=True)
class ScaleRequest:
    """A ``set_scale`` waiting for the loop; ``respond`` answers its Zenoh query."""

    request: SetScale
    reply: Future[SetScaleReply] = field(default_factory=Future)
    respond: Callable[[SetScaleReply], None] | None = None

    def answer(self, reply: SetScaleReply) -> None:
        """Complete the request."""
        self.reply.set_result(reply)
        if self.respond is not None:
            try:
                self.respond(reply)
            except Exception:  # a query whose asker is gone
                log.debug("could not answer a set_scale query", exc_info=True)


@dataclass(frozen=True, slots=True)
class OwnerLost:
    """The owner's liveliness token went away."""

    master: str


@dataclass(frozen=True, slots=True)
class TwinSeen:
    """Another slave declared itself for this instrument."""

    token: str


Event = StateRequest | ScaleRequest | OwnerLost | TwinSeen


class Inbox:
    """Everything Zenoh's threads hand to the loop; every method is thread-safe and brief."""

    def __init__(self, keys: Keys, clock: Callable[[], float], counters: Counters) -> None:
        """An empty inbox for the instrument of ``keys``; it raises ``counters``."""
        self._keys = keys
        self._clock = clock
        self._lock = threading.Lock()
        self._count = counters.add
        self.wake = threading.Event()
        self._latest: dict[str, Arrival] = {}
        self._last_seq: dict[str, int] = {}
        self._alive: set[str] = set()
        self._owner: str | None = None
        self._pending: Arrival | None = None
        self._events: collections.deque[Event] = collections.deque()

    # --- from Zenoh ---

    def on_servo_jv(self, key_id: str | None, payload: bytes) -> None:
        """Validate one servo_jv; keep it as its master's latest, wake the loop for the owner's.

        ``key_id`` is the id the key ends in: a payload that claims another master is refused.
        """
        t = self._clock()
        try:
            cmd = ServoJv.decode(payload)
        except ProtocolError:
            self._count(Counter.REJECTED_MALFORMED)
            return
        with self._lock:
            refused = self._refusal(cmd, key_id)
            if refused:
                self._count(refused)
                return
            self._last_seq[cmd.master] = cmd.seq
            arrival = Arrival(cmd, t)
            self._latest[cmd.master] = arrival
            if self._owner is None:
                return
            if cmd.master != self._owner:
                self._count(Counter.REJECTED_NOT_OWNER)
                return
            self._pending = arrival
        self.wake.set()

    def _refusal(self, cmd: ServoJv, key_id: str | None) -> Counter | None:  # noqa: PLR0911 - one return per rule
        """The counter of the rule ``cmd`` breaks, or None (call with the lock held)."""
        if cmd.master != key_id:
            return Counter.REJECTED_IDENTITY
        if cmd.master not in self._alive:
            return Counter.REJECTED_NO_TOKEN
        if cmd.master not in self._latest and len(self._latest) >= MAX_MASTERS:
            return Counter.REJECTED_TOO_MANY_MASTERS
        last = self._last_seq.get(cmd.master)
        if last is None:
            return None
        if cmd.seq <= last:
            return Counter.REJECTED_STALE_SEQ
        before = self._latest.get(cmd.master)
        span = max(0.0, cmd.stamp_mono - before.command.stamp_mono) if before else 0.0
        if cmd.seq - last > SEQ_SLACK + span * SEQ_RATE_MAX_HZ:
            return Counter.REJECTED_SEQ_JUMP
        return None

    def state_command(self, key: str, payload: bytes | None) -> tuple[StateCommand, str]:
        """The state command a query on ``key`` carries and the sender its key names.

        Counted ``rejected_state_command`` when refused (and ``rejected_identity`` when the
        payload names another sender than the key).

        Raises:
            ProtocolError: no valid payload, not a command key, a payload that names
                another sender than the key, or a command that does not travel on that key.
        """
        try:
            return self._state_command(key, payload)
        except ProtocolError:
            self._count(Counter.REJECTED_STATE_COMMAND)
            raise

    def _state_command(self, key: str, payload: bytes | None) -> tuple[StateCommand, str]:
        if payload is None:
            raise ProtocolError("a state command query needs a StateCommand payload")
        command = StateCommand.decode(payload)
        allowed = self._keys.commands_allowed_on(key)
        if allowed is None:
            raise ProtocolError(f"{key}: not a state command key")
        commands, sender = allowed
        if command.sender != sender:
            self._count(Counter.REJECTED_IDENTITY)
            raise ProtocolError(
                f"sender = {command.sender!r} but the key is {sender!r}'s: a command is "
                "accepted only on its sender's own key"
            )
        if command.command not in commands:
            raise ProtocolError(
                f"{command.command} does not travel on {key}: CRTK's commands go to "
                "state_command/<sender>, reset and estop to safety/<command>/<sender>"
            )
        return command, sender

    def set_scale(self, key: str, payload: bytes | None) -> SetScale:
        """The request a ``teleop/set_scale/<sender>`` query carries (``rejected_set_scale``).

        Raises:
            ProtocolError: no valid payload, or one that names another sender than the key.
        """
        try:
            if payload is None:
                raise ProtocolError("a set_scale query needs a SetScale payload")
            request = SetScale.decode(payload)
            sender = self._keys.last_chunk(key, "teleop/set_scale")
            if request.sender != sender:
                raise ProtocolError(
                    f"sender = {request.sender!r} but the key is {sender!r}'s: a request is "
                    "accepted only on its sender's own key"
                )
        except ProtocolError:
            self._count(Counter.REJECTED_SET_SCALE)
            raise
        return request

    def submit_scale(
        self, request: SetScale, respond: Callable[[SetScaleReply], None] | None = None
    ) -> Future[SetScaleReply]:
        """Queue a set_scale for the loop; its reply arrives in the future (and ``respond``)."""
        queued = ScaleRequest(request, respond=respond)
        with self._lock:
            self._events.append(queued)
        self.wake.set()
        return queued.reply

    def on_liveliness(self, master: str, alive: bool) -> None:
        """A master's token appeared or went away (its slot is freed with it)."""
        with self._lock:
            if alive:
                self._alive.add(master)
                self._last_seq.pop(master, None)  # a new run of that master starts its seq again
            else:
                self._alive.discard(master)
                self._latest.pop(master, None)
                self._last_seq.pop(master, None)
                if master == self._owner:
                    self._events.append(OwnerLost(master))
        log.debug("master %s's liveliness token %s", master, "appeared" if alive else "went away")
        if not alive:
            self.wake.set()

    def on_twin(self, token: str) -> None:
        """Another slave's token for this instrument appeared."""
        with self._lock:
            self._count(Counter.TWIN_SLAVES)
            self._events.append(TwinSeen(token))
        self.wake.set()

    def submit(
        self,
        command: StateCommand,
        respond: Callable[[StateCommandReply | None, str], None] | None = None,
        identity: str | None = None,
    ) -> Future[StateCommandReply]:
        """Queue a state command for the loop; its reply arrives in the future (and ``respond``)."""
        request = StateRequest(command, identity, respond=respond)
        with self._lock:
            self._events.append(request)
        self.wake.set()
        return request.reply

    # --- from the loop ---

    def set_owner(self, owner: str | None) -> None:
        """Who owns the instrument now (commands from others are then refused)."""
        with self._lock:
            self._owner = owner
            self._pending = None

    def take_pending(self) -> Arrival | None:
        """The owner's newest command since the last call, if any."""
        with self._lock:
            pending, self._pending = self._pending, None
            return pending

    def take_events(self) -> list[Event]:
        """State requests and owner losses since the last call."""
        with self._lock:
            events = list(self._events)
            self._events.clear()
            return events

    def latest(self, master: str) -> Arrival | None:
        """That master's newest valid command."""
        with self._lock:
            return self._latest.get(master)

    def alive_masters(self) -> tuple[str, ...]:
        """The ids whose liveliness tokens are present, sorted."""
        with self._lock:
            return tuple(sorted(self._alive))

    def is_alive(self, master: str) -> bool:
        """Whether the master's liveliness token is present."""
        with self._lock:
            return master in self._alive

    def inputs_neutral(self, now: float, fresh_s: float) -> bool:
        """True when no master has sent a non-neutral command within ``fresh_s``."""
        with self._lock:
            return all(
                a.command.is_neutral or not a.command.deadman
                for a in self._latest.values()
                if now - a.t <= fresh_s
            )
