"""``flexbridge record``: every topic, as MCAP that Foxglove opens as it is.

The command puts the rooms together, which is why it lives at the top: the console's
recorder (:mod:`flexbridge.console.record`: the JSON messages, durability, splitting,
sequence gaps), the bridges' plug-ins (:mod:`flexbridge.bridges.recording`: the
instrument's 3D model beside the JSON messages unless told ``--no-3d``, and the ``ros2``
profile) and, with ``--dataset``, the learning side's LeRobot dataset of the session
(:mod:`flexbridge.learning.dataset`) once the recording ends. ``--recover`` makes a
recording cut short by a crash whole (:mod:`flexbridge.console.recover`).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from flexbridge.bridges.model3d import add_rate_argument, fetch_geometry
from flexbridge.bridges.recording import PROFILES, ModelChannels, recorder
from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    seconds,
)
from flexbridge.common.errors import ConfigError
from flexbridge.common.keys import Keys
from flexbridge.common.session import open_session
from flexbridge.common.signals import stop_on_signals
from flexbridge.console.record import (
    Recorder,
    RecordError,
    check_recording,
    part_path,
    summary,
    wall_ns,
)
from flexbridge.console.recover import RecoverError, default_output, recover
from flexbridge.console.topics import ALIVE
from flexbridge.console.watch import Watch, presence_name
from flexbridge.learning.dataset import (
    DatasetError,
    add_dataset_arguments,
    describe,
    options,
    write_dataset,
)

PROGRESS_S = 10.0
"""How often a running recording says how much it holds (stderr)."""


def build_parser(prog: str) -> argparse.ArgumentParser:
    """The command line of ``flexbridge record``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="Record every topic as MCAP (Foxglove opens it)."
    )
    parser.add_argument(
        "out",
        nargs="?",
        help="the .mcap file to create (never overwritten); with --recover, where the "
        "recovered file goes (default: NAME.recovered.mcap beside it)",
    )
    parser.add_argument(
        "--recover",
        metavar="FILE",
        help="make a recording cut short by a crash whole: every message up to the crash "
        "into a complete MCAP file that every reader opens (the original is left as it is)",
    )
    parser.add_argument(
        "--duration", type=seconds, help="seconds to record (default: until SIGINT)"
    )
    parser.add_argument(
        "--split-minutes",
        type=seconds,
        metavar="M",
        help="close the file every M minutes and go on in OUT-001.mcap, OUT-002.mcap, ... "
        "(each file whole; MCAP's summary keeps about 4 MB an hour in memory until its file "
        "closes)",
    )
    add_instrument_arguments(parser, every=True)
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        default="json",
        help="json (default): every topic, for Foxglove; ros2: the state as ROS 2 messages "
        "(JointState, CRTK OperatingState) for ros2 bag and rosbags",
    )
    parser.add_argument(
        "--dataset",
        metavar="DIR",
        help="also make a LeRobot dataset of the session in DIR once the recording ends "
        "(flexbridge dataset; the --dataset-* options below are its options)",
    )
    parser.add_argument(
        "--no-3d",
        action="store_true",
        help="json profile: leave out the instrument's 3D model (3d/transforms, 3d/scene, "
        "3d/robot_description), which Foxglove's 3D panel draws",
    )
    add_rate_argument(parser)
    add_dataset_arguments(parser.add_argument_group("dataset (with --dataset)"), "dataset-")
    add_console_arguments(parser)
    return parser


def _refused(args: argparse.Namespace) -> str | None:
    """What is wrong with the command line for a recording, or None."""
    if args.out is None:
        return "the .mcap file to create is missing (or --recover FILE)"
    for flag, value in (("--duration", args.duration), ("--split-minutes", args.split_minutes)):
        if value is not None and value <= 0:
            return f"{flag} {value}: must be > 0"
    if args.dataset is not None:
        if args.profile != "json":
            return "--dataset needs --profile json (the dataset is made from the JSON messages)"
        if Path(args.dataset).exists():
            return f"--dataset {args.dataset}: exists already (a dataset is never overwritten)"
    return None


