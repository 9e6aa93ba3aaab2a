"""The slave's own stalls: when a late cycle is a FAULT, and who took the time.

A late cycle is a FAULT only while a joint may move; who took the time is said from the
CPU accounting.

* :func:`overrun_verdict`: a tick that ran later than the bound is a ``loop_overrun``
  while the instrument moves (TELEOP); in other states every speed is already zero, so
  it is counted and reported only.
* :func:`stall_cause`: other programs, the hypervisor, or nobody here (the machine paused).
"""

from __future__ import annotations

from flexbridge.common.realtime import DEPLOYED_PRIORITY
from flexbridge.common.states import FaultCause, FsmState
from flexbridge.slave.cpustat import CpuTimes
from flexbridge.slave.verdict import Verdict

MACHINE_PAUSED = (
    "not a fault of flexbridge or the instrument: the machine stopped running it; run again"
)
"""Said after a stall that the hypervisor or the host caused."""
NOT_REALTIME = (
    "the slave runs without realtime priority: start it with --realtime-priority "
    f"{DEPLOYED_PRIORITY} "
    "(docs/slave.md, Realtime scheduling) and other programs cannot hold it back"
)
"""Said after a stall that other programs caused, when the slave is not under SCHED_FIFO."""


def stall_cause(lost: CpuTimes | None, window_s: float, cpus: int, *, realtime: bool = True) -> str:
    """Who took the time a late tick lost, from the CPU accounting, and what to do about it.

    ``lost`` is the machine's CPU time between the previous tick and this one (summed over
    ``cpus`` CPUs), ``window_s`` that interval. The accounting counts in 10 ms steps, so
    only shares of a long window mean something. ``realtime``: whether the slave runs
    under SCHED_FIFO (if not, the way out of other programs' load is to ask for it).
    """
    if lost is None or window_s <= 0:
        return "no CPU accounting to tell who took the time"
    # shares of the time the accounting has caught up with (it lags by up to a tick
    # per CPU), or of the window's capacity when it has caught nothing yet
    accounted = lost.busy + lost.idle + lost.steal
    capacity = accounted if accounted > 0 else window_s * cpus
    others = max(0.0, lost.busy - lost.own)
    if lost.steal >= 0.3 * capacity:
        return f"the hypervisor took the CPUs (steal {lost.steal * 1000:.0f} ms); {MACHINE_PAUSED}"
    if lost.idle >= 0.5 * capacity:
        return (
            f"the machine paused: its CPUs were idle {lost.idle / capacity:.0%} of the "
            f"time while the slave was due (the host or hypervisor held it back); {MACHINE_PAUSED}"
        )
    if others >= 0.5 * capacity:
        advice = "" if realtime else f"; {NOT_REALTIME}"
        return f"other programs kept the CPUs busy ({others / capacity:.0%} of them){advice}"
    if lost.own >= 0.5 * window_s:
        # a pause of the whole machine is booked to whichever thread was on the CPU
        return (
            f"the slave's own threads held the CPU ({lost.own * 1000:.0f} ms): its own "
            "work, or the machine pausing while they ran"
        )
    return (
        f"unclear (CPUs {lost.busy / capacity:.0%} busy, {lost.idle / capacity:.0%} idle, "
        f"{lost.steal / capacity:.0%} stolen, slave {lost.own * 1000:.0f} ms)"
    )


def overrun_verdict(
    late_s: float, bound_s: float, state: FsmState, cause: str = ""
) -> Verdict | None:
    """A tick that ran ``late_s`` after its deadline: a FAULT only while the instrument moves."""
    if late_s <= bound_s or state is not FsmState.TELEOP:
        return None
    return Verdict(
        FaultCause.LOOP_OVERRUN,
        f"the slave stalled: a cycle ran {late_s * 1000:.1f} ms late "
        f"(bound {bound_s * 1000:g} ms)" + (f": {cause}" if cause else ""),
    )
