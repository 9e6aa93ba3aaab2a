"""The SpaceMouse as the master sees it: drained every tick, stale values zeroed.

:class:`SpaceMouseInput` owns one device handle (real or simulated) and an opener that
makes a new one. Each :meth:`~SpaceMouseInput.read` waits up to the given timeout for a
report, then drains everything queued (the kernel's ring holds 64 and drops the newest
when full, so an undrained reader loses the release zeros). Each axis group (translation,
rotation) carries the time it was last refreshed; :meth:`~SpaceMouseInput.axes` zeroes a
group older than the staleness time. A read error or an unplug zeroes everything, closes
the handle and retries the open every ``reconnect_s``. Nothing stale leaves the master.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from flexbridge.master.device import HidDevice, report_descriptor
from flexbridge.master.spacemouse import (
    DEFAULT_LOGICAL_MAX,
    READ_SIZE,
    Axes,
    Buttons,
    Motion,
    decode,
    logical_max,
    normalize,
)

log = logging.getLogger("flexbridge.master")

MAX_DRAIN = 256
"""Reports read per call at most (the ring holds 64; this bounds a misbehaving device)."""


@dataclass
class Counters:
    """What the reader has seen."""

    reports: int = 0
    ignored: int = 0
    read_errors: int = 0
    reconnects: int = 0


class SpaceMouseInput:
    """One SpaceMouse, read and kept fresh."""

    def __init__(
        self,
        open_device: Callable[[], HidDevice],
        *,
        staleness_s: float = 0.1,
        reconnect_s: float = 1.0,
        logical_max_override: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """A reader that opens its device with ``open_device`` (now, and after a loss)."""
        self._open = open_device
        self.staleness_s = staleness_s
        self.reconnect_s = reconnect_s
        self._override = logical_max_override
        self._clock = clock
        self.device: HidDevice | None = None
        self.logical_max = logical_max_override or DEFAULT_LOGICAL_MAX
        self.counters = Counters()
        self.problem = ""
        """Why there is no input now ("" while connected)."""
        self._next_open = clock()
        self._translation = (0, 0, 0)
        self._rotation = (0, 0, 0)
        self._t_stamp = self._r_stamp = -1e9
        self.buttons = 0
        self.last_report_t = -1e9

    @property
    def connected(self) -> bool:
        """Whether a device is open."""
        return self.device is not None

    def _reset(self) -> None:
        self._translation = self._rotation = (0, 0, 0)
        self._t_stamp = self._r_stamp = -1e9
        self.buttons = 0

    def _try_open(self, now: float) -> None:
        if now < self._next_open:
            return
        self._next_open = now + self.reconnect_s
        try:
            dev = self._open()
        except (OSError, ValueError, RuntimeError) as e:
            if self.problem != str(e):
                log.warning("no SpaceMouse: %s", e)
            self.problem = str(e)
            return
        except Exception as e:  # DeviceError and friends: say it once, keep trying
            if self.problem != str(e):
                log.warning("no SpaceMouse: %s", e)
            self.problem = str(e)
            return
        self.device = dev
        self._reset()
        if not self._override:
            found = logical_max(report_descriptor(dev) or b"")
            self.logical_max = found or DEFAULT_LOGICAL_MAX
        if self.problem:
            self.counters.reconnects += 1
            log.info("SpaceMouse back")
        self.problem = ""

    def _lost(self, error: Exception) -> None:
        self.counters.read_errors += 1
        self.problem = f"SpaceMouse lost: {error}"
        log.warning("%s; zero until it is back", self.problem)
        if self.device is not None:
            with contextlib.suppress(OSError):
                self.device.close()
        self.device = None
        self._reset()
        self._next_open = self._clock() + self.reconnect_s

    def read(self, timeout_s: float = 0.0) -> int:
        """Wait up to ``timeout_s`` for a report, then drain; the number of reports taken."""
        now = self._clock()
        if self.device is None:
            self._try_open(now)
            if self.device is None:
                return 0
        taken = 0
        timeout_ms = max(0, int(timeout_s * 1000))
        try:
            while taken < MAX_DRAIN:
                data = self.device.read(READ_SIZE, timeout_ms if taken == 0 else 0)
                if not data:
                    break
                self._take(bytes(data), self._clock())
                taken += 1
        except (OSError, ValueError) as e:
            self._lost(e)
        return taken

    def _take(self, data: bytes, now: float) -> None:
        report = decode(data)
        if report is None:
            self.counters.ignored += 1
            return
        self.counters.reports += 1
        self.last_report_t = now
        if isinstance(report, Buttons):
            self.buttons = report.state
            return
        assert isinstance(report, Motion)
        if report.translation is not None:
            self._translation, self._t_stamp = report.translation, now
        if report.rotation is not None:
            self._rotation, self._r_stamp = report.rotation, now

    def axes(self, now: float | None = None) -> Axes:
        """The six normalized axes now; a group older than the staleness time is zero."""
        now = self._clock() if now is None else now
        m = self.logical_max
        t = self._translation if now - self._t_stamp <= self.staleness_s else (0, 0, 0)
        r = self._rotation if now - self._r_stamp <= self.staleness_s else (0, 0, 0)
        return (
            normalize(t[0], m),
            normalize(t[1], m),
            normalize(t[2], m),
            normalize(r[0], m),
            normalize(r[1], m),
            normalize(r[2], m),
        )

    def raw(self) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """The last raw translation and rotation."""
        return self._translation, self._rotation

    def close(self) -> None:
        """Close the device."""
        if self.device is not None:
            self.device.close()
            self.device = None
