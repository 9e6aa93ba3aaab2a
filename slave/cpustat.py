"""The machine's CPU accounting (``/proc/stat``), to tell who took the time a late tick lost.

A tick that runs late lost the time to someone: other programs (the CPUs were busy), the
hypervisor (steal), or nobody on this machine (the CPUs were idle while the late thread
was due: the host held the whole virtual machine back). :class:`CpuClock` reads the
machine's totals in a few microseconds (one ``pread`` of a kept descriptor), so the loop
can sample every tick and explain a late one; :func:`flexbridge.slave.stall.stall_cause`
turns two samples into words.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


@dataclass(frozen=True, slots=True)
class CpuTimes:
    """CPU seconds summed over every CPU, and this process's own.

    Attributes:
        busy: user, nice, system, irq and softirq time of every process.
        idle: idle and iowait time.
        steal: time the hypervisor ran something else on this machine's CPUs.
        own: this process's CPU time (every thread).
    """

    busy: float
    idle: float
    steal: float
    own: float

    def __sub__(self, other: CpuTimes) -> CpuTimes:
        """The time between two samples."""
        return CpuTimes(
            self.busy - other.busy,
            self.idle - other.idle,
            self.steal - other.steal,
            self.own - other.own,
        )


class CpuClock:
    """Samples of the machine's CPU accounting; :meth:`sample` is None where there is none."""

    def __init__(self, path: str = "/proc/stat") -> None:
        """Open ``path`` once (no ``/proc``: every sample is None)."""
        try:
            self._fd: int | None = os.open(path, os.O_RDONLY)
        except OSError:
            self._fd = None
        self.cpus = os.cpu_count() or 1

    def sample(self) -> CpuTimes | None:
        """The totals now."""
        if self._fd is None:
            return None
        try:
            data = os.pread(self._fd, 512, 0)
            fields = [int(x) for x in data[: data.index(b"\n")].split()[1:9]]
        except (OSError, ValueError):
            return None
        if len(fields) < 8:
            return None
        user, nice, system, idle, iowait, irq, softirq, steal = fields
        return CpuTimes(
            busy=(user + nice + system + irq + softirq) * TICK_S,
            idle=(idle + iowait) * TICK_S,
            steal=steal * TICK_S,
            own=time.process_time(),
        )

    def close(self) -> None:
        """Close the descriptor."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
