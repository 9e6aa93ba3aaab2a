"""``flexbridge router``: an embedded Zenoh router, for when no ``zenohd`` is at hand.

It listens where told, forwards between every session that connects, and on SIGINT or
SIGTERM closes its session and exits 0. With the security profile (``--certs`` or
``[security] enabled`` in the ``--config`` file, the slave's TOML) it runs mutual TLS and
enforces the access rules of that file's roster for its instrument: behind a router the
rules live on the router, which every process reaches. Given one ``--config`` per
instrument, it carries them all, each with its own roster's rules (two hands, two
instruments, one router: a master's certificate is bound to its own instrument).
"""

from __future__ import annotations

import argparse
import dataclasses
import threading
from collections.abc import Sequence

from flexbridge.common.args import (
    add_security_arguments,
    add_zenoh_arguments,
    error,
    security_from_args,
    settings_from_args,
)
from flexbridge.common.config import InstrumentSettings, ZenohSettings, load_section
from flexbridge.common.errors import ConfigError
from flexbridge.common.realtime import add_realtime_argument, make_realtime
from flexbridge.common.security import (
    Profile,
    SlaveSecuritySettings,
    acl_section,
    merge_acl,
    profile_for,
)
from flexbridge.common.session import LOCAL_ENDPOINT, open_session
from flexbridge.common.signals import stop_on_signals

DEFAULT_LISTEN = f"tcp/{LOCAL_ENDPOINT}"


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The router's command line."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Run an embedded Zenoh router until SIGINT or SIGTERM.",
        epilog=f"Without --listen the router listens on {DEFAULT_LISTEN} (tls/ with "
        "--certs); beyond loopback it needs the security profile or --insecure.",
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        action="append",
        help="a slave's TOML: its [instrument] and [security] roster give the rules; once "
        "per instrument the router carries (the first file's [security] table is used)",
    )
    parser.add_argument("--name", default="router", help="certificate router.<name> (default)")
    add_zenoh_arguments(parser)
    add_security_arguments(parser)
    add_realtime_argument(parser)
    return parser


def run(
    settings: ZenohSettings,
    stop: threading.Event,
    profile: Profile | None = None,
    realtime_priority: int = 0,
) -> None:
    """Serve as a router with ``settings`` until ``stop`` is set."""
    with open_session(settings, "router", profile) as session:
        if realtime_priority:  # after the session: its runtime's threads too
            print(make_realtime(realtime_priority).describe(), flush=True)
        endpoints = ", ".join(settings.listen) or "(none)"
        print(f"router {session.zid()} listening on {endpoints}", flush=True)
        while not stop.wait(0.5):
            pass
    print("router closed", flush=True)


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge router") -> int:
    """Entry point of ``flexbridge router``."""
    args = build_parser(prog).parse_args(argv)
    if args.mode not in (None, "router"):
        return error(prog, f"--mode must be router here, not {args.mode}", 2)
    try:
        tables = [
            (
                load_section(InstrumentSettings, path, "instrument"),
                load_section(SlaveSecuritySettings, path, "security"),
            )
            for path in args.config or ()  # only the two tables the rules need are read
        ] or [(InstrumentSettings(), SlaveSecuritySettings())]
        ids = [i.id for i, _ in tables]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"--config: two files name the same instrument ({ids})")
        settings = settings_from_args(args, ZenohSettings(mode="router"))
        sec = security_from_args(args, tables[0][1])
        profile = profile_for(sec, "router", args.name, tables[0][0].keys, sec.roster)
        if profile.acl is not None and len(tables) > 1:
            acls = [acl_section(i.keys, s.roster, slave_behind=True) for i, s in tables]
            profile = dataclasses.replace(profile, acl=merge_acl(acls))
    except (ConfigError, ValueError) as e:
        return error(prog, e, 2)
    if not settings.listen:
        listen = "tls/" + LOCAL_ENDPOINT if sec.enabled else DEFAULT_LISTEN
        settings = dataclasses.replace(settings, listen=(listen,))
    with stop_on_signals() as stop:
        run(settings, stop, profile, args.realtime_priority or 0)
    return 0
