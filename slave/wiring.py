"""The slave's Zenoh wiring: what it declares on a session, and the callbacks behind them.

Every callback is brief and never waits: it hands what arrived to the inbox, which
validates it (:mod:`.inbox`). A state command is queued with its query, and the loop
replies when it has handled it; the info query is answered at once from the reply encoded
at INIT. Everything declared is undeclared in reverse order when the block ends.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from flexbridge.common.counters import Counter
from flexbridge.common.errors import IdentityInUseError, ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import (
    Info,
    LinkPing,
    LinkPong,
    Message,
    SetScaleReply,
    StateCommandReply,
)
from flexbridge.common.session import (
    Declarations,
    command_qos,
    is_put,
    payload_encoding,
    state_qos,
)
from flexbridge.common.states import Command
from flexbridge.slave.counters import Counters
from flexbridge.slave.inbox import Inbox
from flexbridge.slave.link import Prober
from flexbridge.slave.telemetry import Outbox


def _refuse_twin(k: Keys, live: Any) -> None:
    """Refuse to start beside a live slave of the same instrument.

    Raises:
        IdentityInUseError: another slave's token answers.
    """
    twins = [str(r.ok.key_expr) for r in live.get(k.alive_slaves, timeout=0.5) if r.ok]
    if twins:
        raise IdentityInUseError(
            f"instrument {k.instrument!r} already has a live slave ({twins[0]}): two "
            "slaves must never answer one master; stop it, or give this one another "
            "[instrument] id"
        )


@dataclass(frozen=True, slots=True)
class Ports:
    """What a Zenoh session reaches of the slave, and nothing else.

    Attributes:
        keys: the instrument's keys.
        inbox: where commands, tokens and requests go (validated there).
        prober: where the link's pongs go.
        counters: a malformed pong or a refused one is counted here.
        clock: the loop's clock (a pong is timed by it).
        identity_of: the certificate the access rules bind to a command key (the audit).
        info_payload: the info reply, encoded at INIT.
        published: every key the slave publishes on (but link/ping), and its message type.
        outbox: where the declared publishers go.
    """

    keys: Keys
    inbox: Inbox
    prober: Prober
    counters: Counters
    clock: Callable[[], float]
    identity_of: Callable[[Command, str], str | None] | None
    info_payload: Callable[[], bytes]
    published: dict[str, type[Message]]
    outbox: Outbox


class _Callbacks:
    """Zenoh's side of the slave: each method is one subscriber's or queryable's callback."""

    def __init__(self, ports: Ports, own_token: str) -> None:
        self.ports = ports
        self.keys = ports.keys
        self.inbox = ports.inbox
        self.own_token = own_token

    def servo(self, sample: Any) -> None:
        key_id = self.keys.last_chunk(str(sample.key_expr), "servo_jv")
        self.inbox.on_servo_jv(key_id, bytes(sample.payload.to_bytes()))

    def master_token(self, sample: Any) -> None:
        master = self.keys.last_chunk(str(sample.key_expr), "alive/master")
        if master is not None:
            alive = is_put(sample)
            self.inbox.on_liveliness(master, alive)
            if not alive:
                self.ports.prober.forget(master)

    def slave_token(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if key != self.own_token and is_put(sample):
            self.inbox.on_twin(key)

    def pong(self, sample: Any) -> None:
        now = self.ports.clock()
        try:
            pong = LinkPong.decode(bytes(sample.payload.to_bytes()))
        except ProtocolError:
            self.ports.counters.add(Counter.REJECTED_MALFORMED)
            return
        key_id = self.keys.last_chunk(str(sample.key_expr), "link/pong")
        refused = self.ports.prober.answer(pong, key_id, now)
        if refused is not None:
            self.ports.counters.add(refused)

    def state_command(self, query: Any) -> None:
        payload = query.payload
        try:
            raw = None if payload is None else bytes(payload.to_bytes())
            command, sender = self.inbox.state_command(str(query.key_expr), raw)
        except ProtocolError as e:
            with query:
                query.reply_err(str(e).encode())
            return

        def respond(reply: StateCommandReply | None, error: str) -> None:
            with query:  # the final reply: the query ends when this block does
                if reply is None:
                    query.reply_err(error.encode())
                else:
                    query.reply(
                        query.key_expr,
                        reply.encode(),
                        encoding=payload_encoding(StateCommandReply),
                    )

        identity_of = self.ports.identity_of
        identity = identity_of(command.command, sender) if identity_of else None
        self.inbox.submit(command, respond, identity)

    def set_scale(self, query: Any) -> None:
        payload = query.payload
        try:
            raw = None if payload is None else bytes(payload.to_bytes())
            request = self.inbox.set_scale(str(query.key_expr), raw)
        except ProtocolError as e:
            with query:
                query.reply_err(str(e).encode())
            return

        def respond(reply: SetScaleReply) -> None:
            with query:
                query.reply(
                    query.key_expr, reply.encode(), encoding=payload_encoding(SetScaleReply)
                )

        self.inbox.submit_scale(request, respond)

    def info(self, query: Any) -> None:
        with query:
            try:
                query.reply(
                    query.key_expr,
                    self.ports.info_payload(),
                    encoding=payload_encoding(Info),
                )
            except ProtocolError as e:
                query.reply_err(str(e).encode())


@contextlib.contextmanager
def attached(session: Any, ports: Ports) -> Iterator[None]:
    """Declare the slave's subscribers, queryables, publishers and token on ``session``.

    What arrives goes to the inbox (commands, tokens, requests) and the prober (pongs);
    the published keys and link/ping are declared and handed to the outbox.

    Raises:
        IdentityInUseError: another slave of the same instrument is alive.
    """
    k = ports.keys
    own_token = k.alive_slave(str(session.zid()))  # a twin's session id differs
    live = session.liveliness()
    _refuse_twin(k, live)
    on = _Callbacks(ports, own_token)
    with Declarations() as declared:
        try:
            declared.add(session.declare_subscriber(k.servo_jv_all, on.servo))
            declared.add(live.declare_subscriber(k.alive_masters, on.master_token, history=True))
            declared.add(live.declare_subscriber(k.alive_slaves, on.slave_token, history=True))
            declared.add(session.declare_queryable(k.state_commands, on.state_command))
            declared.add(session.declare_queryable(k.safety_commands, on.state_command))
            declared.add(session.declare_queryable(k.set_scales, on.set_scale))
            declared.add(session.declare_queryable(k.info, on.info))
            declared.add(session.declare_subscriber(k.link_pong_all, on.pong))
            publishers = {
                k.link_ping: declared.add(
                    session.declare_publisher(
                        k.link_ping, encoding=payload_encoding(LinkPing), **command_qos()
                    )
                )
            }
            for key, cls in ports.published.items():
                publishers[key] = declared.add(
                    session.declare_publisher(key, encoding=payload_encoding(cls), **state_qos())
                )
            declared.add(live.declare_token(own_token))
            ports.outbox.open(publishers)
            yield
        finally:
            ports.outbox.close()
