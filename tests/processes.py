"""Child processes for the cross-process tests: started, awaited by their output, killed."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# The slave and the master run real-time in the tests as they are deployed (docs/slave.md):
# without it, on a busy machine, their loops overrun and their periods are not theirs.
AS_DEPLOYED = ("--realtime-priority", "20")


class Proc:
    """A child process whose output lines can be awaited; killed at teardown."""

    def __init__(self, args: list[str]) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.args = args
        self.p = subprocess.Popen(
            args,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, fragment: str, timeout: float = 15.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if fragment in line:
                return line
        raise AssertionError(f"no {fragment!r} from {self.args}; output:\n" + "\n".join(self.seen))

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
        if self.p.poll() is None:
            self.p.send_signal(sig)


TEST_MASTER = Path(__file__).parent / "slave" / "master_proc.py"


def master_command(
    endpoint: str, *velocity: float, master_id: str = "m1", extra: tuple[str, ...] = ()
) -> list[str]:
    """The command line of the test master process (tests/slave/master_proc.py)."""
    v = [str(x) for x in velocity] if velocity else []
    return [
        sys.executable,
        str(TEST_MASTER),
        "--connect",
        endpoint,
        "--id",
        master_id,
        *(["--velocity", *v] if v else []),
        *extra,
    ]


def flexbridge(*args: str) -> list[str]:
    """The command line of ``flexbridge ARGS`` with this interpreter."""
    return [sys.executable, "-m", "flexbridge.tools", *args]


def wait_for(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``predicate`` every 2 ms until it is truthy (returned) or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.002)
    raise AssertionError(f"timed out waiting for {what}")
