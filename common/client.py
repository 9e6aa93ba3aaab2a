"""Asking the slave: the state-command and ``info`` queryables, from any process.

A state command goes to the key of its kind with the sender's id last
(:meth:`Keys.command_key`): the slave refuses one whose payload names another sender.

These take an open Zenoh session (from :func:`flexbridge.common.session.open_session`)
and never import zenoh themselves; every request carries its payload's encoding.
:class:`PingAnswerer` is every master's answer to the slave's link probes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from flexbridge.common.errors import FlexbridgeError, ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import (
    Info,
    LinkPing,
    LinkPong,
    SetScale,
    SetScaleReply,
    StateCommand,
    StateCommandReply,
)
from flexbridge.common.session import Declarations, command_qos, payload_encoding
from flexbridge.common.states import Command


class NoReplyError(FlexbridgeError):
    """The slave did not answer in time (not running, or not reachable)."""


def _first_payload(replies: Any, what: str) -> bytes:
    for reply in replies:
        ok = reply.ok
        if ok is not None:
            return bytes(ok.payload.to_bytes())
        err = reply.err
        detail = err.payload.to_string() if err is not None else "an error"
        raise ProtocolError(f"{what}: the slave answered with an error: {detail}")
    raise NoReplyError(f"{what}: no reply from the slave")


def request_state(
    session: Any, keys: Keys, command: Command, sender: str, timeout_s: float = 2.0
) -> StateCommandReply:
    """Send ``command`` to the slave's state machine and return its answer.

    Raises:
        NoReplyError: no slave answered within ``timeout_s``.
        ProtocolError: the answer is not a valid reply.
    """
    request = StateCommand(command=command, sender=sender, stamp_epoch=time.time())
    key = keys.command_key(command, sender)
    replies = session.get(
        key, payload=request.encode(), encoding=payload_encoding(StateCommand), timeout=timeout_s
    )
    return StateCommandReply.decode(_first_payload(replies, f"{command} on {key}"))


def request_scale(
    session: Any, keys: Keys, scale: float, sender: str, timeout_s: float = 2.0
) -> SetScaleReply:
    """Ask the slave for a new motion scale (only TELEOP's owner may; within its bounds).

    Raises:
        NoReplyError: no slave answered within ``timeout_s``.
        ProtocolError: ``scale`` is beyond what the wire carries, or the answer is invalid.
    """
    request = SetScale(scale=scale, sender=sender, stamp_epoch=time.time())
    key = keys.set_scale(sender)
    replies = session.get(
        key, payload=request.encode(), encoding=payload_encoding(SetScale), timeout=timeout_s
    )
    return SetScaleReply.decode(_first_payload(replies, f"set_scale on {key}"))


def request_info(session: Any, keys: Keys, timeout_s: float = 2.0) -> Info:
    """The slave's versions, configuration and model parameters.

    Raises:
        NoReplyError: no slave answered within ``timeout_s``.
        ProtocolError: the answer is not a valid Info.
    """
    replies = session.get(keys.info, timeout=timeout_s)
    return Info.decode(_first_payload(replies, "info"))


class PingAnswerer:
    """A master's duty: answer the slave's link probes at once, from Zenoh's thread.

    The slave times the answers on its own clock (``link/ping`` -> ``link/pong/<id>``);
    a master that does not answer leaves the slave's link unmeasured, and it then holds
    every joint still. ``on_ping`` (optional) sees each valid probe and its arrival time.
    """

    def __init__(
        self,
        session: Any,
        keys: Keys,
        master: str,
        clock: Callable[[], float] = time.monotonic,
        on_ping: Callable[[LinkPing, float], None] | None = None,
    ) -> None:
        """Declare the answer publisher and the probe subscriber."""
        self.master, self.clock, self.on_ping = master, clock, on_ping
        self.answered = 0
        self.malformed = 0
        self._declared = Declarations()
        self._pub = self._declared.add(
            session.declare_publisher(
                keys.link_pong(master), encoding=payload_encoding(LinkPong), **command_qos()
            )
        )
        self._declared.add(session.declare_subscriber(keys.link_ping, self._on_ping))

    def _on_ping(self, sample: Any) -> None:
        now = self.clock()
        try:
            ping = LinkPing.decode(bytes(sample.payload.to_bytes()))
        except ProtocolError:
            self.malformed += 1
            return
        pong = LinkPong(master=self.master, seq=ping.seq, nonce=ping.nonce, stamp_mono=now)
        self._pub.put(pong.encode())
        self.answered += 1
        if self.on_ping is not None:
            self.on_ping(ping, now)

    def undeclare(self) -> None:
        """Stop answering."""
        self._declared.close()
