"""Configuration: TOML files validated against frozen dataclass schemas.

A schema is a frozen dataclass whose fields are declared with :func:`setting` (a value
with its documentation, unit and allowed range) or are nested schemas (TOML tables).
Every key has a default; a file need only name what it changes. Loading rejects, with
an error naming the file, the key, the value and what is allowed:

* a key the schema does not have (with the closest valid name as a hint),
* a value of the wrong type,
* a value outside its range or choices,
* a table whose values contradict each other (the schema's ``__post_init__``).

``flexbridge config show master|slave`` prints the effective configuration as TOML,
commented from the same declarations.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from flexbridge.common.errors import ConfigError
from flexbridge.common.keys import DEFAULT_INSTRUMENT, DEFAULT_PREFIX, Keys
from flexbridge.common.states import ID_PATTERN

T = TypeVar("T")

ValueCheck = Callable[[Any], str | None]
"""Checks one value (or each item of a list); returns why it is wrong, or None."""


def setting(
    default: Any,
    doc: str,
    *,
    unit: str = "",
    range: tuple[float, float] | None = None,
    choices: Sequence[Any] | None = None,
    check: ValueCheck | None = None,
) -> Any:
    """Declare one configuration value.

    Args:
        default: the value when the file does not name it.
        doc: one line for ``config show`` and the docs.
        unit: the unit, shown beside the value.
        range: inclusive (low, high) bounds for a number.
        choices: the allowed values.
        check: a further check of the value, or of each item of a list value.
    """
    meta = {"doc": doc, "unit": unit, "range": range, "choices": choices, "check": check}
    if isinstance(default, list | tuple):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(factory: Callable[[], T], doc: str = "") -> Any:
    """Declare a nested table whose default is ``factory()``."""
    return dataclasses.field(default_factory=factory, metadata={"doc": doc})


# --- loading ---


def _type_name(tp: Any) -> str:
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(
        tp, str(tp)
    )


def _is_schema(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _scalar(tp: Any, value: Any) -> Any:
    """Convert ``value`` to ``tp`` or raise TypeError with what was expected."""
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    else:  # pragma: no cover - a schema bug, caught by the schema tests
        raise AssertionError(f"unsupported setting type {tp!r}")
    raise TypeError(f"must be {_type_name(tp)}")


def _show(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return repr(value)


def _fmt_num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _check_value(tp: Any, meta: Mapping[str, Any], value: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        if not isinstance(value, list):
            raise TypeError(f"must be a list of {_type_name(item_tp).removeprefix('a ')}s")
        items = tuple(_scalar(item_tp, v) for v in value)
        check: ValueCheck | None = meta.get("check")
        for v in items:
            why = check(v) if check else None
            if why:
                raise ValueError(f"item {_show(v)}: {why}")
        return items
    out = _scalar(tp, value)
    bounds = meta.get("range")
    if bounds is not None:
        lo, hi = bounds
        if not (math.isfinite(out) and lo <= out <= hi):
            raise ValueError(f"must be between {_fmt_num(lo)} and {_fmt_num(hi)}")
    choices = meta.get("choices")
    if choices is not None and out not in choices:
        raise ValueError("must be one of " + ", ".join(_show(c) for c in choices))
    scalar_check: ValueCheck | None = meta.get("check")
    why = scalar_check(out) if scalar_check else None
    if why:
        raise ValueError(why)
    return out


def _init_fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _build(cls: type[T], data: Mapping[str, Any], default: T, label: str, path: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in _init_fields(cls)}
    for key in data:
        if key not in fields:
            near = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {path}{near[0]}?)" if near else ""
            valid = ", ".join(fields)
            raise ConfigError(f"{label}: {path}{key}: unknown key{hint}; valid keys: {valid}")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        tp = hints[name]
        current = getattr(default, name)
        if name not in data:
            values[name] = current
            continue
        raw = data[name]
        if _is_schema(tp):
            if not isinstance(raw, Mapping):
                raise ConfigError(f"{label}: {path}{name} = {_show(raw)}: must be a table")
            values[name] = _build(tp, raw, current, label, f"{path}{name}.")
            continue
        try:
            values[name] = _check_value(tp, f.metadata, raw)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{label}: {path}{name} = {_show(raw)}: {e}") from None
    try:
        return cls(**values)
    except ValueError as e:
        where = path.rstrip(".") or "top level"
        raise ConfigError(f"{label}: {where}: {e}") from None


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the configuration: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text") from None
    return _parse_toml(text, str(path))


def _parse_toml(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{label}: not valid TOML: {e}") from None


def load(schema: type[T], path: str | Path | None = None) -> T:
    """Load a configuration file against ``schema``; no path gives the defaults.

    Raises:
        ConfigError: the file cannot be read, is not TOML, or does not fit the schema.
    """
    if path is None:
        return schema()
    return _build(schema, _read_toml(Path(path)), schema(), str(path), "")


def loads(schema: type[T], text: str, *, label: str = "<string>") -> T:
    """Parse TOML ``text`` against ``schema``; ``label`` names it in errors."""
    return _build(schema, _parse_toml(text, label), schema(), label, "")


def load_section(schema: type[T], path: str | Path, table: str) -> T:
    """Load one table (dotted name, e.g. ``gripper.geometry``) of a file against ``schema``.

    The rest of the file is not checked, so a role's whole file can serve a tool that
    needs only one part of it. A missing table gives the schema's defaults.

    Raises:
        ConfigError: the file cannot be read, or the table does not fit the schema.
    """
    data: Any = _read_toml(Path(path))
    for part in table.split("."):
        data = data.get(part, {}) if isinstance(data, Mapping) else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: {table} = {_show(data)}: must be a table")
    return _build(schema, data, schema(), str(path), f"{table}.")


# --- showing ---


def to_dict(config: Any) -> dict[str, Any]:
    """The configuration as plain nested dicts (lists for tuples), init fields only."""
    out: dict[str, Any] = {}
    for f in _init_fields(type(config)):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out[f.name] = to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def _comment(meta: Mapping[str, Any]) -> str:
    parts = [meta.get("doc", "")]
    if meta.get("unit"):
        parts.append(f"[{meta['unit']}]")
    if meta.get("range") is not None:
        lo, hi = meta["range"]
        parts.append(f"({_fmt_num(lo)} to {_fmt_num(hi)})")
    if meta.get("choices") is not None:
        parts.append("(" + " | ".join(_show(c) for c in meta["choices"]) + ")")
    return " ".join(p for p in parts if p)


def to_toml(config: Any, header: str = "") -> str:
    """The configuration as commented TOML that :func:`loads` reads back unchanged."""
    lines: list[str] = [f"# {h}" if h else "#" for h in header.splitlines()]

    def emit(obj: Any, table: str, doc: str) -> None:
        fields = _init_fields(type(obj))
        scalars = [f for f in fields if not _is_schema(type(getattr(obj, f.name)))]
        tables = [f for f in fields if _is_schema(type(getattr(obj, f.name)))]
        if table:
            lines.append("")
            if doc:
                lines.append(f"# {doc}")
            if scalars:
                lines.append(f"[{table}]")
        for f in scalars:
            comment = _comment(f.metadata)
            if comment:
                lines.append(f"# {comment}")
            lines.append(f"{f.name} = {_show(getattr(obj, f.name))}")
        for f in tables:
            child = f"{table}.{f.name}" if table else f.name
            emit(getattr(obj, f.name), child, f.metadata.get("doc", ""))

    emit(config, "", "")
    return "\n".join(lines).lstrip("\n") + "\n"


# --- sections both roles share ---

_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/\S+")


def id_problem(value: str) -> str | None:
    """Why ``value`` cannot be an id inside a key expression, or None."""
    if ID_PATTERN.fullmatch(value) is None:
        return "must be 1-64 letters, digits, '_', '.' or '-' (it becomes part of a Zenoh key)"
    return None


def prefix_problem(value: str) -> str | None:
    """Why ``value`` cannot be a key prefix, or None."""
    try:
        Keys(prefix=value)
    except ValueError:
        return "must be '/'-separated chunks of letters, digits, '_', '.' or '-', no wildcards"
    return None


def endpoint_problem(value: Any) -> str | None:
    if _ENDPOINT.fullmatch(value) is None:
        return "must be a Zenoh endpoint <protocol>/<address>, for example tcp/127.0.0.1:7447"
    address = value.split("/", 1)[1].split("#", 1)[0]
    port = (
        address.rsplit(":", 1)[1] if ":" in address and "]" not in address.rsplit(":", 1)[1] else ""
    )
    if port and (not port.isdigit() or not 0 <= int(port) <= 65535):
        return f"port {port}: must be 0 to 65535"
    return None


@dataclass(frozen=True, slots=True)
class InstrumentSettings:
    """Which instrument this process serves: the ids its key expressions are built from."""

    id: str = setting(
        DEFAULT_INSTRUMENT, "instrument id, the second chunk of every key", check=id_problem
    )
    prefix: str = setting(
        DEFAULT_PREFIX, "first chunk(s) of every key expression", check=prefix_problem
    )

    @property
    def keys(self) -> Keys:
        """The key expressions of this instrument."""
        return Keys(instrument=self.id, prefix=self.prefix)


ZENOH_MODES = ("peer", "client", "router")


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """How a process joins the Zenoh network (``docs/network.md``)."""

    mode: str = setting(
        "",
        "Zenoh mode; empty: the Zenoh file's, else the role's (peer)",
        choices=("", *ZENOH_MODES),
    )
    connect: tuple[str, ...] = setting(
        (),
        "endpoints to connect to; empty: the Zenoh file's, else the role's "
        "(masters and consoles: tcp/127.0.0.1:7447)",
        check=endpoint_problem,
    )
    listen: tuple[str, ...] = setting(
        (),
        "endpoints to listen on; empty: the Zenoh file's, else the role's (the slave: "
        "tcp/127.0.0.1:7447; every other role: none)",
        check=endpoint_problem,
    )
    config_file: str = setting(
        "",
        "a Zenoh JSON5 configuration (empty: $ZENOH_CONFIG, else none); what it sets is "
        "never overridden by a default",
    )
    multicast_scouting: bool = setting(
        False, "discover peers by multicast; off so that only named endpoints are reached"
    )
    lease_ms: int = setting(
        1000,
        "link lease: a silent peer is dropped after this (Zenoh's own default is 10000)",
        unit="ms",
        range=(100, 60_000),
    )
    reconnect_ms: int = setting(
        1000,
        "a lost connect endpoint is tried again at most this often (Zenoh's retry period; "
        "each attempt also gives up after this long, Zenoh's own open timeout being 10 s)",
        unit="ms",
        range=(100, 60_000),
    )
