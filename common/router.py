"""``flexbridge router``: an embedded Zenoh router, for when no ``zenohd`` is at hand.

It listens where told, forwards between every session that connects, and on SIGINT or
SIGTERM closes its session and exits 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import threading
from collections.abc import Sequence

from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import ConfigError, SessionError
from flexbridge.common.session import add_zenoh_arguments, open_session, settings_from_args
from flexbridge.common.signals import stop_on_signals

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The router's command line."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Run an embedded Zenoh router until SIGINT or SIGTERM.",
        epilog=f"Without --listen the router listens on {DEFAULT_LISTEN}.",
    )
    add_zenoh_arguments(parser)
    return parser


def run(settings: ZenohSettings, stop: threading.Event) -> None:
    """Serve as a router with ``settings`` until ``stop`` is set."""
    with open_session(settings) as session:
        endpoints = ", ".join(settings.listen) or "(none)"
        print(f"router {session.zid()} listening on {endpoints}", flush=True)
        while not stop.wait(0.5):
            pass
    print("router closed", flush=True)


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge router") -> int:
    """Entry point of ``flexbridge router``."""
    args = build_parser(prog).parse_args(argv)
    if args.mode not in (None, "router"):
        print(f"{prog}: error: --mode must be router here, not {args.mode}", file=sys.stderr)
        return 2
    try:
        settings = settings_from_args(args, ZenohSettings(mode="router"))
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    if not settings.listen:
        settings = dataclasses.replace(settings, listen=(DEFAULT_LISTEN,))
    try:
        with stop_on_signals() as stop:
            run(settings, stop)
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except SessionError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    return 0
