"""``flexbridge config``: show the effective configuration of a role.

The role schemas live with their roles; they are named here as strings and imported only
when asked for, so that ``flexbridge.common`` imports neither master nor slave code.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from flexbridge.common.cli import resolve_object
from flexbridge.common.config import load, to_dict, to_toml
from flexbridge.common.errors import ConfigError

ROLES: dict[str, str] = {
    "master": "flexbridge.master.config:MasterConfig",
    "slave": "flexbridge.slave.config:SlaveConfig",
}


def schema_of(role: str) -> type[Any]:
    """The configuration schema class of ``role``."""
    schema: type[Any] = resolve_object(ROLES[role])
    return schema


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
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge config") -> int:
    """Entry point of ``flexbridge config``."""
    args = build_parser(prog).parse_args(argv)
    try:
        config = load(schema_of(args.role), args.config)
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    if args.format == "json":
        print(json.dumps(to_dict(config), indent=2))
    else:
        source = args.config or "built-in defaults"
        header = f"flexbridge {args.role} configuration, effective (from {source})"
        sys.stdout.write(to_toml(config, header))
    return 0
