"""The topics the console watches, records and replays, and how they map to messages.

A topic is a key expression's name after ``<prefix>/<instrument>/`` (``operating_state``,
``jaw/measured_js``, ...); the commands' topic ``servo_jv`` stands for every master's
``servo_jv/<master>``. ``alive`` is the liveliness of the slave, the masters and the
monitors, recorded as ``{"key": ..., "alive": bool}``.
"""

from __future__ import annotations

import inspect
import re
import types
import typing
from dataclasses import fields
from enum import StrEnum
from typing import Any, TypeVar

from flexbridge.common.messages import (
    DIAGNOSTICS_COUNTERS,
    SCHEMA_VERSION,
    STATE_PAYLOADS,
    BoardStatus,
    Diagnostics,
    LinkQuality,
    Message,
    ServoJv,
)
from flexbridge.common.states import ID_PATTERN

STATE_TOPICS: dict[str, type[Message]] = {cls.KEY: cls for cls in STATE_PAYLOADS}
"""What the slave publishes; a replay republishes these and nothing else."""

TOPICS: dict[str, type[Message]] = {
    "servo_jv": ServoJv,
    **STATE_TOPICS,
    "link/quality": LinkQuality,
}
"""Every topic watched and recorded (the queryables are not topics, and the link's probes
and their answers, ``link/ping`` and ``link/pong/<master>``, are the link's plumbing)."""

PER_SENDER = frozenset({"servo_jv", "link/quality"})
"""Topics whose keys end in the sender's id: ``servo_jv/<master>``,
``link/quality/<observer>``."""

ALIVE = "alive"


def topic_of(name: str) -> str | None:
    """The topic a key's name belongs to (``servo_jv/m1`` -> ``servo_jv``), or None."""
    if name in TOPICS:
        return name
    head, _, ident = name.rpartition("/")
    if head in PER_SENDER and ID_PATTERN.fullmatch(ident):
        return head
    return None


def topic_selector(topic: str) -> str:
    """The key-expression tail that subscribes to ``topic`` (every sender's, if per sender)."""
    return f"{topic}/*" if topic in PER_SENDER else topic


def split_key(prefix: str, key: str) -> tuple[str, str] | None:
    """(instrument, topic) of ``<prefix>/<instrument>/<topic>``, or None if not under prefix."""
    head = prefix + "/"
    if not key.startswith(head):
        return None
    instrument, _, topic = key[len(head) :].partition("/")
    return (instrument, topic) if instrument and topic else None


def parse_channel(key: str) -> tuple[str, str] | None:
    """(instrument, topic) of a recorded channel ``<prefix>/<instrument>/<topic>``."""
    head, _, ident = key.rpartition("/")
    for name in PER_SENDER:
        if head.endswith("/" + name) and ID_PATTERN.fullmatch(ident):
            key = head
    for name in sorted([*TOPICS, ALIVE], key=len, reverse=True):
        if key.endswith("/" + name):
            rest = key[: -len(name) - 1]
            instrument = rest.rsplit("/", 1)[-1]
            return (instrument, name) if instrument and "/" in rest else None
    return None


def selector(prefix: str, instrument: str | None, topic: str) -> str:
    """The key expression for ``topic`` of one instrument, or of every one (None)."""
    return f"{prefix}/{instrument or '*'}/{topic}"


def as_json(msg: Message) -> dict[str, Any]:
    """A message as a JSON-ready dict: the wire map without its version.

    An optional field that is nil is left out (the schemas list it as not required), so
    every record validates against its schema without union types; :func:`from_json`
    puts the nils back.
    """
    wire = msg.to_wire()
    del wire["v"]
    out: dict[str, Any] = _drop_nils(wire)
    return out


def _drop_nils(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_nils(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_nils(v) for v in value]
    return value


M = TypeVar("M", bound=Message)


def from_json(cls: type[M], data: dict[str, Any]) -> M:
    """The message of a recorded JSON record (absent optional fields are nil).

    Raises:
        ProtocolError: the record is not a valid message of ``cls``.
    """
    full = {name: data.get(name) for name in _field_names(cls)}
    boards = full.get("boards")
    if cls is Diagnostics and isinstance(boards, list):
        names = _field_names(BoardStatus)
        full["boards"] = [
            {n: b.get(n) for n in names} if isinstance(b, dict) else b for b in boards
        ]
    return cls.from_wire({"v": SCHEMA_VERSION, **full})


def _field_names(cls: type[Message]) -> list[str]:
    return [f.name for f in fields(cls)]


def _descriptions(cls: type[Message]) -> dict[str, str]:
    """Each field's text from the class docstring's ``Attributes:`` section."""
    doc = inspect.getdoc(cls) or ""
    out: dict[str, str] = {}
    current = ""
    in_attrs = False
    for line in doc.splitlines():
        if line.strip() == "Attributes:":
            in_attrs = True
            continue
        if not in_attrs:
            continue
        m = re.match(r"    (\w+): (.*)", line)
        if m:
            current = m.group(1)
            out[current] = m.group(2).strip()
        elif line.startswith("        ") and current:
            out[current] += " " + line.strip()
        elif line.strip() and not line.startswith(" "):
            break
    return out


def _json_type(tp: Any, name: str = "") -> tuple[dict[str, Any], bool]:  # noqa: PLR0911 - one return per kind
    """(schema, required) of one field type: an optional field is its inner type, not required."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        return _json_type(inner, name)[0], False
    if origin is tuple:
        return {"type": "array", "items": _json_type(args[0], name)[0]}, True
    if origin is dict and name == "counters":
        props = {c: {"type": "integer", "minimum": 0} for c in DIAGNOSTICS_COUNTERS}
        return {"type": "object", "properties": props}, True
    if isinstance(tp, type) and issubclass(tp, Message):
        return json_schema(tp), True
    if isinstance(tp, type) and issubclass(tp, StrEnum):
        return {"type": "string", "enum": [e.value for e in tp]}, True
    if isinstance(tp, type) and issubclass(tp, str):
        return {"type": "string"}, True
    kinds = {bool: "boolean", int: "integer", float: "number"}
    if tp in kinds:
        return {"type": kinds[tp]}, True
    raise TypeError(f"{name}: no JSON schema for {tp!r}")


_SCHEMAS: dict[str, dict[str, Any]] = {}


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """A JSON schema of a message type, for the MCAP file and the live Foxglove channels.

    Written for Foxglove's JSON-schema parser: every node has one ``type`` (no unions: an
    optional field is simply not required, and absent when nil), every object lists its
    properties, every array its items, and every field has its description (with its
    unit) from the message's docstring.
    """
    found = _SCHEMAS.get(cls.__qualname__)
    if found is None:
        found = _SCHEMAS[cls.__qualname__] = _build_schema(cls)
    return found


def _build_schema(cls: type[Message]) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    docs = _descriptions(cls)
    props: dict[str, Any] = {}
    required = []
    for f in fields(cls):
        schema, needed = _json_type(hints[f.name], f.name)
        text = docs.get(f.name, "")
        if not needed:
            text = (text + " " if text else "") + "(absent when not available)"
        if text:
            schema = {**schema, "description": text}
        props[f.name] = schema
        if needed:
            required.append(f.name)
    summary = (inspect.getdoc(cls) or cls.__name__).split("\n", 1)[0]
    return {
        "title": cls.__name__,
        "description": summary,
        "type": "object",
        "properties": props,
        "required": required,
    }
