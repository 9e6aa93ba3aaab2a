"""The demos' processes: each ``flexbridge`` child with its output, and what they observe.

The demos import neither master nor slave code: they run them as ``flexbridge``
processes (:mod:`.children`) and read what they publish, as any user would;
:class:`Observed` is what a monitor's
JSON stream showed; :func:`bench_speeds` reads a simulated bench's board speeds;
:class:`Report` prints each line of a demo's report as it happens.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexbridge.console.record import read_messages
from flexbridge.console.topics import parse_channel
from flexbridge.demos import children
from flexbridge.demos.children import Child

HEARTBEAT_S = 4.0
"""A demo that has said nothing for this long says what it is doing."""


class Report:
    """A demo's report: each line printed (flushed) as it is added, and a heartbeat.

    While the demo waits, a line at least every :data:`HEARTBEAT_S` says what for
    (:attr:`doing`), so nobody stares at a silent terminal.
    """

    def __init__(self, out: Any = None) -> None:
        self.lines: list[str] = []
        self.doing = ""
        """What the demo is waiting for now (the heartbeat's words)."""
        self._out = out
        self._lock = threading.Lock()
        self._last = time.monotonic()
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, name="report", daemon=True)
        self._beat.start()

    def _print(self, text: str) -> None:
        with self._lock:
            print(text, file=self._out or sys.stdout, flush=True)
            self._last = time.monotonic()

    def say(self, text: str) -> None:
        """A line that is not part of the report (the header, the next steps)."""
        self._print(text)

    def append(self, line: str) -> None:
        """A line of the report, printed now."""
        self.lines.append(line)
        self._print(f"  {line}")

    def _heartbeat(self) -> None:
        while not self._stop.wait(0.5):
            if time.monotonic() - self._last >= HEARTBEAT_S:
                self._print(f"  ... {self.doing or 'working'}")

    def close(self) -> None:
        """No more heartbeats."""
        self._stop.set()
        self._beat.join(timeout=2)

    def __iter__(self) -> Any:
        return iter(self.lines)

    def __len__(self) -> int:
        return len(self.lines)


@dataclass
class Observed:
    """The states a monitor's JSON stream showed: what the demos pace their steps by.

    Nothing is judged from it (a console can lag a busy slave): the demos judge from the
    recording, after the fact.
    """

    states: list[tuple[float, dict[str, Any]]] = field(default_factory=list)

    def take(self, line: str) -> None:
        try:
            item = json.loads(line)
        except ValueError:
            return
        topic, msg, t = item.get("topic"), item.get("msg", {}), item.get("t", 0.0)
        if topic == "operating_state":
            self.states.append((t, msg))

    def state(self) -> str:
        return self.states[-1][1]["fsm_state"] if self.states else "?"

    def path(self) -> list[str]:
        out: list[str] = []
        for _, s in self.states:
            if not out or out[-1] != s["fsm_state"]:
                out.append(s["fsm_state"])
        return out


class DemoError(Exception):
    """A step did not behave."""


def first_fault(reports: list[dict[str, Any]], since: float, who: str) -> dict[str, Any]:
    """The first FAULT ``who``'s slave reported after ``since``, from its operating_state.

    ``reports``: every operating_state an observer kept, in any order. The slave numbers
    them (``seq``), so a gap is seen: when the reports just before the first FAULT one
    kept are missing, the FAULT may have begun in that gap, and its time is not known.
    A console starved by a busy machine loses reports that way, not the slave.

    Raises:
        DemoError: no FAULT after ``since``, or a gap just before the first one kept.
    """
    ordered = sorted(reports, key=lambda r: r["seq"])
    for prev, r in zip([None, *ordered], ordered, strict=False):
        if r["fsm_state"] != "FAULT" or r["stamp_mono"] < since:
            continue
        if prev is None or prev["seq"] != r["seq"] - 1:
            kept = "none" if prev is None else f"seq {prev['seq']}"
            raise DemoError(
                f"{who}: the reports before its first FAULT one kept (seq {r['seq']}) are "
                f"missing (the last kept: {kept}): when the FAULT began is not known"
            )
        return r
    raise DemoError(f"{who}: no FAULT reported after {since:.3f} s")


def judge_kill(
    recording: Path,
    inst: str,
    kill: tuple[float, float],
    what: str,
    report: Report,
    *,
    slack_s: float,
) -> None:
    """``inst`` faulted for its master's death within the watchdog time of the kill.

    Judged from the slave's own operating_state reports in the recording (the live view
    only paces the steps: a starved console lags, or loses its session and with it the
    FAULT's first report). ``kill``: (before, after) the signal, on the monotonic clock
    the slave stamps with; ``what`` opens the report's line; ``slack_s``: what the FAULT
    may take beyond the slave's 100 ms command timeout (its tick, the token's way).
    """
    reports = [
        rec.data
        for rec in read_messages(recording)
        if parse_channel(rec.topic) == (inst, "operating_state")
    ]
    fault = first_fault(reports, kill[0], inst)
    after = max(0.0, fault["stamp_mono"] - kill[1])  # at most the time since the kill
    preempted = kill[1] - kill[0]
    report.append(
        f"{what}: {inst} FAULT {fault['fault']} {after * 1000:.0f} ms later (watchdog 100 ms)"
        + (
            f" (the demo was preempted {preempted * 1000:.0f} ms around the signal)"
            if preempted >= 0.002
            else ""
        )
    )
    if fault["fault"] not in ("command_timeout", "master_lost") or after > 0.100 + slack_s:
        raise DemoError(f"{inst}: FAULT {fault['fault']} {after * 1000:.0f} ms after the kill")


def wait_until(pred: Any, timeout: float, what: str, observed: Observed | None = None) -> None:
    """Poll ``pred``; with ``observed``, a FAULT while waiting is a failure of its own.

    Raises:
        DemoError: ``timeout`` passed, or the instrument faulted while waiting.
    """

    def done() -> bool:
        if pred():
            return True
        if observed is not None and observed.state() == "FAULT":
            s = observed.states[-1][1]
            raise DemoError(
                f"unexpected FAULT {s['fault']} ({s['fault_detail']}) waiting for {what}"
            )
        return False

    try:
        children.wait_until(done, timeout, what, poll_s=0.01)
    except TimeoutError as e:
        raise DemoError(str(e)) from None


def bench_speeds(sock: Path) -> list[int]:
    """Every board's two speeds on a simulated bench, as ``flexbridge sim status`` reads them."""
    status = subprocess.run(
        children.flexbridge_command("sim", "status", "--socket", str(sock)),
        capture_output=True,
        text=True,
        timeout=20,
        check=False,
    )
    return [v for b in json.loads(status.stdout)["boards"].values() for v in b["speed"]]


def follow(child: Child, take: Callable[[str], None]) -> None:
    """Hand each of ``child``'s output lines to ``take`` until it exits (a thread's target)."""
    while child.p.poll() is None or not child.lines.empty():
        try:
            take(child.lines.get(timeout=0.1))
        except queue.Empty:
            continue
