"""``flexbridge list``: the instruments, masters, monitors and routers on the network.

Everything comes from liveliness (``<prefix>/<instrument>/alive/<role>/<id>``) and, for
each instrument, its next ``operating_state`` (state, owner, and the masters whose tokens
the slave sees); routers are the Zenoh routers this session reaches. It never publishes.
In a peer-to-peer setup a process sees the tokens of the peers it is connected to (the
slave's) and learns the masters from the slave; behind a router it sees every token.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from flexbridge.common.args import (
    add_console_arguments,
    console_network,
    error,
    positive_float,
)
from flexbridge.common.errors import ProtocolError
from flexbridge.common.keys import DEFAULT_PREFIX, ROLES
from flexbridge.common.messages import OperatingState
from flexbridge.common.session import open_session


@dataclass
class Instrument:
    """What the network says about one instrument."""

    id: str
    slaves: list[str] = field(default_factory=list)
    masters: list[str] = field(default_factory=list)
    monitors: list[str] = field(default_factory=list)
    state: str | None = None
    fsm_state: str | None = None
    owner: str | None = None
    fault: str | None = None


def parse_token(prefix: str, key: str) -> tuple[str, str, str] | None:
    """(instrument, role, id) of a liveliness key under ``prefix``, or None."""
    head = prefix + "/"
    if not key.startswith(head):
        return None
    parts = key[len(head) :].split("/")
    if len(parts) != 4 or parts[1] != "alive" or parts[2] not in ROLES:
        return None
    return parts[0], parts[2], parts[3]


def gather(tokens: Sequence[str], prefix: str) -> dict[str, Instrument]:
    """Group liveliness keys by instrument."""
    found: dict[str, Instrument] = {}
    for key in tokens:
        parsed = parse_token(prefix, key)
        if parsed is None:
            continue
        instrument, role, ident = parsed
        entry = found.setdefault(instrument, Instrument(instrument))
        getattr(entry, f"{role}s").append(ident)
    for entry in found.values():
        for name in ("slaves", "masters", "monitors"):
            getattr(entry, name).sort()
    return found


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge list``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="List the instruments, masters, monitors and routers seen."
    )
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default flexbridge)")
    parser.add_argument(
        "--instrument",
        help="only this instrument (needed under the access rules, which grant one "
        "instrument's keys, not a wildcard over all of them)",
    )
    parser.add_argument(
        "--timeout",
        type=positive_float(60.0),
        default=1.5,
        help="seconds to listen for answers (default 1.5)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    add_console_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge list") -> int:
    """Entry point of ``flexbridge list``."""
    args = build_parser(prog).parse_args(argv)
    if not 0.1 <= args.timeout <= 60:
        return error(prog, f"--timeout {args.timeout}: must be 0.1 to 60 s", 2)
    settings, profile = console_network(args)  # errors: one line from the dispatcher
    with open_session(settings, "console", profile) as session:
        found, routers = _ask(session, args.prefix, args.timeout, args.instrument or "*")
    if args.json:
        doc = {"instruments": [asdict(i) for i in found.values()], "routers": routers}
        print(json.dumps(doc, indent=2))
        return 0
    if not found:
        print(f"no instrument seen under {args.prefix}/ within {args.timeout:g} s")
    for i in found.values():
        state = f"{i.fsm_state} (CRTK {i.state})" if i.state else "state unknown"
        fault = f", fault {i.fault}" if i.fault else ""
        print(
            f"{i.id}: {state}, owner {i.owner or '-'}{fault}; slaves {len(i.slaves)}"
            f"{' (TWIN!)' if len(i.slaves) > 1 else ''}; masters {', '.join(i.masters) or '-'}; "
            f"monitors {', '.join(i.monitors) or '-'}"
        )
    print(f"routers: {', '.join(routers) or '-'}")
    return 0


def _ask(
    session: Any, prefix: str, timeout: float, instrument: str = "*"
) -> tuple[dict[str, Instrument], list[str]]:
    states: dict[str, OperatingState] = {}
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        key = str(sample.key_expr)
        instrument = key[len(prefix) + 1 :].split("/", 1)[0]
        try:
            msg = OperatingState.decode(bytes(sample.payload.to_bytes()))
        except ProtocolError:
            return
        with lock:
            states[instrument] = msg

    sub = session.declare_subscriber(f"{prefix}/{instrument}/operating_state", on_state)
    try:
        replies = session.liveliness().get(f"{prefix}/{instrument}/alive/**", timeout=timeout)
        tokens = [str(r.ok.key_expr) for r in replies if r.ok is not None]
        found = gather(tokens, prefix)
        # each seen slave's next operating_state, for up to the whole timeout again (it
        # stops at the last one): a hard 1 s here missed them behind a router on a busy
        # machine, and the instrument was listed with no state and no owner
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with lock:
                if all(i.id in states for i in found.values() if i.slaves):
                    break
            time.sleep(0.05)
    finally:
        sub.undeclare()
    with lock:
        for ident, msg in states.items():
            entry = found.setdefault(ident, Instrument(ident))
            entry.state, entry.fsm_state = str(msg.state), str(msg.fsm_state)
            entry.owner = msg.owner
            entry.masters = sorted(set(entry.masters) | set(msg.masters))
            entry.fault = None if msg.fault is None else str(msg.fault)
    routers = [str(z) for z in session.info.routers_zid()]
    return found, routers
