"""argparse types for the numbers every command takes: a bad one is refused at parse time.

argparse turns the ``ValueError`` into ``<prog>: error: argument --x: <why>`` and exit 2,
one line, no traceback.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def positive_float(limit: float = math.inf) -> Callable[[str], float]:
    """A finite number above 0 and at most ``limit`` (seconds, a rate, a speed)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{text}: must be a finite number above 0")
        if value > limit:
            raise argparse.ArgumentTypeError(f"{text}: must be at most {limit:g}")
        return value

    return parse


def number(lo: float, hi: float) -> Callable[[str], float]:
    """A number within [lo, hi] (a delay, a probability, a duration with a floor)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not lo <= value <= hi:  # NaN fails this too
            raise argparse.ArgumentTypeError(f"{text}: must be between {lo:g} and {hi:g}")
        return value

    return parse


def split_host_port(text: str) -> tuple[str, int] | None:
    """``HOST:PORT`` (``[::1]:PORT`` too) -> (host, port), or None when it is not one."""
    host, sep, port = text.rpartition(":")
    if not sep or not host.strip("[]") or not port.isdigit() or not 0 <= int(port) <= 65535:
        return None
    return host.strip("[]"), int(port)


def host_port(text: str) -> tuple[str, int]:
    """A ``HOST:PORT`` argument."""
    found = split_host_port(text)
    if found is None:
        raise argparse.ArgumentTypeError(f"{text!r}: must be HOST:PORT, for example 127.0.0.1:7448")
    return found


def positive_int(limit: int = 2**31) -> Callable[[str], int]:
    """A whole number of at least 1 and at most ``limit`` (a count)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not 1 <= value <= limit:
            raise argparse.ArgumentTypeError(f"{text}: must be between 1 and {limit}")
        return value

    return parse


IMAGE_TYPES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")
"""The image types a plot may be written as (chosen by the file name's extension)."""


def image_path(text: str) -> str:
    """A file name whose extension is an image type matplotlib writes."""
    suffix = text[text.rfind(".") :].lower() if "." in text else ""
    if suffix not in IMAGE_TYPES:
        raise argparse.ArgumentTypeError(
            f"{text}: the image type comes from the name: {', '.join(IMAGE_TYPES)}"
        )
    return text


def whole_number(lo: int, hi: int) -> Callable[[str], int]:
    """A whole number within [lo, hi] (a bus number, a priority)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text}: must be between {lo} and {hi}")
        return value

    return parse


seconds = positive_float(7 * 24 * 3600.0)
"""A duration or a timeout: above 0, at most a week."""
