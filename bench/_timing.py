"""Timing helpers: best-of-N wall time per call, so that a noisy shared machine costs least.

Every figure is reported beside a baseline measured in the same run, and the ratio is the
number to compare between runs and machines.
"""

from __future__ import annotations

import timeit
from collections.abc import Callable


def per_call_s(fn: Callable[[], object], *, repeat: int = 3) -> float:
    """Best-of-``repeat`` seconds per call of ``fn``, each repeat about 0.2 s long."""
    timer = timeit.Timer(fn)
    number, _ = timer.autorange()
    return min(timer.repeat(repeat=repeat, number=number)) / number


def table(headers: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---:" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def pct(values: list[float], q: float) -> float:
    """The nearest-rank ``q`` quantile of ``values`` (NaN when empty)."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def spread(values: list[float], fmt: str, scale: float = 1.0) -> str:
    """The median of repeated runs, with their min-max (once, where they all agree).

    ``scale`` multiplies every value first (1e3: seconds as milliseconds).
    """
    ordered = sorted(v * scale for v in values)
    n = len(ordered)
    mid = ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])
    lo, hi = ordered[0], ordered[-1]
    if format(lo, fmt) == format(hi, fmt):
        return format(mid, fmt)
    return f"{mid:{fmt}} ({lo:{fmt}}-{hi:{fmt}})"


VERDICTS: list[tuple[str, bool, str]] = []
"""(target, met, the figure) of every target a benchmark checked in this run."""


def verdict(target: str, met: bool, figure: str) -> None:
    """Record whether ``target`` was met in this run, with the figure that says so."""
    VERDICTS.append((target, met, figure))


def verdict_table() -> str:
    """Every recorded verdict, as a table (``make bench`` ends with it)."""
    rows = [[t, "met" if ok else "**not met**", f] for t, ok, f in VERDICTS]
    return table(["target", "verdict", "this run"], rows) if rows else "(no target checked)"
