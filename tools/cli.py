"""The ``flexbridge`` command: one console script, one subcommand per job.

Each subcommand is its module's entry point, imported by name: the dispatcher is the top
layer and may import every other. The slave's commands are imported when they are called,
because they need the ``slave`` extra (smbus2) that a monitor's or a master's install
lacks. Every function takes the remaining arguments and its program name and returns the
exit status. A ``ConfigError`` or an ``IdentityInUseError`` that reaches the dispatcher
ends in one line and exit 2, a ``SessionError`` in one line and exit 1, a missing
optional dependency in the extra to install: a command need not repeat those handlers.
"""

from __future__ import annotations

import difflib
import os
import sys
from collections.abc import Callable, Sequence

from flexbridge.common import __version__
from flexbridge.common.errors import ConfigError, IdentityInUseError, SessionError
from flexbridge.console import (
    ctl,
    demo,
    foxglove,
    listing,
    monitor,
    plot,
    record,
    replay,
    ros2bridge,
)
from flexbridge.master.cli import master_main, spacemouse_main
from flexbridge.tools import certs, config, deploy, doctor, kinematics, netem, router

Command = Callable[[Sequence[str], str], int]
"""A subcommand: (its arguments, its program name) -> exit status."""


def slave_main(argv: Sequence[str], prog: str) -> int:
    """``flexbridge slave`` (needs the slave extra: imported when called)."""
    from flexbridge.slave import cli  # noqa: PLC0415 - smbus2 is the slave extra's

    return cli.slave_main(argv, prog)


def motoron_main(argv: Sequence[str], prog: str) -> int:
    """``flexbridge motoron`` (needs the slave extra: imported when called)."""
    from flexbridge.slave import cli  # noqa: PLC0415 - smbus2 is the slave extra's

    return cli.motoron_main(argv, prog)


def sim_main(argv: Sequence[str], prog: str) -> int:
    """``flexbridge sim`` (needs the slave extra: imported when called)."""
    from flexbridge.slave import cli  # noqa: PLC0415 - smbus2 is the slave extra's

    return cli.sim_main(argv, prog)


SUBCOMMANDS: dict[str, tuple[Command, str]] = {
    "kinematics": (
        kinematics.main,
        "the gripper model: evaluate, invert, tabulate, plot, validate",
    ),
    "config": (config.main, "show the effective master or slave config"),
    "router": (router.main, "run an embedded Zenoh router"),
    "netem": (
        netem.main,
        "a TCP proxy that adds delay, jitter, loss, a rate limit or a blackhole",
    ),
    "certs": (certs.main, "make the CA and certificates for mutual TLS"),
    "doctor": (doctor.main, "check this machine for a role, with the fixes"),
    "deploy": (
        deploy.main,
        "print the systemd units, the udev rule, a config or a zenohd file for this install",
    ),
    "list": (listing.main, "instruments, masters, monitors seen"),
    "slave": (slave_main, "run the instrument (Motoron boards or the sim bench)"),
    "motoron": (motoron_main, "scan the I2C bus for Motoron boards"),
    "sim": (sim_main, "serve, inspect or inject faults into the sim bench"),
    "master": (master_main, "read the SpaceMouse, command the slave"),
    "monitor": (monitor.main, "watch instruments live (never publishes)"),
    "ctl": (ctl.main, "enable, disable, reset, estop, status"),
    "record": (record.main, "record every topic as MCAP"),
    "foxglove": (foxglove.main, "serve the instrument live to Foxglove (WebSocket)"),
    "ros2": (ros2bridge.main, "republish the state as ROS 2 messages for zenoh-bridge-ros2dds"),
    "plot": (plot.main, "plot a recording"),
    "replay": (replay.main, "republish a recording's state topics"),
    "demo": (demo.main, "the whole system on this machine, end to end"),
    "spacemouse": (spacemouse_main, "list, decode, watch or record SpaceMouse reports"),
}
"""name -> (entry point, one-line help)."""

EXIT_USAGE = 2

EXTRAS = {
    "smbus2": "slave",
    "gpiod": "pi",
    "hid": "master",
    "hidraw": "master",
    "foxglove": "bridges",
    "rosbags": "bridges",
    "mcap_ros2": "bridges",
    "matplotlib": "plot",
}
"""An optional dependency's module -> the extra that installs it."""


def usage() -> str:
    """The top-level help text."""
    width = max(map(len, SUBCOMMANDS))
    lines = [
        "usage: flexbridge [--version] <command> [<args>]",
        "",
        "Teleoperation of a 4-DOF flexible laparoscopic instrument over Zenoh.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in SUBCOMMANDS.items()]
    lines += ["", "Run 'flexbridge <command> --help' for a command's options."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:  # noqa: PLR0911 - one exit per outcome
    """Dispatch to a subcommand."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else EXIT_USAGE
    if args[0] == "--version":
        print(f"flexbridge {__version__}")
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        close = difflib.get_close_matches(name, SUBCOMMANDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(f"flexbridge: unknown command {name!r}{hint}\n\n{usage()}", file=sys.stderr)
        return EXIT_USAGE
    try:
        return SUBCOMMANDS[name][0](rest, f"flexbridge {name}")
    except (ConfigError, IdentityInUseError) as e:  # a value, a file or an id that cannot be used
        print(f"flexbridge {name}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except SessionError as e:  # the network would not have it: the machine's failure
        print(f"flexbridge {name}: error: {e}", file=sys.stderr)
        return 1
    except ModuleNotFoundError as e:
        extra = EXTRAS.get((e.name or "").split(".")[0])
        if extra is None:
            raise
        print(
            f"flexbridge {name}: error: needs {e.name}, which this install lacks: "
            f"pip install 'flexbridge[{extra}]'",
            file=sys.stderr,
        )
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (| head): stop quietly, as Unix tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
