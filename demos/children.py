"""Child processes: started, their output awaited line by line, stopped or killed.

The one home of what the demos, the benchmarks and the cross-process tests need to run
``flexbridge`` (or any program) as a child: its command line with this interpreter
(:func:`flexbridge_command`), a free port on loopback (:func:`free_port`), a
:class:`Child` whose output lines are read by a thread of their own (so a child never
blocks on a full pipe), waiting for a line of a bare ``Popen`` (:func:`wait_line`), and
polling a condition with a deadline (:func:`wait_until`).
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, TypeVar

T = TypeVar("T")


def flexbridge_command(*args: str) -> list[str]:
    """The command line of ``flexbridge ARGS`` with this interpreter."""
    return [sys.executable, "-m", "flexbridge.tools", *args]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_until(
    predicate: Callable[[], T],
    timeout: float,
    what: str,
    *,
    poll_s: float = 0.002,
    error: type[Exception] = TimeoutError,
) -> T:
    """Poll ``predicate`` every ``poll_s`` until it is truthy; returns its value.

    Raises:
        TimeoutError: ``timeout`` passed first (or ``error``: a test's AssertionError).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise error(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll_s)


def wait_line(proc: subprocess.Popen[str], fragment: str, timeout: float = 30.0) -> str:
    """Read a bare ``Popen``'s output until a line holds ``fragment``; returns the line.

    Raises:
        RuntimeError: it exited first, or ``timeout`` passed.
    """
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if fragment in line:
            return line
        if not line and proc.poll() is not None:
            raise RuntimeError(f"{proc.args!r}: exited before {fragment!r}")
    raise RuntimeError(f"{proc.args!r}: no {fragment!r} within {timeout} s")


class Child:
    """A child process whose output lines (stdout and stderr) can be awaited.

    A thread reads every line as it comes, into :attr:`lines` (and ``log``, when given);
    the lines awaited and read are kept in :attr:`seen` for a failure's message.
    """

    def __init__(self, args: list[str], *, name: str = "", log: Path | None = None) -> None:
        """Start ``args``; ``name`` says which child it is, ``log`` keeps its output."""
        self.args = args
        self.name = name or Path(args[0]).name
        self._log: IO[str] | None = log.open("w", encoding="utf-8") if log else None
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.p = subprocess.Popen(
            args,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        threading.Thread(target=self._pump, name=f"child-{self.name}", daemon=True).start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            if self._log is not None:
                self._log.write(line)
                self._log.flush()
            self.lines.put(line.rstrip("\n"))

    def next_line(self, fragment: str, timeout: float) -> str | None:
        """The next line that holds ``fragment``; None when it exited or ``timeout`` passed."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.05)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    return None
                continue
            self.seen.append(line)
            if fragment in line:
                return line
        return None

    def expect(self, fragment: str, timeout: float = 15.0) -> str:
        """The next line that holds ``fragment``.

        Raises:
            TimeoutError: none came (it exited, or ``timeout`` passed), with its output.
        """
        line = self.next_line(fragment, timeout)
        if line is None:
            raise TimeoutError(
                f"no {fragment!r} from {self.args}; output:\n" + "\n".join(self.seen)
            )
        return line

    def wait_line(self, fragment: str, timeout: float) -> bool:
        """Whether a line holding ``fragment`` came within ``timeout``."""
        return self.next_line(fragment, timeout) is not None

    def output(self) -> str:
        """Every line so far: the ones awaited and the ones not yet read."""
        while True:
            try:
                self.seen.append(self.lines.get_nowait())
            except queue.Empty:
                return "\n".join(self.seen)

    def send(self, line: str) -> None:
        """Write one line to the child's standard input."""
        assert self.p.stdin is not None
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` (SIGKILL by default) if it still runs."""
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def kill_now(self) -> tuple[float, float]:
        """SIGKILL it; (before, after) the signal was sent, on the monotonic clock.

        The kill happened between the two. This process may be preempted on either side
        of the signal (a busy machine), while the real-time slave it kills for already
        faults: an event stamped before ``before`` came before the kill for certain, and
        ``event - after`` never exceeds the time since the kill.
        """
        before = time.monotonic()
        self.p.send_signal(signal.SIGKILL)
        return before, time.monotonic()

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int | None:
        """Send ``sig`` and wait for the exit (SIGKILL after ``timeout``); its status."""
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            return self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            return self.p.wait()
        finally:
            if self._log is not None:
                self._log.close()
                self._log = None