def _dataset(prog: str, rec: Recorder, args: argparse.Namespace) -> int:
    """Make the dataset of what was recorded (``--dataset``)."""
    try:
        path, episodes = write_dataset(
            rec.paths,
            args.dataset,
            instrument=None if args.all else args.instrument,
            **options(args, "dataset_"),
        )
    except (DatasetError, RecordError, FileExistsError) as e:
        return error(prog, f"the recording is whole, but no dataset was made: {e}", 1)
    print(describe(path, episodes))
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge record") -> int:  # noqa: PLR0911 - one exit per outcome
    """Entry point of ``flexbridge record``."""
    args = build_parser(prog).parse_args(argv)
    if args.recover is not None:
        return _recover(prog, Path(args.recover), args.out)
    refused = _refused(args)
    if refused:
        return error(prog, refused, 2)
    try:
        settings, profile = console_network(args)
        rec = recorder(
            args.out, profile=args.profile, model_rate_hz=None if args.no_3d else args.rate_3d
        )
    except (ConfigError, RecordError, ValueError) as e:
        return error(prog, e, 2)
    instrument = None if args.all else args.instrument
    try:
        with stop_on_signals() as stop, open_session(settings, "console", profile) as session:
            for derive in rec.derive:
                if isinstance(derive, ModelChannels):
                    derive.on_new_model = lambda prefix, inst, model: fetch_geometry(
                        session, Keys(inst, prefix), model, stop=stop
                    )
            watch = Watch(
                session,
                args.prefix,
                instrument,
                lambda i, t, now, m: rec.message(args.prefix, i, t, m, wall_ns(now)),
                presence=presence_name("record", profile.identity),
            )
            print(
                f"recording {args.prefix}/{instrument or '*'} to {args.out}",
                file=sys.stderr,
                flush=True,
            )
            _until_done(rec, args, stop, watch)
            watch.close()
            rec.dropped = watch.dropped
    finally:
        rec.finish()
        if not any(t != ALIVE for t in rec.counts):
            for path in rec.paths:  # an empty recording is no recording
                path.unlink(missing_ok=True)
    if not any(t != ALIVE for t in rec.counts):
        where = ", ".join(settings.connect or settings.listen) or "the default endpoint"
        print(
            f"{prog}: error: nothing recorded: no message from {args.prefix}/"
            f"{instrument or '*'} (is the slave running, reachable at {where}, and the "
            f"instrument id right?); {args.out} removed",
            file=sys.stderr,
        )
        return 1
    print(summary(rec))
    if rec.error:
        return error(prog, f"{rec.error}", 1)
    if args.dataset is not None:
        return _dataset(prog, rec, args)
    return 0


def _until_done(
    rec: Recorder, args: argparse.Namespace, stop: threading.Event, watch: Watch
) -> None:
    """Record until a signal, the duration or an error; split and say how much, on time."""
    deadline = time.monotonic() + args.duration if args.duration else float("inf")
    next_progress = time.monotonic() + PROGRESS_S
    split_s = args.split_minutes * 60.0 if args.split_minutes else None
    next_split = time.monotonic() + split_s if split_s else float("inf")
    while not stop.is_set() and time.monotonic() < deadline and not rec.error:
        stop.wait(min(0.2, max(0.0, deadline - time.monotonic())))
        if split_s is not None and time.monotonic() >= next_split:
            next_split += split_s
            rec.rotate(part_path(Path(args.out), len(rec.paths)))
            print(f"recording: now in {rec.path}", file=sys.stderr, flush=True)
        if time.monotonic() >= next_progress:
            next_progress += PROGRESS_S
            total = sum(rec.counts.values())
            lost = watch.dropped
            behind = f", {lost} dropped (the recorder fell behind)" if lost else ""
            print(f"recording: {total} messages so far{behind}", file=sys.stderr, flush=True)


def _recover(prog: str, src: Path, out: str | None) -> int:
    """``--recover``: the recording at ``src`` written whole; what was found, on stdout."""
    dst = Path(out) if out else default_output(src)
    try:
        check_recording(src)
        found = recover(src, dst)
    except (RecordError, RecoverError) as e:
        return error(prog, e, 2)
    span = (found.last_ns - found.first_ns) / 1e9 if found.messages else 0.0
    ending = (
        "it ended inside a record (a crash): the torn tail was dropped"
        if found.torn
        else "it ended whole"
    )
    print(
        f"recovered {found.messages} messages on {found.channels} channels ({span:.1f} s) "
        f"from {src} into {dst}; {ending}"
    )
    return 0
