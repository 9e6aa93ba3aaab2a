"""Field checks for the wire contract, one per kind of value.

Each takes (field name, raw value) and returns the normalized value, or raises
:class:`ProtocolError` naming the field and why.

:func:`spec` declares a payload field with its check; :mod:`.messages` holds the payloads.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import field
from enum import StrEnum
from typing import Any, TypeVar

from flexbridge.common.errors import ProtocolError
from flexbridge.common.states import ID_PATTERN, JOINT_NAMES, JOINTS, N_JOINTS, JointSpec

UINT64_MAX = 2**64 - 1
_STAMP_MAX_S = 1e11  # year 5138; a larger stamp is garbage
_TEXT_MAX = 256


Check = Callable[[str, Any], Any]
E = TypeVar("E", bound=StrEnum)


def fail(name: str, value: Any, why: str) -> ProtocolError:
    shown = repr(value)
    if len(shown) > 80:
        shown = shown[:77] + "..."
    return ProtocolError(f"{name} = {shown}: {why}")


def _within(name: str, value: float, lo: float, hi: float, between: str) -> None:
    if not lo <= value <= hi:
        raise fail(name, value, f"must be between {between}")


def integer(lo: int, hi: int) -> Check:
    between = f"{lo} and {hi}"

    def check(name: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail(name, value, "must be an integer")
        _within(name, value, lo, hi, between)
        return value

    return check


def real(lo: float, hi: float) -> Check:
    between = f"{lo:g} and {hi:g}"

    def check(name: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise fail(name, value, "must be a number")
        out = float(value)
        if not math.isfinite(out):
            raise fail(name, out, "must be finite")
        _within(name, out, lo, hi, between)
        return out

    return check


def boolean(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise fail(name, value, "must be true or false")
    return value


def text(max_len: int = _TEXT_MAX) -> Check:
    def check(name: str, value: Any) -> str:
        if not isinstance(value, str):
            raise fail(name, value, "must be a string")
        if len(value) > max_len:
            raise fail(name, value, f"must be at most {max_len} characters")
        return value

    return check


def ident(name: str, value: Any) -> str:
    if not isinstance(value, str) or ID_PATTERN.fullmatch(value) is None:
        raise fail(name, value, "must be an id of 1-64 letters, digits, '_', '.' or '-'")
    return value


def enum_of(enum: type[E]) -> Check:
    allowed = ", ".join(e.value for e in enum)

    def check(name: str, value: Any) -> E:
        if isinstance(value, enum):
            return value
        try:
            return enum(value)
        except ValueError:
            raise fail(name, value, f"must be one of {allowed}") from None

    return check


def optional(inner: Check) -> Check:
    def check(name: str, value: Any) -> Any:
        return None if value is None else inner(name, value)

    return check


def sequence(name: str, value: Any, max_len: int) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise fail(name, value, "must be an array")
    if len(value) > max_len:
        raise fail(name, value, f"must have at most {max_len} items")
    return tuple(value)


def joint_vector(attr: str, *, allow_empty: bool) -> Check:
    """N_JOINTS numbers, each within its joint's ``attr`` bound (or empty: unavailable)."""

    def bounds(j: JointSpec) -> tuple[float, float]:
        if attr == "position":
            return j.position_min, j.position_max
        limit: float = getattr(j, f"{attr}_max")
        return -limit, limit

    checks = [real(*bounds(j)) for j in JOINTS]

    def check(name: str, value: Any) -> tuple[float, ...]:
        items = sequence(name, value, N_JOINTS)
        if not items and allow_empty:
            return ()
        if len(items) != N_JOINTS:
            raise fail(name, value, f"must have {N_JOINTS} items" + (" or none" * allow_empty))
        return tuple(
            c(f"{name}[{i}]", x) for i, (c, x) in enumerate(zip(checks, items, strict=True))
        )

    return check


def idents(max_len: int) -> Check:
    def check(name: str, value: Any) -> tuple[str, ...]:
        items = sequence(name, value, max_len)
        return tuple(ident(f"{name}[{i}]", x) for i, x in enumerate(items))

    return check


def bool_vector(name: str, value: Any) -> tuple[bool, ...]:
    items = sequence(name, value, N_JOINTS)
    if len(items) != N_JOINTS:
        raise fail(name, value, f"must have {N_JOINTS} items")
    return tuple(boolean(f"{name}[{i}]", x) for i, x in enumerate(items))


def joint_names(name: str, value: Any) -> tuple[str, ...]:
    items = sequence(name, value, N_JOINTS)
    if items != JOINT_NAMES:
        raise fail(name, value, f"must be {list(JOINT_NAMES)}")
    return JOINT_NAMES


def counters(name: str, value: Any) -> dict[str, int]:
    if not isinstance(value, Mapping):
        raise fail(name, value, "must be a map of counter names to counts")
    if len(value) > 128:
        raise fail(name, value, "must have at most 128 counters")
    count = integer(0, UINT64_MAX)
    key = text(64)
    return {key(f"{name} key", k): count(f"{name}[{k!r}]", v) for k, v in value.items()}


_TREE_MAX_DEPTH = 8
_TREE_MAX_NODES = 20_000


def tree(name: str, value: Any) -> dict[str, Any]:
    """A nested map of plain values (configuration, model parameters, versions)."""
    budget = [_TREE_MAX_NODES]
    finite = real(-math.inf, math.inf)
    short_text = text(4096)

    def walk(path: str, node: Any, depth: int) -> Any:
        budget[0] -= 1
        if budget[0] < 0:
            raise fail(name, "...", f"must have at most {_TREE_MAX_NODES} values")
        if depth > _TREE_MAX_DEPTH:
            raise fail(path, "...", f"nests deeper than {_TREE_MAX_DEPTH} levels")
        if node is None or isinstance(node, bool | int):
            return node
        if isinstance(node, float):
            return finite(path, node)
        if isinstance(node, str):
            return short_text(path, node)
        if isinstance(node, list | tuple):
            return [walk(f"{path}[{i}]", x, depth + 1) for i, x in enumerate(node)]
        if isinstance(node, Mapping):
            out: dict[str, Any] = {}
            for k, v in node.items():
                if not isinstance(k, str) or len(k) > 128:
                    raise fail(f"{path} key", k, "must be a string of at most 128 characters")
                out[k] = walk(f"{path}.{k}", v, depth + 1)
            return out
        raise fail(path, node, "must be nil, a boolean, a number, a string, an array or a map")

    if not isinstance(value, Mapping):
        raise fail(name, value, "must be a map")
    result: dict[str, Any] = walk(name, value, 0)
    return result


stamp = real(0.0, _STAMP_MAX_S)
uint64 = integer(0, UINT64_MAX)


def spec(check: Check, **kwargs: Any) -> Any:
    """A dataclass field validated by ``check``."""
    return field(metadata={"check": check}, **kwargs)
