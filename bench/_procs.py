"""Benchmarks that run flexbridge as processes: the command line, and waiting for a line."""

from __future__ import annotations

import subprocess
import sys
import time


def flex(*args: str) -> list[str]:
    """The command line of ``flexbridge ARGS`` with this interpreter."""
    return [sys.executable, "-m", "flexbridge.tools", *args]


def wait_line(proc: subprocess.Popen[str], word: str, timeout: float = 30.0) -> None:
    """Read ``proc``'s output until a line holds ``word``.

    Raises:
        RuntimeError: it exited first, or ``timeout`` passed.
    """
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if word in line:
            return
        if not line and proc.poll() is not None:
            raise RuntimeError(f"{proc.args!r}: exited before {word!r}")
    raise RuntimeError(f"{proc.args!r}: no {word!r} within {timeout} s")
