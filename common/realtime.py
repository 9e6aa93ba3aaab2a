"""Realtime scheduling for a whole process: every thread under SCHED_FIFO, or a reason why not.

A Python process is as fast as its slowest thread: the GIL hands one thread's preemption
to every other thread of the process, so putting only the control loop under SCHED_FIFO
leaves it waiting for a callback thread that the scheduler parked behind other programs.
:func:`make_realtime` therefore sets the policy on every thread the process has (Zenoh's
runtime threads included, read from ``/proc/self/task``); threads started later inherit
the policy of the thread that starts them.

It is allowed for root, for a process with ``CAP_SYS_NICE`` (the systemd unit grants it
with ``AmbientCapabilities=CAP_SYS_NICE``), or up to the ``RLIMIT_RTPRIO`` limit
(``/etc/security/limits.conf``: ``USER - rtprio 20``). When it is not allowed the process
runs on as it is and the outcome says how to grant it.
"""

from __future__ import annotations

import argparse
import errno
import gc
import os
import resource
from dataclasses import dataclass
from pathlib import Path

from flexbridge.common.args import whole_number

DEPLOYED_PRIORITY = 20
"""The SCHED_FIFO priority the deployed slave and master run at (the systemd units, the
demo, the process tests and the benchmarks): below the kernel's threaded interrupt
handlers (SCHED_FIFO 50), so the I2C and GPIO interrupts are still served first, and
above every normal program."""

HOW_TO_GRANT = (
    "grant it with an rtprio limit for the user (/etc/security/limits.conf: "
    f"'USER - rtprio {DEPLOYED_PRIORITY}', then log in again), with CAP_SYS_NICE "
    "(systemd: AmbientCapabilities=CAP_SYS_NICE), or run as root"
)


@dataclass(frozen=True, slots=True)
class RealtimeOutcome:
    """What :func:`make_realtime` did.

    Attributes:
        priority: the SCHED_FIFO priority asked for (0: none asked).
        granted: every thread now runs under SCHED_FIFO at ``priority``.
        threads: how many threads were set.
        reason: why it was not granted (empty when granted or not asked).
    """

    priority: int
    granted: bool
    threads: int
    reason: str = ""

    def describe(self) -> str:
        """One line for the log."""
        if self.priority <= 0:
            return "realtime scheduling: off (priority 0), the default scheduler"
        if self.granted:
            return (
                f"realtime scheduling: SCHED_FIFO priority {self.priority} "
                f"granted on all {self.threads} threads"
            )
        return (
            f"realtime scheduling: SCHED_FIFO priority {self.priority} NOT granted "
            f"({self.reason}); running on the default scheduler: {HOW_TO_GRANT}"
        )


def _thread_ids() -> list[int]:
    try:
        return sorted(int(p.name) for p in Path("/proc/self/task").iterdir())
    except OSError:
        return [0]  # no procfs: the calling thread only


def make_realtime(priority: int) -> RealtimeOutcome:
    """Put every thread of this process under SCHED_FIFO at ``priority`` (1-99), if allowed.

    ``priority`` 0 changes nothing. Safe to call again (after more threads started).
    """
    if priority <= 0:
        return RealtimeOutcome(priority, False, 0)
    if not hasattr(os, "sched_setscheduler"):
        return RealtimeOutcome(priority, False, 0, "this platform has no SCHED_FIFO")
    try:
        param = os.sched_param(priority)
    except (OverflowError, ValueError) as e:
        return RealtimeOutcome(priority, False, 0, str(e))
    done = 0
    for tid in _thread_ids():
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except OSError as e:
            if e.errno == errno.EPERM:
                soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
                why = f"not permitted: uid {os.getuid()}, rtprio limit {soft}"
            else:
                why = e.strerror or str(e)
            return RealtimeOutcome(priority, False, done, why)
        done += 1
    return RealtimeOutcome(priority, True, done)


def add_realtime_argument(parser: argparse._ActionsContainer) -> None:
    """Add ``--realtime-priority N``, which overrides the configuration's priority."""
    parser.add_argument(
        "--realtime-priority",
        type=whole_number(0, 99),
        metavar="N",
        help="SCHED_FIFO priority 1-99 for every thread of the process, 0 for none "
        "(default: from config)",
    )


def leave_realtime() -> None:
    """Put every thread of this process back on the default scheduler (benchmarks)."""
    if not hasattr(os, "sched_setscheduler"):
        return
    for tid in _thread_ids():
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            continue


def settle_heap() -> None:
    """Collect once and freeze what exists, so that later collections skip it.

    A full collection walks every tracked object: in a slave process after start-up that
    held the GIL for about 18 ms on an idle 2-core machine (more under load), a stall of
    every thread. Everything created during start-up (modules, configuration, Zenoh
    entities) lives as long as the process, so it is moved out of the collector's sight;
    what the loop allocates later is still collected.
    """
    gc.collect()
    gc.freeze()
