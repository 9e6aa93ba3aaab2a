"""A checker for the constraints Foxglove's JSON-schema parser puts on a ``jsonschema`` channel.

Written from Foxglove's documented behaviour (no Foxglove code here): the parser walks a
schema to learn the message's fields for its panels, and it refuses what it cannot turn
into one field tree:

* the root is an object;
* every node has exactly one ``type``, a string among object, array, string, number,
  integer, boolean: a list of types (``["integer", "null"]``, a union) is refused;
* an object lists its ``properties`` (an object without them has no fields to show);
* an array has one ``items`` schema (not a list of them: no tuple typing);
* no combinators (``anyOf``, ``oneOf``, ``allOf``, ``not``) and no ``$ref``;
* ``required`` names only properties that exist.
"""

from __future__ import annotations

from typing import Any

TYPES = {"object", "array", "string", "number", "integer", "boolean"}
FORBIDDEN = ("anyOf", "oneOf", "allOf", "not", "$ref", "patternProperties")


def problems(schema: Any, path: str = "$") -> list[str]:  # noqa: PLR0912 - one branch per rule
    """Every constraint ``schema`` breaks, each with where; empty when Foxglove can parse it."""
    out: list[str] = []
    if not isinstance(schema, dict):
        return [f"{path}: a schema must be an object, not {type(schema).__name__}"]
    for word in FORBIDDEN:
        if word in schema:
            out.append(f"{path}: {word} is not supported")
    kind = schema.get("type")
    if not isinstance(kind, str):
        out.append(f"{path}: type must be one string, not {kind!r}")
        return out
    if kind not in TYPES:
        out.append(f"{path}: unsupported type {kind!r}")
    if path == "$" and kind != "object":
        out.append("$: the root must be an object")
    if kind == "object":
        props = schema.get("properties")
        if not isinstance(props, dict) or not props:
            out.append(f"{path}: an object must list its properties")
        else:
            for name, sub in props.items():
                out += problems(sub, f"{path}.{name}")
            for name in schema.get("required", []):
                if name not in props:
                    out.append(f"{path}: required {name!r} is not a property")
    if kind == "array":
        items = schema.get("items")
        if not isinstance(items, dict):
            out.append(f"{path}: an array needs one items schema")
        else:
            out += problems(items, f"{path}[]")
    return out
