"""``flexbridge config``: the effective configuration of a role, and its Zenoh configuration.

``show ROLE`` prints the TOML a role runs with; ``zenoh ROLE`` prints the Zenoh JSON5 it
would open its session with (what flexbridge decides: endpoints, scouting, limits, TLS,
the access rules), which ``zenohd -c`` or another process's ``--zenoh-config`` can use.

The role schemas live with their roles; they are named here as strings and imported only
when asked for, so that ``flexbridge.common`` imports neither master nor slave code.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from typing import Any

from flexbridge.common.args import (
    add_security_arguments,
    add_zenoh_arguments,
    error,
    security_from_args,
    settings_from_args,
)
from flexbridge.common.config import (
    InstrumentSettings,
    ZenohSettings,
    load,
    load_section,
    to_dict,
    to_toml,
)
from flexbridge.common.errors import ConfigError
from flexbridge.common.security import (
    Profile,
    SecuritySettings,
    SlaveSecuritySettings,
    profile_for,
)
from flexbridge.common.session import build_config, config_overlay
from flexbridge.master.config import MasterConfig
from flexbridge.slave.config import SlaveConfig

ZENOH_ROLES = ("slave", "master", "monitor", "router")

ROLES: dict[str, type[Any]] = {"master": MasterConfig, "slave": SlaveConfig}


def schema_of(role: str) -> type[Any]:
    """The configuration schema class of ``role``."""
    return ROLES[role]


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge config``."""
    parser = argparse.ArgumentParser(prog=prog, description="Inspect flexbridge configuration.")
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = sub.add_parser(
        "show",
        help="print the effective configuration (defaults with the file applied)",
        description="Print the effective configuration: the defaults with FILE applied, "
        "validated. The TOML output is itself a valid configuration file.",
    )
    show.add_argument("role", choices=sorted(ROLES), help="whose configuration")
    show.add_argument("--config", metavar="FILE", help="a TOML file to apply over the defaults")
    show.add_argument("--format", choices=("toml", "json"), default="toml", help="output format")
    zen = sub.add_parser(
        "zenoh",
        help="print the Zenoh configuration (JSON5) a role opens its session with",
        description="Print what flexbridge decides in the Zenoh configuration of ROLE, with "
        "the role's TOML and flags applied: a file for zenohd -c or --zenoh-config. The "
        "certificate files need not exist here (they are checked where the role runs).",
    )
    zen.add_argument("role", choices=ZENOH_ROLES, help="whose session")
    zen.add_argument("--config", metavar="FILE", help="the role's TOML (the router's: the slave's)")
    zen.add_argument("--id", help="the master id, the monitor's or the router's name")
    add_zenoh_arguments(zen)
    add_security_arguments(zen)
    return parser


def zenoh_profile(args: argparse.Namespace) -> tuple[ZenohSettings, str, Profile]:
    """The settings, session role and security profile ``args`` describe.

    Raises:
        ConfigError: the TOML or a flag cannot be used.
    """
    role = args.role
    if role in ("slave", "master"):
        cfg = load(schema_of(role), args.config)
        settings = settings_from_args(args, cfg.zenoh)
        sec = security_from_args(args, cfg.security)
        if role == "slave":
            keys = cfg.instrument.keys
            profile = profile_for(sec, "slave", cfg.instrument.id, keys, sec.roster)
        else:
            profile = profile_for(sec, "master", args.id or cfg.master.id)
    elif role == "router":
        instrument, slave_sec = InstrumentSettings(), SlaveSecuritySettings()
        if args.config:
            instrument = load_section(InstrumentSettings, args.config, "instrument")
            slave_sec = load_section(SlaveSecuritySettings, args.config, "security")
        settings = settings_from_args(args, ZenohSettings(mode="router"))
        sec = security_from_args(args, slave_sec)
        profile = profile_for(sec, "router", args.id or "router", instrument.keys, sec.roster)
    else:
        settings = settings_from_args(args, ZenohSettings())
        sec = security_from_args(args, SecuritySettings())
        profile = profile_for(sec, "monitor", args.id or "monitor")
        role = "console"
    return settings, role, dataclasses.replace(profile, check_files=False)


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge config") -> int:
    """Entry point of ``flexbridge config``."""
    args = build_parser(prog).parse_args(argv)
    if args.action == "zenoh":
        try:
            settings, role, profile = zenoh_profile(args)
            overlay = config_overlay(build_config(settings, role, profile))
        except (ConfigError, ValueError) as e:
            return error(prog, e, 2)
        print(json.dumps(overlay, indent=2))
        return 0
    try:
        config = load(schema_of(args.role), args.config)
    except ConfigError as e:
        return error(prog, e, 2)
    if args.format == "json":
        print(json.dumps(to_dict(config), indent=2))
    else:
        source = args.config or "built-in defaults"
        header = f"flexbridge {args.role} configuration, effective (from {source})"
        sys.stdout.write(to_toml(config, header))
    return 0
