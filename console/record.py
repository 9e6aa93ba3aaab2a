"""The recorder: every topic, as MCAP that Foxglove opens as it is, and reading it back.

Each topic (``servo_jv/<master>``, ``operating_state``, ``measured_js``,
``jaw/measured_js``, ``jaw/scissor``, ``setpoint_js``, ``diagnostics``,
``diagnostics/audit``) and the liveliness tokens (``alive``) of one instrument or of every
one, one MCAP channel per key expression, with JSON-encoded messages and a JSON schema
per message type. The log time is the receive time (wall clock, ns); the publish time is
the message's ``stamp_epoch`` (the sender's wall clock) where it has one. The file is
created 0600.

The recorder knows only its own JSON form; it takes the rest as plug-ins, never importing
them: a :class:`Form` writes each message in another profile's encoding instead (the
``ros2`` profile's CDR, :mod:`flexbridge.bridges.recording`), and each :class:`Derive`
adds channels derived from the messages beside them (the instrument's 3D model). The
``flexbridge record`` command (:mod:`flexbridge.tools.record`) puts them together.

Durability: the chunk in progress is closed, written and flushed (and fsynced) at least
every second, so a crash or a pulled plug loses at most the last second and the rest of
the file reads back (:func:`read_messages` stops at a torn tail). The recorder refuses to
overwrite a file. A full disk stops it with a clear error; what was flushed stays
readable. At the end it prints per-topic counts and the sequence gaps it saw (the
``seq`` of ``servo_jv`` per master and of ``operating_state``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.records import Channel
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from flexbridge.common.errors import FlexbridgeError
from flexbridge.common.messages import SCHEMA_VERSION, Message, OperatingState, ServoJv
from flexbridge.console.topics import ALIVE, TOPICS, as_json, json_schema, parse_channel

FLUSH_S = 1.0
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


@dataclass(frozen=True, slots=True)
class Entry:
    """One message for the file, encoded already.

    Attributes:
        key: its channel: a key expression (Foxglove's topic is it with a leading slash)
            or a ROS topic name.
        topic: what the summary counts it as.
        payload: the encoded message.
        schema_name: its schema's name.
        schema: its schema (a JSON schema, a ROS message definition).
        stamp: the publish time (wall clock, s); None: the receive time.
        sequence: its seq, 0 without one.
    """

    key: str
    topic: str
    payload: bytes
    schema_name: str
    schema: bytes
    stamp: float | None
    sequence: int = 0


class Form(Protocol):
    """A profile other than JSON: how each message is written instead (a plug-in)."""

    profile: str
    """Its name (``--profile``), and the file's MCAP profile."""
    message_encoding: str
    """MCAP's message encoding of its channels (``cdr``)."""
    schema_encoding: str
    """MCAP's schema encoding (``ros2msg``)."""

    def entries(self, prefix: str, instrument: str, topic: str, msg: Any) -> list[Entry]:
        """The message in this form; none when it has no form here (counted as skipped)."""
        ...


class Derive(Protocol):
    """Channels derived from the messages, written beside them (a plug-in of the JSON form)."""

    def derive(self, prefix: str, instrument: str, msg: Message) -> list[Entry]:
        """The derived messages that ``msg`` makes due (often none)."""
        ...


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
        form: Form | None = None,
        derive: Sequence[Derive] = (),
    ) -> None:
        """Create ``path`` (never overwriting) and start the file.

        ``stream`` writes somewhere else than a new file at ``path`` (the file seam, for
        tests of a full disk); ``path`` then only names it in messages. ``form``: the
        profile, JSON when None; ``derive``: the JSON form's derived channels.

        Raises:
            RecordError: the file exists or cannot be created.
        """
        self.form = form
        self.profile = form.profile if form is not None else "json"
        self.derive = tuple(derive) if form is None else ()
        self.skipped = 0
        """Messages the form has none for (ros2: commands, diagnostics, liveliness)."""
        self.dropped = 0
        """Messages that arrived but were dropped before the file (:attr:`Watch.dropped`)."""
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
        mcap_profile = profile if self.form is not None else ""
        self._guard(lambda: self._writer.start(profile=mcap_profile, library="flexbridge"))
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
            form = self.form
            sid = self._schemas.get(schema_name)
            if sid is None:
                encoding = form.schema_encoding if form is not None else "jsonschema"
                sid = self._writer.register_schema(schema_name, encoding, schema)
                self._schemas[schema_name] = sid
            # topics as Foxglove and ROS name them: the key with a leading slash
            topic = key if key.startswith("/") else "/" + key
            message_encoding = form.message_encoding if form is not None else "json"
            found = self._writer.register_channel(topic, message_encoding, sid)
            self._channels[key] = found
        return found

    def write(self, entry: Entry, received_ns: int | None = None) -> None:
        """One message, already encoded for the profile.

        ``received_ns``: when it arrived (wall clock, ns); now by default.
        """
        with self._lock:
            if self._closed or self.error:
                return
            now_ns = time.time_ns() if received_ns is None else received_ns
            pub_ns = round(entry.stamp * 1e9) if entry.stamp else now_ns

            def put() -> None:
                channel = self._channel(entry.key, entry.schema_name, entry.schema)
                self._writer.add_message(
                    channel, now_ns, entry.payload, pub_ns, entry.sequence % 2**32
                )

            if self._guard(put):
                self.counts[entry.topic] = self.counts.get(entry.topic, 0) + 1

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
        if self.form is not None:
            entries = self.form.entries(prefix, instrument, topic, msg)
            if not entries:
                self.skipped += 1
            for entry in entries:
                self.write(entry, received_ns)
            return
        if topic == ALIVE:
            alive = json.dumps(dict(msg)).encode()
            schema = schema_bytes("Liveliness", ALIVE_SCHEMA)
            self.write(
                Entry(f"{prefix}/{instrument}/alive", ALIVE, alive, "Liveliness", schema, None),
                received_ns,
            )
            return
        assert isinstance(msg, Message)
        name = type(msg).__name__
        entry = Entry(
            key,
            topic,
            json.dumps(as_json(msg)).encode(),
            name,
            schema_bytes(name, json_schema(type(msg))),
            getattr(msg, "stamp_epoch", None),
            getattr(msg, "seq", None) or 0,
        )
        self.write(entry, received_ns)
        for derive in self.derive:
            for derived in derive.derive(prefix, instrument, msg):
                self.write(derived, received_ns)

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


_SCHEMA_CACHE: dict[str, bytes] = {}


def schema_bytes(name: str, schema: dict[str, Any]) -> bytes:
    """A JSON schema's bytes, encoded once per name."""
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
    known = [*TOPICS, ALIVE]
    for topic in [*known, *sorted(t for t in rec.counts if t not in known)]:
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


def wall_ns(monotonic_s: float) -> int:
    """The wall clock (ns since the epoch) at an instant of ``time.monotonic()``."""
    return time.time_ns() - round((time.monotonic() - monotonic_s) * 1e9)
