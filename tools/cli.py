"""The ``flexbridge`` command: one console script, one subcommand per job.

Each subcommand is its module's entry point, named in one table (:data:`SUBCOMMANDS`,
``name -> "module:function"``) and imported when the command is called:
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
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from flexbridge.common import __version__
from flexbridge.common.errors import ConfigError, IdentityInUseError, SessionError

Command = Callable[[Sequence[str], str], int]
"""A subcommand: (its arguments, its program name) -> exit status."""


@dataclass(frozen=True, slots=True)
class EntryPoint:
    """A subcommand's function, named ``"module:function"`` and imported when it is called."""

    target: str

    def load(self) -> Command:
        """The function (importing its module now)."""
        module, _, name = self.target.partition(":")
        function: Command = getattr(importlib.import_module(module), name)
        return function

    def __call__(self, argv: Sequence[str], prog: str) -> int:
        """Run the subcommand."""
        return self.load()(argv, prog)


def _entry(target: str, help_: str) -> tuple[EntryPoint, str]:
    return EntryPoint(target), help_


SUBCOMMANDS: dict[str, tuple[EntryPoint, str]] = {
    "kinematics": _entry(
        "flexbridge.tools.kinematics:main",
        "the gripper model: evaluate, invert, tabulate, plot, validate",
    ),
    "config": _entry("flexbridge.tools.config:main", "show the effective master or slave config"),
    "router": _entry("flexbridge.tools.router:main", "run an embedded Zenoh router"),
    "netem": _entry(
        "flexbridge.tools.netem:main",
        "a TCP proxy that adds delay, jitter, loss, a rate limit or a blackhole",
    ),
    "certs": _entry("flexbridge.tools.certs:main", "make the CA and certificates for mutual TLS"),
    "doctor": _entry(
        "flexbridge.tools.doctor:main", "check this machine for a role, with the fixes"
    ),
    "deploy": _entry(
        "flexbridge.tools.deploy:main",
        "print the systemd units, the udev rule, a config or a zenohd file for this install",
    ),
    "list": _entry("flexbridge.console.listing:main", "instruments, masters, monitors seen"),
    "slave": _entry(
        "flexbridge.slave.cli:slave_main", "run the instrument (Motoron boards or the sim bench)"
    ),
    "motoron": _entry("flexbridge.slave.cli:motoron_main", "scan the I2C bus for Motoron boards"),
    "sim": _entry(
        "flexbridge.slave.cli:sim_main", "serve, inspect or inject faults into the sim bench"
    ),
    "master": _entry("flexbridge.master.cli:master_main", "read the SpaceMouse, command the slave"),
    "drive": _entry(
        "flexbridge.master.cli:drive_main",
        "command the slave from a program (a policy): JSON actions on stdin",
    ),
    "monitor": _entry(
        "flexbridge.console.monitor:main", "watch instruments live (never publishes)"
    ),
    "ctl": _entry("flexbridge.console.ctl:main", "enable, disable, reset, estop, status"),
    "record": _entry("flexbridge.tools.record:main", "record every topic as MCAP"),
    "foxglove": _entry(
        "flexbridge.bridges.foxglove:main", "serve the instrument live to Foxglove (WebSocket)"
    ),
    "ros2": _entry(
        "flexbridge.bridges.ros2bridge:main",
        "republish the state as ROS 2 messages for zenoh-bridge-ros2dds",
    ),
    "plot": _entry("flexbridge.console.plot:main", "plot a recording"),
    "dataset": _entry(
        "flexbridge.learning.dataset:main",
        "turn a recording into a LeRobot dataset, to train a policy",
    ),
    "replay": _entry("flexbridge.console.replay:main", "republish a recording's state topics"),
    "demo": _entry("flexbridge.demos.demo:main", "the whole system on this machine, end to end"),
    "spacemouse": _entry(
        "flexbridge.master.cli:spacemouse_main", "list, decode, watch or record SpaceMouse reports"
    ),
}
"""name -> (entry point, one-line help): the one table of subcommands."""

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
