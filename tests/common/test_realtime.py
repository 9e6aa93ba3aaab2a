"""Realtime scheduling of a whole process, in child processes (never this test process)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from typing import Any

import pytest

from flexbridge.common.realtime import RealtimeOutcome, add_realtime_argument, make_realtime

CHILD = """
import json, os, threading, time
from flexbridge.common.realtime import make_realtime, settle_heap
started = threading.Event()
threading.Thread(target=lambda: (started.set(), time.sleep(5)), daemon=True).start()
started.wait()
if DROP:
    os.setuid(65534)  # nobody: no capability, the default rtprio limit
outcome = make_realtime(PRIORITY)
later = []
t = threading.Thread(target=lambda: later.append(os.sched_getscheduler(0)))
t.start(); t.join()
settle_heap()
import gc
tids = [int(x) for x in os.listdir("/proc/self/task")]
print(json.dumps({
    "granted": outcome.granted,
    "threads": outcome.threads,
    "line": outcome.describe(),
    "policies": [os.sched_getscheduler(t) for t in tids],
    "priorities": [os.sched_getparam(t).sched_priority for t in tids],
    "later": later,
    "frozen": gc.get_freeze_count(),
}))
"""


def _child(priority: int, *, drop: bool = False) -> dict[str, Any]:
    code = CHILD.replace("PRIORITY", str(priority)).replace("DROP", str(drop))
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def _may_realtime() -> bool:
    """Whether a process here may use SCHED_FIFO 20 (tried in a child, not assumed)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))"
    done = subprocess.run([sys.executable, "-c", probe], check=False, stderr=subprocess.DEVNULL)
    return done.returncode == 0


@pytest.mark.process
@pytest.mark.skipif(not _may_realtime(), reason="this machine allows no SCHED_FIFO 20")
def test_every_thread_and_every_later_one_runs_under_fifo_when_allowed() -> None:
    r = _child(20)
    assert r["granted"] is True
    assert r["threads"] == len(r["policies"])
    assert set(r["policies"]) == {os.SCHED_FIFO}
    assert set(r["priorities"]) == {20}
    assert r["later"] == [os.SCHED_FIFO]  # a thread started afterwards inherits it
    assert "granted on all" in str(r["line"])
    assert r["frozen"] > 1000  # the heap settled


@pytest.mark.process
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to become nobody")
def test_without_permission_it_says_why_and_how_to_grant_it() -> None:
    r = _child(20, drop=True)
    assert r["granted"] is False
    assert set(r["policies"]) == {os.SCHED_OTHER}
    line = str(r["line"])
    assert "NOT granted (not permitted" in line
    assert "limits.conf" in line
    assert "CAP_SYS_NICE" in line


def test_priority_zero_changes_nothing() -> None:
    outcome = make_realtime(0)
    assert outcome == RealtimeOutcome(0, False, 0)
    assert "off" in outcome.describe()
    assert os.sched_getscheduler(0) == os.SCHED_OTHER


def test_the_flag_takes_0_to_99_only() -> None:
    parser = argparse.ArgumentParser()
    add_realtime_argument(parser)
    assert parser.parse_args(["--realtime-priority", "20"]).realtime_priority == 20
    assert parser.parse_args([]).realtime_priority is None
    for bad in ("100", "-1", "x"):
        with pytest.raises(SystemExit):
            parser.parse_args(["--realtime-priority", bad])
