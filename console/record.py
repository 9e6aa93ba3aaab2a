"""``flexbridge record``: every topic, as MCAP that Foxglove opens as it is.

Each topic (``servo_jv/<master>``, ``operating_state``, ``measured_js``,
``jaw/measured_js``, ``jaw/scissor``, ``setpoint_js``, ``diagnostics``,
``diagnostics/audit``) and the liveliness tokens (``alive``) of one instrument or of every
one, one MCAP channel per key expression, with JSON-encoded messages and a JSON schema
per message type. The log time is the receive time (wall clock, ns); the publish time is
the message's ``stamp_epoch`` (the sender's wall clock) where it has one. The file is
created 0600. The JSON profile also writes each instrument's 3D model
(:mod:`flexbridge.console.model3d`) unless told ``--no-3d``.

Durability: the chunk in progress is closed, written and flushed (and fsynced) at least
every second, so a crash or a pulled plug loses at most the last second and the rest of
the file reads back (:func:`read_messages` stops at a torn tail). The recorder refuses to
overwrite a file. A full disk stops it with a clear error; what was flushed stays
readable. At the end it prints per-topic counts and the sequence gaps it saw (the
``seq`` of ``servo_jv`` per master and of ``operating_state``).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.records import Channel
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from flexbridge.common.args import (
    add_console_arguments,
    add_instrument_arguments,
    console_network,
    error,
    seconds,
)
from flexbridge.common.errors import ConfigError, FlexbridgeError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import SCHEMA_VERSION, Message, OperatingState, ServoJv
from flexbridge.common.session import open_session
from flexbridge.common.signals import stop_on_signals
from flexbridge.console.model3d import (
    DEFAULT_RATE_HZ,
    SCHEMAS,
    Model3d,
    add_rate_argument,
    fetch_geometry,
)
from flexbridge.console.recover import RecoverError, default_output, recover
from flexbridge.console.ros2types import RosTopic, msgdef, ros_forms, ros_topics, typestore
from flexbridge.console.topics import ALIVE, TOPICS, as_json, json_schema, parse_channel
from flexbridge.console.watch import Watch, presence_name

FLUSH_S = 1.0
PROGRESS_S = 10.0
"""How often a running recording says how much it holds (stderr)."""
PROFILES = ("json", "ros2")
"""``json``: every topic, JSON with JSON schemas (profile-less MCAP, Foxglove opens it);
``ros2``: the state as CDR ROS 2 messages (ros2-profile MCAP, ros2 bag and rosbags read it)."""
CLOCKS = {
    "log_time": "the recorder's wall clock when the message arrived (ns since the Unix epoch)",
    "publish_time": (
        "the message's stamp_epoch: the sender's wall clock (ns since the Unix epoch); "
        "the receive time for a message without one (liveliness)"
    ),
    "sequence": "the message's seq (servo_jv per master, operating_state, audit); 0 without one",
}
"""What each MCAP time field holds; written into the file's metadata ``flexbridge.clocks``."""
ALIVE_SCHEMA = {
    "title": "Liveliness",
    "type": "object",
    "properties": {"key": {"type": "string"}, "alive": {"type": "boolean"}},
}


class RecordError(FlexbridgeError):
    """The recording cannot be written (exists already, disk full, ...)."""


@dataclass
class Gaps:
    """Sequence numbers seen per stream, and the gaps between them."""

    last: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)

    def see(self, stream: str, seq: int) -> None:
        """One seq of one stream (a restart, seq going back, starts over)."""
        last = self.last.get(stream)
        if last is not None and seq > last + 1:
            self.missing[stream] = self.missing.get(stream, 0) + seq - last - 1
        self.last[stream] = seq


