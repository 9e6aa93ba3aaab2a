"""The topics the console watches, records and replays, and how they map to messages.

A topic is a key expression's name after ``<prefix>/<instrument>/`` (``operating_state``,
``jaw/measured_js``, ...); the commands' topic ``servo_jv`` stands for every master's
``servo_jv/<master>``. ``alive`` is the liveliness of the slave, the masters and the
monitors, recorded as ``{"key": ..., "alive": bool}``.
"""

from __future__ import annotations

import types
import typing
from dataclasses import fields
from typing import Any

from flexbridge.common.messages import (
    ID_PATTERN,
    AuditEntry,
    Diagnostics,
    JawMeasuredJs,
    JawScissor,
    MeasuredJs,
    Message,
    OperatingState,
    ServoJv,
    SetpointJs,
)

STATE_TOPICS: dict[str, type[Message]] = {
    "operating_state": OperatingState,
    "measured_js": MeasuredJs,
    "jaw/measured_js": JawMeasuredJs,
    "jaw/scissor": JawScissor,
    "setpoint_js": SetpointJs,
    "diagnostics": Diagnostics,
    "diagnostics/audit": AuditEntry,
}
"""What the slave publishes; a replay republishes these and nothing else."""

TOPICS: dict[str, type[Message]] = {"servo_jv": ServoJv, **STATE_TOPICS}
"""Every published topic (the queryables are not topics)."""

PER_SENDER = frozenset({"servo_jv"})
"""Topics whose keys end in the sender's id: ``servo_jv/<master>``."""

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
    """A message as a JSON-ready dict (the wire map without its version)."""
    wire = msg.to_wire()
    del wire["v"]
    return wire


def _json_type(tp: Any) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        schema = _json_type(inner)
        kind = schema.get("type")
        return {**schema, "type": [kind, "null"]} if isinstance(kind, str) else schema
    if origin is tuple:
        return {"type": "array", "items": _json_type(args[0]) if args else {}}
    if origin is dict:
        return {"type": "object"}
    if isinstance(tp, type) and issubclass(tp, Message):
        return json_schema(tp)
    if isinstance(tp, type) and issubclass(tp, str):
        return {"type": "string"}
    return {bool: {"type": "boolean"}, int: {"type": "integer"}, float: {"type": "number"}}.get(
        tp, {}
    )


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """A JSON schema of a message type, for the MCAP file (Foxglove reads it)."""
    hints = typing.get_type_hints(cls)
    props = {f.name: _json_type(hints[f.name]) for f in fields(cls)}
    return {"title": cls.__name__, "type": "object", "properties": props}
