"""The slave's Zenoh wiring: what it declares on a session, and the callbacks behind them.

Every callback is brief and never waits: it hands what arrived to the inbox, which
validates it (:mod:`.inbox`). A state command is queued with its query, and the loop
replies when it has handled it; the info query is answered at once from the reply encoded
at INIT. Everything declared is undeclared in reverse order when the block ends.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from flexbridge.common.errors import IdentityInUseError, ProtocolError
from flexbridge.common.messages import Info, LinkPing, LinkPong, SetScaleReply, StateCommandReply
from flexbridge.common.session import (
    Declarations,
    command_qos,
    is_put,
    payload_encoding,
    state_qos,
)

if TYPE_CHECKING:  # the slave owns its wiring; the type is only annotated here
    from flexbridge.slave.node import Slave


def _refuse_twin(slave: Slave, live: Any) -> None:
    """Refuse to start beside a live slave of the same instrument.

    Raises:
        IdentityInUseError: another slave's token answers.
    """
    k = slave.keys
    twins = [str(r.ok.key_expr) for r in live.get(k.alive_slaves, timeout=0.5) if r.ok]
    if twins:
        raise IdentityInUseError(
            f"instrument {k.instrument!r} already has a live slave ({twins[0]}): two "
            "slaves must never answer one master; stop it, or give this one another "
            "[instrument] id"
        )


class _Callbacks:
    """Zenoh's side of the slave: each method is one subscriber's or queryable's callback."""

    def __init__(self, slave: Slave, own_token: str) -> None:
        self.slave = slave
        self.keys = slave.keys
        self.own_token = own_token

    def servo(self, sample: Any) -> None:
        key_id = self.keys.last_chunk(str(sample.key_expr), "servo_jv")
        self.slave.inbox.on_servo_jv(key_id, bytes(sample.payload.to_bytes()))

    def master_token(self, sample: Any) -> None:
        master = self.keys.last_chunk(str(sample.key_expr), "alive/master")
        if master is not None:
            alive = is_put(sample)
            self.slave.inbox.on_liveliness(master, alive)
            if not alive:
                self.slave.link.prober.forget(master)

    def slave_token(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if key != self.own_token and is_put(sample):
            self.slave.inbox.on_twin(key)

    def pong(self, sample: Any) -> None:
        s = self.slave
        now = s.clock()
        try:
            pong = LinkPong.decode(bytes(sample.payload.to_bytes()))
        except ProtocolError:
            s.inbox.count("rejected_malformed")
            return
        key_id = self.keys.last_chunk(str(sample.key_expr), "link/pong")
        refused = s.link.prober.answer(pong, key_id, now)
        if refused:
            s.inbox.count(refused)

    def state_command(self, query: Any) -> None:
        s = self.slave
        payload = query.payload
        try:
            raw = None if payload is None else bytes(payload.to_bytes())
            command, sender = s.inbox.state_command(str(query.key_expr), raw)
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

        identity = s.identity_of(command.command, sender) if s.identity_of else None
        s.inbox.submit(command, respond, identity)

    def set_scale(self, query: Any) -> None:
        s = self.slave
        payload = query.payload
        try:
            raw = None if payload is None else bytes(payload.to_bytes())
            request = s.inbox.set_scale(str(query.key_expr), raw)
        except ProtocolError as e:
            with query:
                query.reply_err(str(e).encode())
            return

        def respond(reply: SetScaleReply) -> None:
            with query:
                query.reply(
                    query.key_expr, reply.encode(), encoding=payload_encoding(SetScaleReply)
                )

        s.inbox.submit_scale(request, respond)

    def info(self, query: Any) -> None:
        with query:
            try:
                query.reply(
                    query.key_expr,
                    self.slave.reports.info_payload(),
                    encoding=payload_encoding(Info),
                )
            except ProtocolError as e:
                query.reply_err(str(e).encode())


@contextlib.contextmanager
def attached(slave: Slave, session: Any) -> Iterator[None]:
    """Declare the slave's subscribers, queryables, publishers and token on ``session``.

    Raises:
        IdentityInUseError: another slave of the same instrument is alive.
    """
    k = slave.keys
    own_token = k.alive_slave(str(session.zid()))  # a twin's session id differs
    live = session.liveliness()
    _refuse_twin(slave, live)
    on = _Callbacks(slave, own_token)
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
            for key, cls in slave.reports.published_keys().items():
                publishers[key] = declared.add(
                    session.declare_publisher(key, encoding=payload_encoding(cls), **state_qos())
                )
            declared.add(live.declare_token(own_token))
            slave.outbox.open(publishers)
            yield
        finally:
            slave.outbox.close()