class Recorder:
    """Writes messages into an MCAP file, flushing at least every second."""

    def __init__(
        self,
        path: str | Path,
        *,
        stream: IO[bytes] | None = None,
        profile: str = "json",
        model_rate_hz: float | None = DEFAULT_RATE_HZ,
    ) -> None:
        """Create ``path`` (never overwriting) and start the file.

        ``stream`` writes somewhere else than a new file at ``path`` (the file seam, for
        tests of a full disk); ``path`` then only names it in messages. ``profile``: one
        of ``PROFILES``. ``model_rate_hz``: the json profile also writes the instrument's
        3D model (:mod:`flexbridge.console.model3d`) at this rate at most; None: not.

        Raises:
            RecordError: the file exists or cannot be created.
        """
        if profile not in PROFILES:
            raise RecordError(f"--profile {profile}: must be one of {', '.join(PROFILES)}")
        self.profile = profile
        self.skipped = 0
        """Messages the profile has no form for (ros2: commands, diagnostics, liveliness)."""
        self.dropped = 0
        """Messages that arrived but were dropped before the file (:attr:`Watch.dropped`)."""
        self._ros_topics: dict[tuple[str, str], dict[str, RosTopic]] = {}
        if model_rate_hz is not None and not 0 < model_rate_hz <= 1000:
            raise RecordError(f"--3d-rate {model_rate_hz:g}: must be above 0 and at most 1000")
        self.model_rate_hz = model_rate_hz if profile == "json" else None
        self.models: dict[tuple[str, str], Model3d] = {}
        self.on_new_model: Callable[[str, str, Model3d], object] | None = None
        """Called with (prefix, instrument, model) for each instrument's new model (the
        recorder's command asks the slave for its geometry there)."""
        """ros2: each instrument's topic names, worked out on its first message."""
        self.path = Path(path)
        self.paths: list[Path] = []
        """Every file written, in order (more than one when :meth:`rotate` split it)."""
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.gaps = Gaps()
        self.error: str = ""
        self._last_flush = time.monotonic()
        self._closed = False
        self._start(self.path, stream)
        self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._stop = threading.Event()
        self._flusher.start()

    def _start(self, path: Path, stream: IO[bytes] | None = None) -> None:
        """Create ``path`` (never overwriting) and start an MCAP file in it."""
        if stream is None:
            try:
                # 0600: a recording holds who commanded what, and the slave's configuration
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                stream = os.fdopen(fd, "wb")
            except FileExistsError:
                raise RecordError(
                    f"{path}: exists already; the recorder never overwrites"
                ) from None
            except OSError as e:
                raise RecordError(f"{path}: cannot create: {e.strerror}") from None
        self._stream = stream
        self.path = path
        self.paths.append(path)
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        profile = self.profile
        self._guard(
            lambda: self._writer.start(
                profile="ros2" if profile == "ros2" else "", library="flexbridge"
            )
        )
        meta = {**CLOCKS, "wire_version": str(SCHEMA_VERSION), "profile": profile}
        self._guard(lambda: self._writer.add_metadata("flexbridge.clocks", meta))

    def rotate(self, path: str | Path) -> None:
        """Close the file in progress (whole, with its summary) and go on in a new one.

        MCAP's summary keeps an index entry per chunk (one a second) until the file is
        closed: splitting a long recording bounds that memory.

        Raises:
            RecordError: ``path`` exists or cannot be created (the old file is closed).
        """
        with self._lock:
            if self._closed or self.error:
                return
            self._guard(self._writer.finish)
            with contextlib.suppress(OSError):
                self._stream.close()
            try:
                self._start(Path(path))
            except RecordError as e:
                self.error = f"{e}; the recording stopped there, every file before it is whole"
                self._closed = True

    def _guard(self, action: Any) -> bool:
        """Run a write; a full disk or an I/O error stops the recording with a clear error."""
        if self.error:
            return False
        try:
            action()
        except OSError as e:
            why = "the disk is full" if e.errno == errno.ENOSPC else (e.strerror or str(e))
            self.error = (
                f"{self.path}: recording stopped: {why}; what was flushed before stays readable"
            )
            return False
        return True

    def _channel(self, key: str, schema_name: str, schema: bytes) -> int:
        found = self._channels.get(key)
        if found is None:
            ros2 = self.profile == "ros2"
            sid = self._schemas.get(schema_name)
            if sid is None:
                encoding = "ros2msg" if ros2 else "jsonschema"
                sid = self._writer.register_schema(schema_name, encoding, schema)
                self._schemas[schema_name] = sid
            # topics as Foxglove and ROS name them: the key with a leading slash
            topic = key if key.startswith("/") else "/" + key
            found = self._writer.register_channel(topic, "cdr" if ros2 else "json", sid)
            self._channels[key] = found
        return found

    def write(
        self,
        key: str,
        topic: str,
        payload: bytes,
        *,
        schema_name: str,
        schema: bytes,
        stamp: float | None,
        sequence: int = 0,
        received_ns: int | None = None,
    ) -> None:
        """One message on channel ``key``, already encoded for the profile.

        ``received_ns``: when it arrived (wall clock, ns); now by default.
        """
        with self._lock:
            if self._closed or self.error:
                return
            now_ns = time.time_ns() if received_ns is None else received_ns
            pub_ns = round(stamp * 1e9) if stamp else now_ns

            def put() -> None:
                channel = self._channel(key, schema_name, schema)
                self._writer.add_message(channel, now_ns, payload, pub_ns, sequence % 2**32)

            if self._guard(put):
                self.counts[topic] = self.counts.get(topic, 0) + 1

    def message(
        self, prefix: str, instrument: str, topic: str, msg: Any, received_ns: int | None = None
    ) -> None:
        """A message from a :class:`Watch` callback.

        ``received_ns``: its arrival (wall clock, ns), the log time (now by default).
        """
        key = f"{prefix}/{instrument}/{topic}"
        if isinstance(msg, ServoJv):
            key = f"{key}/{msg.master}"
            self.gaps.see(key, msg.seq)
        elif isinstance(msg, OperatingState):
            self.gaps.see(key, msg.seq)
        if self.profile == "ros2":
            self._ros2(prefix, instrument, topic, msg, received_ns)
            return
        if topic == ALIVE:
            self.write(
                f"{prefix}/{instrument}/alive",
                ALIVE,
                json.dumps(dict(msg)).encode(),
                schema_name="Liveliness",
                schema=_schema_bytes("Liveliness", ALIVE_SCHEMA),
                stamp=None,
                received_ns=received_ns,
            )
            return
        assert isinstance(msg, Message)
        cls = type(msg)
        self.write(
            key,
            topic,
            json.dumps(as_json(msg)).encode(),
            schema_name=cls.__name__,
            schema=_schema_bytes(cls.__name__, json_schema(cls)),
            stamp=getattr(msg, "stamp_epoch", None),
            sequence=getattr(msg, "seq", None) or 0,
            received_ns=received_ns,
        )
        if self.model_rate_hz is not None:
            self._model3d(prefix, instrument, msg, received_ns)

    def _model3d(self, prefix: str, instrument: str, msg: Message, received_ns: int | None) -> None:
        """The 3D model's messages that ``msg`` makes due, beside it in the file."""
        model = self.models.get((prefix, instrument))
        if model is None:
            assert self.model_rate_hz is not None
            model = self.models[(prefix, instrument)] = Model3d(
                instrument, rate_hz=self.model_rate_hz
            )
            if self.on_new_model is not None:
                self.on_new_model(prefix, instrument, model)
        for topic, data, epoch in model.see(msg):
            name, schema = SCHEMAS[topic]
            self.write(
                f"{prefix}/{instrument}/{topic}",
                topic,
                json.dumps(data).encode(),
                schema_name=name,
                schema=_schema_bytes(name, schema),
                stamp=epoch,
                received_ns=received_ns,
            )

    def _ros2(
        self, prefix: str, instrument: str, topic: str, msg: Any, received_ns: int | None
    ) -> None:
        """The state as CDR on the ROS 2 topic names; what has no ROS form is skipped."""
        forms = ros_forms(msg, topic, instrument) if isinstance(msg, Message) else []
        if not forms:
            self.skipped += 1
            return
        topics = self._ros_topics.get((prefix, instrument))
        if topics is None:  # once per instrument, not per message
            topics = self._ros_topics[(prefix, instrument)] = ros_topics(Keys(instrument, prefix))
        for suffix, ros_type, cdr in forms:
            self.write(
                topics[suffix].topic,
                topic,
                cdr,
                schema_name=ros_type,
                schema=msgdef(ros_type).encode(),
                stamp=msg.stamp_epoch,
                sequence=getattr(msg, "seq", None) or 0,
                received_ns=received_ns,
            )

    def flush(self) -> None:
        """Close the chunk in progress, write it and fsync."""
        with self._lock:
            if self._closed:
                return
            self._guard(self._writer.flush)
            self._guard(lambda: os.fsync(self._stream.fileno()))
            self._last_flush = time.monotonic()

    def _flush_loop(self) -> None:
        while not self._stop.wait(FLUSH_S / 2):
            if time.monotonic() - self._last_flush >= FLUSH_S / 2:
                self.flush()

    def finish(self) -> None:
        """Write the summary and close the file."""
        self._stop.set()
        self._flusher.join(timeout=2)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._guard(self._writer.finish)
            with contextlib.suppress(OSError):
                self._stream.close()


