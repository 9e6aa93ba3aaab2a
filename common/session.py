"""Zenoh sessions: the only module of flexbridge that imports zenoh.

It turns :class:`ZenohSettings` (from a role's TOML file and the common command-line
flags ``--mode --connect --listen --zenoh-config --multicast-scouting``) into a
``zenoh.Config`` and opens sessions, and it names the quality of service each stream
gets. Everything else talks to the objects it returns.

Precedence when building a config: a Zenoh JSON5 file first (``config_file``), then the
mode, the endpoints, the lease, the reconnect period and open timeout, then multicast
scouting, which flexbridge turns off unless
``multicast_scouting`` is set or the JSON5 file itself sets
``scouting/multicast/enabled``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from flexbridge.common.config import ZENOH_MODES, ZenohSettings, endpoint_problem
from flexbridge.common.errors import ConfigError, SessionError

__all__ = [
    "ZenohSettings",
    "add_zenoh_arguments",
    "build_config",
    "command_qos",
    "console_settings_from_args",
    "latest_only",
    "open_session",
    "settings_from_args",
    "state_qos",
]


def _insert(conf: zenoh.Config, key: str, value: Any, what: str) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as e:
        raise ConfigError(f"zenoh {what} = {value!r}: rejected by Zenoh: {e}") from None


def build_config(settings: ZenohSettings) -> zenoh.Config:
    """The ``zenoh.Config`` for ``settings``.

    Raises:
        ConfigError: the JSON5 file is unreadable or invalid, or Zenoh rejects a value.
    """
    if settings.config_file:
        path = Path(settings.config_file)
        if not path.is_file():
            raise ConfigError(f"zenoh config_file = {str(path)!r}: no such file")
        try:
            conf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as e:
            raise ConfigError(f"{path}: not a valid Zenoh JSON5 configuration: {e}") from None
        file_sets_multicast = conf.get_json("scouting/multicast/enabled") != "null"
    else:
        conf = zenoh.Config()
        file_sets_multicast = False
    _insert(conf, "mode", settings.mode, "mode")
    if settings.connect:
        _insert(conf, "connect/endpoints", list(settings.connect), "connect")
    if settings.listen:
        _insert(conf, "listen/endpoints", list(settings.listen), "listen")
    _insert(conf, "transport/link/tx/lease", settings.lease_ms, "lease_ms")
    # a link that comes back is found again within about reconnect_ms: the retry period
    # starts at a quarter of it, and one attempt (Zenoh's open timeout) lasts at most that
    retry = {
        "period_init_ms": max(50, settings.reconnect_ms // 4),
        "period_max_ms": settings.reconnect_ms,
        "period_increase_factor": 2,
    }
    _insert(conf, "connect/retry", retry, "reconnect_ms")
    _insert(conf, "transport/unicast/open_timeout", settings.reconnect_ms, "reconnect_ms")
    if settings.multicast_scouting or not file_sets_multicast:
        _insert(conf, "scouting/multicast/enabled", settings.multicast_scouting, "multicast")
    return conf


@contextmanager
def open_session(settings: ZenohSettings) -> Iterator[zenoh.Session]:
    """Open a Zenoh session and close it on the way out, whatever happens.

    Raises:
        ConfigError: ``settings`` do not make a valid Zenoh configuration.
        SessionError: Zenoh could not open the session (a listen endpoint in use, ...).

    A session left open keeps non-daemon threads alive and hangs the interpreter at exit,
    so every session in flexbridge is opened here, inside a ``with``.
    """
    conf = build_config(settings)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        raise SessionError(f"cannot open a Zenoh session: {e}") from None
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]  # the zenoh stub leaves it untyped


def command_qos() -> dict[str, Any]:
    """QoS of the command stream: a late velocity is worse than a lost one."""
    return {
        "priority": zenoh.Priority.REAL_TIME,
        "express": True,
        "congestion_control": zenoh.CongestionControl.DROP,
    }


def state_qos() -> dict[str, Any]:
    """QoS of state and telemetry streams."""
    return {"priority": zenoh.Priority.DATA, "congestion_control": zenoh.CongestionControl.DROP}


def is_put(sample: zenoh.Sample) -> bool:
    """True for a PUT sample (a liveliness token appearing), False for a DELETE."""
    return bool(sample.kind == zenoh.SampleKind.PUT)


def latest_only() -> zenoh.handlers.RingChannel[zenoh.Sample]:
    """A receive handler that keeps only the newest sample (a ring of one)."""
    return zenoh.handlers.RingChannel(1)


# --- the common command-line flags ---


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mode --connect --listen --zenoh-config --multicast-scouting``."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", choices=ZENOH_MODES, help="Zenoh mode (default: from config)")
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.20:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        "-l",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    group.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 configuration file")
    group.add_argument(
        "--multicast-scouting",
        action="store_true",
        default=None,
        help="discover peers by multicast (off by default)",
    )


def settings_from_args(args: argparse.Namespace, base: ZenohSettings) -> ZenohSettings:
    """``base`` (from the config file) with the command-line flags applied over it.

    Raises:
        ConfigError: an endpoint given on the command line is malformed.
    """
    changes: dict[str, Any] = {}
    if args.mode is not None:
        changes["mode"] = args.mode
    for name in ("connect", "listen"):
        endpoints = getattr(args, name)
        if endpoints:
            for ep in endpoints:
                why = endpoint_problem(ep)
                if why:
                    raise ConfigError(f"--{name} {ep}: {why}")
            changes[name] = tuple(endpoints)
    if args.zenoh_config is not None:
        changes["config_file"] = args.zenoh_config
    if args.multicast_scouting:
        changes["multicast_scouting"] = True
    return dataclasses.replace(base, **changes)


CONSOLE_DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
"""Where a console command (monitor, ctl, record) connects when told nothing: a local slave."""


def console_settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """A console command's settings: its flags, or ``connect`` to a local slave by default.

    The default applies only when none of ``--connect``, ``--listen`` and
    ``--zenoh-config`` is given: a monitor told to listen somewhere listens there only,
    and no slave that happens to run on the default port leaks in.

    Raises:
        ConfigError: an endpoint given on the command line is malformed.
    """
    settings = settings_from_args(args, ZenohSettings())
    if not (settings.connect or settings.listen or settings.config_file):
        settings = dataclasses.replace(settings, connect=(CONSOLE_DEFAULT_CONNECT,))
    return settings
