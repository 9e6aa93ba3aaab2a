"""Asking the slave: the state-command and ``info`` queryables, from any process.

A state command goes to the key of its kind with the sender's id last
(:meth:`Keys.command_key`): the slave refuses one whose payload names another sender.

These take an open Zenoh session (from :func:`flexbridge.common.session.open_session`)
and never import zenoh themselves; every request carries its payload's encoding.
"""

from __future__ import annotations

import time
from typing import Any

from flexbridge.common.errors import FlexbridgeError, ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Command, Info, StateCommand, StateCommandReply
from flexbridge.common.session import payload_encoding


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
    return StateCommandReply.decode(_first_payload(replies, f"state_command {command}"))


def request_info(session: Any, keys: Keys, timeout_s: float = 2.0) -> Info:
    """The slave's versions, configuration and model parameters.

    Raises:
        NoReplyError: no slave answered within ``timeout_s``.
        ProtocolError: the answer is not a valid Info.
    """
    replies = session.get(keys.info, timeout=timeout_s)
    return Info.decode(_first_payload(replies, "info"))