@dataclass(frozen=True, slots=True)
class Recorded:
    """One message read back."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: dict[str, Any]


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_recording(path: str | Path) -> None:
    """Refuse what is not an MCAP file, before reading it.

    Raises:
        RecordError: no such file, a directory, an empty file, or not MCAP.
    """
    p = Path(path)
    if p.is_dir():
        raise RecordError(f"{p}: is a directory, not a recording")
    try:
        with p.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except FileNotFoundError:
        raise RecordError(f"{p}: no such file") from None
    except OSError as e:
        raise RecordError(f"{p}: cannot read: {e.strerror}") from None
    if not head:
        raise RecordError(f"{p}: empty file, not a recording")
    if head != MCAP_MAGIC:
        raise RecordError(f"{p}: not an MCAP file (a recording from flexbridge record)")


def read_messages(path: str | Path) -> Iterator[Recorded]:
    """Every message in a recording, in file order; a torn tail (a crash) ends it quietly.

    Raises:
        RecordError: the file is missing, a directory, empty or not MCAP (checked first).
    """
    check_recording(path)
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic.lstrip("/")  # the key expression
                elif isinstance(record, McapMessage):
                    yield Recorded(
                        channels.get(record.channel_id, "?"),
                        record.log_time,
                        record.publish_time,
                        json.loads(record.data),
                    )
        except Exception:
            return


def of_instrument(
    records: Iterable[Recorded], instrument: str | None = None
) -> Iterator[tuple[str, str, Recorded]]:
    """(instrument, topic, message) of one instrument's messages (the first seen if None)."""
    for rec in records:
        where = parse_channel(rec.topic)
        if where is None:
            continue
        inst, topic = where
        if instrument is None:
            instrument = inst
        if inst == instrument:
            yield inst, topic, rec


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
    from flexbridge.console.dataset import add_dataset_arguments  # noqa: PLC0415 - a cycle

    add_dataset_arguments(parser.add_argument_group("dataset (with --dataset)"), "dataset-")
    add_console_arguments(parser)
    return parser


