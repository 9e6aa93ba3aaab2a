"""The command-line arguments every flexbridge command shares, and argparse types for them.

The numbers every command takes are refused at parse time: argparse turns the
``ValueError`` into ``<prog>: error: argument --x: <why>`` and exit 2, one line, no
traceback. The Zenoh flags (``--mode --connect --listen --zenoh-config
--multicast-scouting``), the security flags (``--certs --identity --insecure``) and the
instrument selection (``--instrument --all --prefix``) are added and read here, so every
command spells them alike.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable
from typing import Any, TypeVar

from flexbridge.common.config import ZENOH_MODES, ZenohSettings, endpoint_problem
from flexbridge.common.errors import ConfigError
from flexbridge.common.keys import DEFAULT_INSTRUMENT, DEFAULT_PREFIX
from flexbridge.common.security import Profile, SecuritySettings
from flexbridge.common.session import LOCAL_ENDPOINT


def error(prog: str, message: object, status: int) -> int:
    """Say ``<prog>: error: <message>`` on stderr, as argparse does; returns ``status``."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return status


N = TypeVar("N", int, float)


def _within(
    convert: Callable[[str], N], kind: str, lo: N, hi: N, between: str
) -> Callable[[str], N]:
    """A parser of ``convert(text)`` within [lo, hi], said as ``must be <between>``."""

    def parse(text: str) -> N:
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text}: must be {between}")
        return value

    return parse


