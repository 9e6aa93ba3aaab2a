"""The ``flexbridge`` command: one console script, one subcommand per job.

Each subcommand is its module's entry point, imported by name when the command is called:
the dispatcher is the top layer and may import every other, but a command loads only its
own code. Importing them all at start-up took ``flexbridge master`` from 0.17 to 0.46 s
and ``flexbridge slave`` from 0.34 to 0.52 s here (numpy, cryptography, mcap for commands
that need none of them), and a monitor's install has no smbus2 for the slave's commands.
Every function takes the remaining arguments and its program name and returns the exit
status. A ``ConfigError`` or an ``IdentityInUseError`` that reaches the dispatcher ends in
one line and exit 2, a ``SessionError`` in one line and exit 1, a missing optional
dependency in the extra to install: a command need not repeat those handlers.
"""

from __future__ import annotations

import difflib
import os
import sys
from collections.abc import Callable, Sequence

from flexbridge.common import __version__
from flexbridge.common.errors import ConfigError, IdentityInUseError, SessionError

Command = Callable[[Sequence[str], str], int]
"""A subcommand: (its arguments, its program name) -> exit status."""


# --- each command, imported when it is called ---


def _kinematics(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import kinematics

    return kinematics.main(argv, prog)


def _config(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import config

    return config.main(argv, prog)


def _router(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import router

    return router.main(argv, prog)


def _netem(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import netem

    return netem.main(argv, prog)


def _certs(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import certs

    return certs.main(argv, prog)


def _doctor(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import doctor

    return doctor.main(argv, prog)


def _deploy(argv: Sequence[str], prog: str) -> int:
    from flexbridge.tools import deploy

    return deploy.main(argv, prog)


def _list(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import listing

    return listing.main(argv, prog)


def _slave(argv: Sequence[str], prog: str) -> int:
    from flexbridge.slave import cli as slave_cli

    return slave_cli.slave_main(argv, prog)


def _motoron(argv: Sequence[str], prog: str) -> int:
    from flexbridge.slave import cli as slave_cli

    return slave_cli.motoron_main(argv, prog)


def _sim(argv: Sequence[str], prog: str) -> int:
    from flexbridge.slave import cli as slave_cli

    return slave_cli.sim_main(argv, prog)


def _master(argv: Sequence[str], prog: str) -> int:
    from flexbridge.master import cli as master_cli

    return master_cli.master_main(argv, prog)


def _monitor(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import monitor

    return monitor.main(argv, prog)


def _ctl(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import ctl

    return ctl.main(argv, prog)


def _record(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import record

    return record.main(argv, prog)


def _foxglove(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import foxglove

    return foxglove.main(argv, prog)


def _ros2(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import ros2bridge

    return ros2bridge.main(argv, prog)


def _plot(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import plot

    return plot.main(argv, prog)


def _dataset(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import dataset

    return dataset.main(argv, prog)


def _replay(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import replay

    return replay.main(argv, prog)


def _demo(argv: Sequence[str], prog: str) -> int:
    from flexbridge.console import demo

    return demo.main(argv, prog)


def _drive(argv: Sequence[str], prog: str) -> int:
    from flexbridge.master import cli as master_cli

    return master_cli.drive_main(argv, prog)


def _spacemouse(argv: Sequence[str], prog: str) -> int:
    from flexbridge.master import cli as master_cli

    return master_cli.spacemouse_main(argv, prog)


SUBCOMMANDS: dict[str, tuple[Command, str]] = {
    "kinematics": (_kinematics, "the gripper model: evaluate, invert, tabulate, plot, validate"),
    "config": (_config, "show the effective master or slave config"),
    "router": (_router, "run an embedded Zenoh router"),
    "netem": (_netem, "a TCP proxy that adds delay, jitter, loss, a rate limit or a blackhole"),
    "certs": (_certs, "make the CA and certificates for mutual TLS"),
    "doctor": (_doctor, "check this machine for a role, with the fixes"),
    "deploy": (
        _deploy,
        "print the systemd units, the udev rule, a config or a zenohd file for this install",
    ),
    "list": (_list, "instruments, masters, monitors seen"),
    "slave": (_slave, "run the instrument (Motoron boards or the sim bench)"),
    "motoron": (_motoron, "scan the I2C bus for Motoron boards"),
    "sim": (_sim, "serve, inspect or inject faults into the sim bench"),
    "master": (_master, "read the SpaceMouse, command the slave"),
    "drive": (_drive, "command the slave from a program (a policy): JSON actions on stdin"),
    "monitor": (_monitor, "watch instruments live (never publishes)"),
    "ctl": (_ctl, "enable, disable, reset, estop, status"),
    "record": (_record, "record every topic as MCAP"),
    "foxglove": (_foxglove, "serve the instrument live to Foxglove (WebSocket)"),
    "ros2": (_ros2, "republish the state as ROS 2 messages for zenoh-bridge-ros2dds"),
    "plot": (_plot, "plot a recording"),
    "dataset": (_dataset, "turn a recording into a LeRobot dataset, to train a policy"),
    "replay": (_replay, "republish a recording's state topics"),
    "demo": (_demo, "the whole system on this machine, end to end"),
    "spacemouse": (_spacemouse, "list, decode, watch or record SpaceMouse reports"),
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
    "pyarrow": "dataset",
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