_SCHEMA_CACHE: dict[str, bytes] = {}


def _schema_bytes(name: str, schema: dict[str, Any]) -> bytes:
    found = _SCHEMA_CACHE.get(name)
    if found is None:
        found = _SCHEMA_CACHE[name] = json.dumps(schema).encode()
    return found


def part_path(out: Path, n: int) -> Path:
    """The ``n``-th file of a split recording: ``OUT.mcap``, then ``OUT-001.mcap``, ..."""
    if n == 0:
        return out
    stem = out.name[: -len(".mcap")] if out.name.endswith(".mcap") else out.name
    return out.with_name(f"{stem}-{n:03d}.mcap")


def summary(rec: Recorder) -> str:
    """Per-topic counts and gaps, for the end of a recording."""
    files = ", ".join(str(p) for p in rec.paths)
    lines = [f"wrote {files} (profile {rec.profile})"]
    for topic in [*TOPICS, ALIVE, *SCHEMAS]:
        if topic in rec.counts:
            lines.append(f"  {topic:<18} {rec.counts[topic]:>8}")
    if rec.skipped:
        lines.append(f"  {'(no ROS 2 form)':<18} {rec.skipped:>8}")
    if rec.dropped:
        lines.append(f"  {'(dropped: behind)':<18} {rec.dropped:>8}")
    gaps = {k: n for k, n in rec.gaps.missing.items() if n}
    lines.append(
        "  sequence gaps: " + (", ".join(f"{k} {n}" for k, n in sorted(gaps.items())) or "none")
    )
    return "\n".join(lines)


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
    from flexbridge.console.dataset import (  # noqa: PLC0415 - it imports this module
        DatasetError,
        describe,
        options,
        write_dataset,
    )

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
        if args.profile == "ros2":
            typestore()  # before the file exists: the extra it needs is there
        rec = Recorder(
            args.out, profile=args.profile, model_rate_hz=None if args.no_3d else args.rate_3d
        )
    except (ConfigError, RecordError, ValueError) as e:
        return error(prog, e, 2)
    instrument = None if args.all else args.instrument
    try:
        with stop_on_signals() as stop, open_session(settings, "console", profile) as session:
            rec.on_new_model = lambda prefix, inst, model: fetch_geometry(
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


def wall_ns(monotonic_s: float) -> int:
    """The wall clock (ns since the epoch) at an instant of ``time.monotonic()``."""
    return time.time_ns() - round((time.monotonic() - monotonic_s) * 1e9)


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