def positive_float(limit: float = math.inf) -> Callable[[str], float]:
    """A finite number above 0 and at most ``limit`` (seconds, a rate, a speed)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{text}: must be a finite number above 0")
        if value > limit:
            raise argparse.ArgumentTypeError(f"{text}: must be at most {limit:g}")
        return value

    return parse


def number(lo: float, hi: float) -> Callable[[str], float]:
    """A number within [lo, hi] (a delay, a probability, a duration with a floor)."""
    return _within(float, "a number", lo, hi, f"between {lo:g} and {hi:g}")  # NaN fails too


def split_host_port(text: str) -> tuple[str, int] | None:
    """``HOST:PORT`` (``[::1]:PORT`` too) -> (host, port), or None when it is not one."""
    host, sep, port = text.rpartition(":")
    if not sep or not host.strip("[]") or not port.isdigit() or not 0 <= int(port) <= 65535:
        return None
    return host.strip("[]"), int(port)


def host_port(text: str) -> tuple[str, int]:
    """A ``HOST:PORT`` argument."""
    found = split_host_port(text)
    if found is None:
        raise argparse.ArgumentTypeError(f"{text!r}: must be HOST:PORT, for example 127.0.0.1:7448")
    return found


def positive_int(limit: int = 2**31) -> Callable[[str], int]:
    """A whole number of at least 1 and at most ``limit`` (a count)."""
    return _within(int, "a whole number", 1, limit, f"between 1 and {limit}")


IMAGE_TYPES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")
"""The image types a plot may be written as (chosen by the file name's extension)."""


def image_path(text: str) -> str:
    """A file name whose extension is an image type matplotlib writes."""
    suffix = text[text.rfind(".") :].lower() if "." in text else ""
    if suffix not in IMAGE_TYPES:
        raise argparse.ArgumentTypeError(
            f"{text}: the image type comes from the name: {', '.join(IMAGE_TYPES)}"
        )
    return text


def whole_number(lo: int, hi: int) -> Callable[[str], int]:
    """A whole number within [lo, hi] (a bus number, a priority)."""
    return _within(int, "a whole number", lo, hi, f"between {lo} and {hi}")


seconds = positive_float(7 * 24 * 3600.0)
"""A duration or a timeout: above 0, at most a week."""


# --- the common command-line flags ---


CONSOLE_NOTE = (
    "Without --connect, {listen} or a Zenoh file (--zenoh-config, ZENOH_CONFIG) it connects "
    "to tcp/127.0.0.1:7447, a slave on this machine; told to listen, it listens only."
)
"""The console commands' default, said in their help (``{listen}``: their listen flag)."""


def add_zenoh_arguments(
    parser: argparse.ArgumentParser, listen_flag: str = "--listen", note: str = ""
) -> None:
    """Add ``--mode --connect --listen --zenoh-config --multicast-scouting``.

    ``listen_flag``: the name of the listen flag (``--zenoh-listen`` where ``--listen``
    means something else, as for the Foxglove server's WebSocket).
    """
    group = parser.add_argument_group("zenoh", note or None)
    group.add_argument("--mode", choices=ZENOH_MODES, help="Zenoh mode (default: from config)")
    group.add_argument(
        "--connect",
        "-e",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.20:7447 (repeatable)",
    )
    group.add_argument(
        *((listen_flag, "-l") if listen_flag == "--listen" else (listen_flag,)),
        dest="listen",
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


CONSOLE_DEFAULT_CONNECT = f"tcp/{LOCAL_ENDPOINT}"
"""Where a console command (monitor, ctl, record) connects when told nothing: a local slave."""


def console_settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """A console command's settings: its flags over nothing.

    The console role's default (connect to a local slave, ``CONSOLE_DEFAULT_CONNECT``)
    is applied by :func:`build_config` only when none of ``--connect``, ``--listen`` and a
    Zenoh file says where to go: a monitor told to listen somewhere listens there only,
    and no slave that happens to run on the default port leaks in.

    Raises:
        ConfigError: an endpoint given on the command line is malformed.
    """
    return settings_from_args(args, ZenohSettings())


# --- the security flags ---


def add_security_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--certs --identity --insecure``."""
    group = parser.add_argument_group("security (docs/network.md)")
    group.add_argument(
        "--certs",
        metavar="DIR",
        help="turn the security profile on: mutual TLS with the certificates in DIR "
        "(made by 'flexbridge certs'); endpoints must then be tls/...",
    )
    group.add_argument(
        "--identity",
        metavar="NAME",
        help="the certificate to present, e.g. master.m1, operator.or1, monitor.nurse",
    )
    group.add_argument(
        "--insecure",
        action="store_true",
        default=None,
        help="allow a listener beyond loopback without TLS (an isolated bench network only)",
    )


S = TypeVar("S", bound=SecuritySettings)


def security_from_args(args: argparse.Namespace, base: S) -> S:
    """``base`` with ``--certs --identity --insecure`` applied over it."""
    changes: dict[str, Any] = {}
    if getattr(args, "certs", None):
        changes.update(enabled=True, certs_dir=args.certs)
    if getattr(args, "identity", None):
        changes["identity"] = args.identity
    if getattr(args, "insecure", None):
        changes["insecure"] = True
    return dataclasses.replace(base, **changes)


def console_profile(args: argparse.Namespace) -> Profile:
    """A console command's profile from its flags.

    Raises:
        ConfigError: ``--certs`` without ``--identity`` (a console has no role of its own
            to name its certificate after).
    """
    settings = security_from_args(args, SecuritySettings())
    if settings.enabled and not settings.identity:
        raise ConfigError(
            "--certs needs --identity NAME: the certificate to present (monitor.<name>, "
            "operator.<name> or master.<id>)"
        )
    return Profile(settings, settings.identity)


# --- the instrument ---


def add_instrument_arguments(parser: argparse.ArgumentParser, *, every: bool = False) -> None:
    """Add ``--instrument`` and ``--prefix``; ``every``: ``--all`` too, instead of one."""
    which: Any = parser.add_mutually_exclusive_group() if every else parser
    which.add_argument(
        "--instrument",
        default=DEFAULT_INSTRUMENT,
        help=f"instrument id (default {DEFAULT_INSTRUMENT})",
    )
    if every:
        which.add_argument("--all", action="store_true", help="every instrument under the prefix")
    parser.add_argument(
        "--prefix", default=DEFAULT_PREFIX, help=f"key prefix (default {DEFAULT_PREFIX})"
    )


# --- a console command's network ---


def add_console_arguments(parser: argparse.ArgumentParser, listen_flag: str = "--listen") -> None:
    """A console command's network flags: Zenoh's (its default said in the help) and security's."""
    add_zenoh_arguments(
        parser, listen_flag=listen_flag, note=CONSOLE_NOTE.format(listen=listen_flag)
    )
    add_security_arguments(parser)


def console_network(args: argparse.Namespace) -> tuple[ZenohSettings, Profile]:
    """A console command's Zenoh settings and security profile, from its flags.

    Raises:
        ConfigError: a malformed endpoint, or ``--certs`` without ``--identity``.
    """
    return console_settings_from_args(args), console_profile(args)
