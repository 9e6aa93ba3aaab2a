"""``flexbridge ctl``: the slave's state machine from the command line.

CRTK's ``enable``, ``disable``, ``pause`` and ``resume`` go to ``state_command/<sender>``,
flexbridge's ``reset`` and ``estop`` to ``safety/<command>/<sender>``, and the reply is
printed; ``status`` prints the next ``operating_state``. Exit status: 0 when the
command was accepted (or a state arrived), 1 when the slave refused it (or a reset left
it in FAULT), 3 when no slave answered within ``--timeout``, 2 for bad arguments.

The slave accepts ``enable`` only from a live master that is streaming at neutral, so
``ctl enable --as MASTER_ID`` asks on behalf of a running master; ``estop`` is accepted
from anyone.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
from collections.abc import Sequence
from typing import Any

from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    seconds,
)
from flexbridge.common.client import NoReplyError, request_state
from flexbridge.common.config import id_problem
from flexbridge.common.errors import ConfigError, ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import OperatingState
from flexbridge.common.session import identity_id, open_session
from flexbridge.common.states import Command
from flexbridge.console.topics import as_json

EXIT_REFUSED = 1
EXIT_NO_ANSWER = 3


def _default_sender() -> str:
    host = "".join(c if c.isalnum() or c in "_.-" else "-" for c in socket.gethostname())
    return f"ctl-{host}"[:64].strip("-.") or "ctl"


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge ctl``."""
    parser = argparse.ArgumentParser(prog=prog, description="Command the slave's state machine.")
    parser.add_argument(
        "action",
        choices=("enable", "disable", "pause", "resume", "reset", "estop", "status"),
        help="what to do",
    )
    add_instrument_arguments(parser)
    parser.add_argument(
        "--as",
        dest="sender",
        default=None,
        help="sender id (default: the --identity's id, else ctl-<host>; enable, pause and "
        "resume need a master's)",
    )
    parser.add_argument("--timeout", type=seconds, default=3.0, help="seconds to wait (default 3)")
    parser.add_argument("--json", action="store_true", help="print the reply as JSON")
    add_console_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge ctl") -> int:  # noqa: PLR0911 - one exit per outcome
    """Entry point of ``flexbridge ctl``."""
    args = build_parser(prog).parse_args(argv)
    sender = args.sender or (identity_id(args.identity) if args.identity else _default_sender())
    why = id_problem(sender)
    if why:
        return error(prog, f"--as {sender}: {why}", 2)
    try:
        keys = Keys(instrument=args.instrument, prefix=args.prefix)
        settings, profile = console_network(args)
    except (ValueError, ConfigError) as e:
        return error(prog, e, 2)
    with open_session(settings, "console", profile) as session:
        if args.action == "status":
            return _status(session, keys, args.timeout, args.json, prog)
        try:
            reply = request_state(session, keys, Command(args.action), sender, args.timeout)
        except NoReplyError as e:
            where = ", ".join(settings.connect or settings.listen) or "a peer"
            denied = (
                f"; or the access rules do not let {profile.identity} send {args.action} "
                f"as {sender}: a denied command gets no answer"
                if profile.settings.enabled
                else ""
            )
            print(
                f"{prog}: {e} (is it running, and reachable at {where}?{denied})",
                file=sys.stderr,
            )
            return EXIT_NO_ANSWER
        except ProtocolError as e:
            print(f"{prog}: error: {e}", file=sys.stderr)
            return EXIT_REFUSED
    if args.json:
        print(json.dumps(as_json(reply)))
    elif reply.accepted:
        print(f"{reply.command}: accepted; the slave is {reply.fsm_state} (CRTK {reply.state})")
    else:
        print(
            f"{reply.command}: refused: {reply.reason} (the slave is {reply.fsm_state}, "
            f"CRTK {reply.state})"
        )
    if reply.accepted and reply.command == "reset" and reply.fsm_state == "FAULT":
        # accepted, but INIT's checks failed again: the reset did not bring it back
        print(
            f"{prog}: reset ran INIT's checks, which failed: the slave is still in FAULT "
            f"(flexbridge ctl status says why)",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    return 0 if reply.accepted else EXIT_REFUSED


def _status(session: Any, keys: Keys, timeout: float, as_json_out: bool, prog: str) -> int:
    got: list[OperatingState] = []
    arrived = threading.Event()

    def on_state(sample: Any) -> None:
        try:
            got.append(OperatingState.decode(bytes(sample.payload.to_bytes())))
        except ProtocolError:
            return
        arrived.set()

    sub = session.declare_subscriber(keys.operating_state, on_state)
    try:
        if not arrived.wait(timeout):
            print(
                f"{prog}: no operating_state from {keys.base} within {timeout:g} s", file=sys.stderr
            )
            return EXIT_NO_ANSWER
    finally:
        sub.undeclare()
    s = got[0]
    if as_json_out:
        print(json.dumps(as_json(s)))
        return 0
    fault = f", fault {s.fault}: {s.fault_detail}" if s.fault else ""
    print(f"{keys.instrument}: {s.fsm_state} (CRTK {s.state}), owner {s.owner or '-'}{fault}")
    return 0
