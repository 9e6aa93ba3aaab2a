"""A master's runtime, shared by its commands and by the bridges' and policies' masters.

Its configuration from a command line (:func:`configured`), its session under its own
security profile (:func:`running`), the slave's command timeout (asked from its ``info``),
and what ``flexbridge drive`` adds: its events as JSON lines (:class:`Events`) and the
enable it asks once the slave is IDLE (:func:`enable_when_idle`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
import threading
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from flexbridge.common.args import security_from_args, settings_from_args
from flexbridge.common.client import NoReplyError, request_info, request_state
from flexbridge.common.config import id_problem, load
from flexbridge.common.errors import ConfigError, ProtocolError
from flexbridge.common.security import profile_for
from flexbridge.common.session import open_session
from flexbridge.common.signals import stop_on_signals
from flexbridge.common.states import Command, FsmState
from flexbridge.master.config import MasterConfig

if TYPE_CHECKING:  # the node is loaded by the command that runs it
    from flexbridge.master.node import Master


def configured(args: argparse.Namespace) -> MasterConfig:
    """The master's config: the file, then the network, security, id and priority options.

    Raises:
        ConfigError: a bad file, value or id.
    """
    cfg = load(MasterConfig, args.config)
    cfg = dataclasses.replace(
        cfg,
        zenoh=settings_from_args(args, cfg.zenoh),
        security=security_from_args(args, cfg.security),
    )
    if args.id is not None:
        why = id_problem(args.id)
        if why:
            raise ConfigError(f"--id {args.id}: {why}")
        cfg = dataclasses.replace(cfg, master=dataclasses.replace(cfg.master, id=args.id))
    if args.realtime_priority is not None:
        cfg = dataclasses.replace(
            cfg,
            master=dataclasses.replace(cfg.master, realtime_priority=args.realtime_priority),
        )
    return cfg


@contextlib.contextmanager
def running(cfg: MasterConfig, master: Any) -> Iterator[tuple[threading.Event, Any]]:
    """A master attached to its session under its own profile, with the stop signals.

    Yields (the stop event, the session).
    """
    with (
        stop_on_signals() as stop,
        open_session(
            cfg.zenoh, "master", profile_for(cfg.security, "master", cfg.master.id)
        ) as session,
        master.attached(session),
    ):
        yield stop, session


class Events:
    """The drive's events, one JSON object per line on stdout (the policy's side reads them)."""

    def __init__(self, out: Any = None) -> None:
        """Events to ``out`` (default stdout)."""
        self.out = out if out is not None else sys.stdout
        self._lock = threading.Lock()

    def emit(self, event: str, **fields: Any) -> None:
        """One event."""
        with self._lock:
            try:
                self.out.write(json.dumps({"event": event, **fields}) + "\n")
                self.out.flush()
            except (OSError, ValueError):  # the reader is gone: the feed's end says so
                pass


def slave_command_timeout_ms(session: Any, cfg: MasterConfig) -> float | None:
    """The slave's watchdog timeout from its ``info``, or None when it does not answer."""
    try:
        info = request_info(session, cfg.instrument.keys, timeout_s=2.0)
    except (NoReplyError, ProtocolError):
        return None
    value = info.config.get("watchdog", {}).get("command_timeout_ms")
    return float(value) if isinstance(value, int | float) else None


def enable_when_idle(
    master: Master, session: Any, events: Events, timeout_s: float, stop: threading.Event
) -> None:
    """Ask ``enable`` once the slave is IDLE and this master's stream has begun."""
    deadline = time.monotonic() + timeout_s
    while not stop.is_set() and (master.slave.state is not FsmState.IDLE or master.seq < 3):
        if time.monotonic() > deadline:
            heard = master.slave.state is not None
            reason = (
                f"the slave is {master.slave.state} after {timeout_s:g} s; enable needs IDLE"
                if heard
                else f"no state heard from the slave in {timeout_s:g} s: not running, not "
                f"reachable, or (under the security profile) master.{master.id} is not in "
                "its roster"
            )
            events.emit("enable", accepted=False, reason=reason)
            return
        time.sleep(0.02)
    if stop.is_set():
        return
    try:
        reply = request_state(session, master.keys, Command.ENABLE, master.id, timeout_s=2.0)
    except (NoReplyError, ProtocolError) as e:
        events.emit("enable", accepted=False, reason=str(e))
        return
    events.emit("enable", accepted=reply.accepted, reason=reply.reason)
