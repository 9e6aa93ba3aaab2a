"""``flexbridge record --recover``: a recording cut short, made whole for every MCAP reader.

The same copy, with messages derived on the way, is how ``flexbridge foxglove --from``
adds the 3D model to a recording made without it.

A recorder killed mid-recording (SIGKILL, a crash, a pulled plug) leaves its flushed
chunks on disk but no summary or footer: a streaming reader (flexbridge's, mcap's
``StreamReader``) reads every flushed message, but mcap's seeking reader, its
``NonSeekingReader.iter_messages`` and the tools built on them find nothing. Recovery
reads the file as a stream up to its torn tail and writes every schema, channel,
metadata record and message into a new, complete MCAP file (summary, indexes, footer),
ids and times unchanged. The original is never touched.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.records import Channel, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from flexbridge.common.errors import FlexbridgeError


class RecoverError(FlexbridgeError):
    """The recording cannot be recovered (not MCAP, or the output cannot be written)."""


@dataclass(frozen=True, slots=True)
class Recovered:
    """What a recovery found and wrote.

    Attributes:
        messages: messages written.
        channels: channels written.
        first_ns: the earliest log time (0 without messages).
        last_ns: the latest log time.
        torn: the input ended inside a record (a crash): what followed the last whole
            record was dropped.
    """

    messages: int
    channels: int
    first_ns: int
    last_ns: int
    torn: bool


def default_output(path: Path) -> Path:
    """``NAME.mcap`` -> ``NAME.recovered.mcap``."""
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + ".recovered.mcap")


@dataclass(frozen=True, slots=True)
class Derived:
    """A message made from one read (see :func:`recover`'s ``derive``).

    Attributes:
        topic: its channel's topic.
        schema_name: its schema's name.
        schema: its JSON schema, encoded.
        data: the JSON message.
        publish_time: its publish time (ns); the log time is the one it was made from.
    """

    topic: str
    schema_name: str
    schema: bytes
    data: bytes
    publish_time: int


Derive = Callable[[str, McapMessage], list[Derived]]
"""Messages to add after one read: (its channel's topic, the message) -> new messages."""


def recover(src: str | Path, dst: str | Path, derive: Derive | None = None) -> Recovered:
    """Write every whole record of ``src`` into a complete MCAP file at ``dst`` (0600).

    ``derive`` adds messages of its own after each one read (on JSON channels of its
    own, at the same log time): ``flexbridge foxglove --from`` adds the 3D model so.

    Raises:
        RecoverError: ``dst`` exists or cannot be created, or ``src`` holds no MCAP header.
    """
    dst = Path(dst)
    try:
        fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise RecoverError(f"{dst}: exists already; a recording is never overwritten") from None
    except OSError as e:
        raise RecoverError(f"{dst}: cannot create: {e.strerror}") from None
    try:
        with open(src, "rb") as f, os.fdopen(fd, "wb") as out:
            found = _copy(StreamReader(f, skip_magic=False, emit_chunks=False), out, derive)
            out.flush()
            os.fsync(out.fileno())
    except BaseException:
        dst.unlink(missing_ok=True)
        raise
    return found


def _copy(reader: StreamReader, out: IO[bytes], derive: Derive | None) -> Recovered:
    writer: Writer | None = None
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    topics: dict[int, str] = {}
    made: dict[str, int] = {}  # derived topic -> its channel
    messages, first, last, torn = 0, 0, 0, False
    records = iter(reader.records)
    while True:
        try:
            record = next(records)
        except StopIteration:
            break
        except Exception:  # the torn tail of a crash: everything before it is whole
            torn = True
            break
        if isinstance(record, Header):
            writer = Writer(out, compression=CompressionType.ZSTD)
            writer.start(profile=record.profile, library=record.library)
            continue
        if writer is None:
            raise RecoverError("no MCAP header: not a recording")
        if isinstance(record, Schema):
            schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            channels[record.id] = writer.register_channel(
                record.topic,
                record.message_encoding,
                schemas.get(record.schema_id, 0),
                record.metadata,
            )
            topics[record.id] = record.topic
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, record.metadata)
        elif isinstance(record, McapMessage) and record.channel_id in channels:
            writer.add_message(
                channels[record.channel_id],
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
            messages += 1
            first = record.log_time if messages == 1 else min(first, record.log_time)
            last = max(last, record.log_time)
            for extra in derive(topics[record.channel_id], record) if derive else []:
                channel = made.get(extra.topic)
                if channel is None:
                    sid = writer.register_schema(extra.schema_name, "jsonschema", extra.schema)
                    channel = made[extra.topic] = writer.register_channel(extra.topic, "json", sid)
                writer.add_message(channel, record.log_time, extra.data, extra.publish_time, 0)
                messages += 1
    if writer is None:
        raise RecoverError("no MCAP header: not a recording")
    writer.finish()  # type: ignore[no-untyped-call]
    return Recovered(messages, len(channels) + len(made), first, last, torn)
