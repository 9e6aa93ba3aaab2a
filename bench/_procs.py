"""Benchmarks that run flexbridge as processes: the command line, and waiting for a line."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any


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


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_until(cond: Callable[[], Any], timeout: float, what: str) -> None:
    """Poll ``cond`` every 2 ms.

    Raises:
        RuntimeError: ``timeout`` passed first.
    """
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"no {what} within {timeout} s")
        time.sleep(0.002)


def start_slave(endpoint: str) -> subprocess.Popen[str]:
    """A slave on the sim bench listening on ``endpoint``, returned once it is IDLE."""
    slave = subprocess.Popen(
        flex("slave", "--listen", endpoint),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert slave.stderr is not None
    for line in slave.stderr:
        if "INIT -> IDLE" in line:
            break
    slave.stderr.close()
    return slave
