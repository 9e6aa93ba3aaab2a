"""Simulated SpaceMice that emit real report bytes: from a script, or from a recording.

Both have hidapi's ``read(size, timeout_ms)`` and ``close()``, so the master cannot tell
them from the device. Like the kernel's hidraw node they keep a ring of 64 reports and,
when it is full, discard the **newest** (docs/master.md, "Reading the device"): a reader that does
not drain loses the release zeros, exactly as on hardware.

A script (TOML) is a device format and a list of segments:

```toml
format = "split"        # or "13-byte"
logical_max = 350
[[segment]]
seconds = 0.5           # at rest
[[segment]]
seconds = 1.0
tz = 0.5                # normalized axes, -1..1; omitted axes are 0
ry = -0.25
buttons = ["left"]      # held during the segment
[[segment]]
seconds = 0.3
unplugged = true        # reads fail and the device cannot be opened
```

While any axis is non-zero a split device sends ID 1 and ID 2 alternately every 8 ms; a
13-byte device sends ID 1 every 16 ms. After the last non-zero sample it sends three
all-zero rounds and goes silent. Button changes send an ID 3 report. After the last
segment the device stays at rest, and the master with it keeps running (publishing
zeros, the deadman released) until it is stopped: the device logs one line when its
script has ended.

A recording (``flexbridge spacemouse record``) is JSON lines ``{"t": s, "data": "hex"}``;
replayed, each report is delivered at its recorded time.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flexbridge.common.errors import ConfigError
from flexbridge.master.spacemouse import AT_REST, AXES, Axes, Format, encode_buttons, encode_motion

log = logging.getLogger("flexbridge.master")

RING = 64
SPLIT_PERIOD_S = 0.008
SIX_PERIOD_S = 0.016
FINAL_ZEROS = 3

Clock = Callable[[], float]


@dataclass(frozen=True, slots=True)
class Segment:
    """A stretch of the script."""

    seconds: float
    axes: Axes = AT_REST
    buttons: int = 0
    unplugged: bool = False


@dataclass(frozen=True, slots=True)
class Script:
    """A device format and its segments."""

    segments: tuple[Segment, ...]
    format: Format = Format.SPLIT
    logical_max: int = 350

    @property
    def seconds(self) -> float:
        """Length of the whole script."""
        return sum(s.seconds for s in self.segments)

    def at(self, t: float) -> Segment:
        """The segment in force at script time ``t`` (rest after the end)."""
        for s in self.segments:
            if t < s.seconds:
                return s
            t -= s.seconds
        return Segment(math.inf)


_BUTTON_BITS = {"left": 0, "right": 1}


def parse_script(text: str, label: str = "<script>") -> Script:  # noqa: PLR0912 - one check per key
    """A script from TOML text.

    Raises:
        ConfigError: not TOML, or a segment that does not make sense (named by index).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{label}: not valid TOML: {e}") from None
    unknown = set(data) - {"format", "logical_max", "segment"}
    if unknown:
        raise ConfigError(
            f"{label}: unknown keys {sorted(unknown)}; valid: format, logical_max, segment"
        )
    try:
        fmt = Format(data.get("format", "split"))
    except ValueError:
        raise ConfigError(
            f"{label}: format = {data.get('format')!r}: must be split or 13-byte"
        ) from None
    lmax = data.get("logical_max", 350)
    if not isinstance(lmax, int) or isinstance(lmax, bool) or not 1 <= lmax <= 32767:
        raise ConfigError(f"{label}: logical_max = {lmax!r}: must be an integer 1..32767")
    segments = []
    raw_segments = data.get("segment", [])
    if not isinstance(raw_segments, list) or not raw_segments:
        raise ConfigError(f"{label}: needs at least one [[segment]]")
    for i, seg in enumerate(raw_segments):
        where = f"{label}: segment {i + 1}"
        extra = set(seg) - {"seconds", "buttons", "unplugged", *AXES}
        if extra:
            raise ConfigError(f"{where}: unknown keys {sorted(extra)}")
        seconds = seg.get("seconds")
        if (
            not isinstance(seconds, int | float)
            or isinstance(seconds, bool)
            or not 0 < seconds <= 3600
        ):
            raise ConfigError(
                f"{where}: seconds = {seconds!r}: must be a number of seconds, 0..3600"
            )
        axes = []
        for a in AXES:
            v = seg.get(a, 0.0)
            if not isinstance(v, int | float) or isinstance(v, bool) or not -1.0 <= v <= 1.0:
                raise ConfigError(f"{where}: {a} = {v!r}: must be a number in [-1, 1]")
            axes.append(float(v))
        state = 0
        for b in seg.get("buttons", []):
            if b not in _BUTTON_BITS:
                raise ConfigError(f"{where}: button {b!r}: must be left or right")
            state |= 1 << _BUTTON_BITS[b]
        unplugged = seg.get("unplugged", False)
        if not isinstance(unplugged, bool):
            raise ConfigError(f"{where}: unplugged = {unplugged!r}: must be true or false")
        segments.append(Segment(float(seconds), tuple(axes), state, unplugged))  # type: ignore[arg-type]
    return Script(tuple(segments), fmt, lmax)


def load_script(path: str | Path) -> Script:
    """A script from a file.

    Raises:
        ConfigError: unreadable, or not a valid script.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the script: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (a TOML session script)") from None
    return parse_script(text, str(path))


class _Ring:
    """The kernel's per-open-file report ring: full means the newest are discarded."""

    def __init__(self) -> None:
        self.reports: collections.deque[bytes] = collections.deque()
        self.dropped = 0

    def push(self, report: bytes) -> None:
        if len(self.reports) >= RING:
            self.dropped += 1
            return
        self.reports.append(report)


class _PlayedDevice:
    """A simulated device that queues reports as ``clock`` reaches them; hidapi's ``read``.

    A subclass says what is due (``_generate``), when the next report is (``_next_due``)
    and whether the device is there (``check``).
    """

    def __init__(self, clock: Clock, sleep: Callable[[float], None]) -> None:
        """Start now (a device plugged in now), with an empty ring."""
        self._clock = clock
        self._sleep = sleep
        self.t0 = clock()
        self._ring = _Ring()

    def _generate(self) -> None:
        raise NotImplementedError

    def _next_due(self) -> float:
        raise NotImplementedError

    def check(self) -> None:
        """Raise as the device would (closed, unplugged); nothing while it is there."""

    @property
    def dropped(self) -> int:
        """Reports discarded because the ring was full."""
        return self._ring.dropped

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        """The oldest queued report, waiting up to ``timeout_ms`` for one."""
        self.check()
        deadline = self._clock() + timeout_ms / 1000.0
        while True:
            self._generate()
            self.check()
            if self._ring.reports:
                return list(self._ring.reports.popleft()[:max_length])
            remaining = deadline - self._clock()
            if remaining <= 0:
                return []
            self._sleep(max(0.0, min(remaining, self._next_due() - self._clock())) + 1e-5)


class UnpluggedError(OSError):
    """The simulated device is not there."""

    def __init__(self) -> None:
        super().__init__(5, "read error: the SpaceMouse is unplugged")


@dataclass
class _Emitter:
    """Turns the script's state at each report slot into report bytes."""

    script: Script
    last_axes: Axes = AT_REST
    zeros_left: int = 0
    buttons: int = 0
    split_phase: int = 0
    out: list[bytes] = field(default_factory=list)

    def slot(self, seg: Segment) -> list[bytes]:
        """The reports of one report slot."""
        out: list[bytes] = []
        if seg.buttons != self.buttons:
            self.buttons = seg.buttons
            out.append(encode_buttons(seg.buttons))
        moving = any(seg.axes)
        if moving:
            self.zeros_left = FINAL_ZEROS
        elif self.zeros_left == 0:
            return out
        reports = encode_motion(
            seg.axes if moving else AT_REST, self.script.format, self.script.logical_max
        )
        if self.script.format is Format.SPLIT:
            out.append(reports[self.split_phase])
            self.split_phase ^= 1
            if not moving and self.split_phase == 0:
                self.zeros_left -= 1
        else:
            out.append(reports[0])
            if not moving:
                self.zeros_left -= 1
        return out


class ScriptedSpaceMouse(_PlayedDevice):
    """A device that plays a :class:`Script` on ``clock`` (real time by default)."""

    def __init__(
        self,
        script: Script,
        clock: Clock = time.monotonic,
        *,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Start the script now (a device plugged in now)."""
        super().__init__(clock, sleep)
        self.script = script
        self._period = SPLIT_PERIOD_S if script.format is Format.SPLIT else SIX_PERIOD_S
        self._next_slot = 0  # index of the next report slot to generate
        self._emitter = _Emitter(script)
        self.closed = False
        self._ended = False

    def plugged(self) -> bool:
        """Whether the device is there now."""
        return not self.script.at(self._clock() - self.t0).unplugged

    def _generate(self) -> None:
        now = self._clock() - self.t0
        if not self._ended and now >= self.script.seconds:
            self._ended = True
            log.info(
                "the simulated SpaceMouse's script ended after %.1f s: the puck rests and the "
                "master keeps running until it is stopped (Ctrl-C)",
                self.script.seconds,
            )
        while self._next_slot * self._period <= now:
            t = self._next_slot * self._period
            self._next_slot += 1
            seg = self.script.at(t)
            if seg.unplugged:
                self._ring.reports.clear()  # an unplug loses what was queued
                self._emitter = _Emitter(self.script)
                continue
            for report in self._emitter.slot(seg):
                self._ring.push(report)

    def check(self) -> None:
        """Raise as the device would: closed, or unplugged."""
        if self.closed:
            raise OSError(9, "read on a closed device")
        if not self.plugged():
            raise UnpluggedError()

    def _next_due(self) -> float:
        return self.t0 + self._next_slot * self._period

    def get_report_descriptor(self) -> list[int]:
        """A descriptor declaring the script's logical range for X..Rz."""
        return list(descriptor(self.script.logical_max))

    def close(self) -> None:
        """Close it (a reopen makes a new handle on the same device)."""
        self.closed = True

    def reopen(self) -> ScriptedSpaceMouse:
        """A fresh handle, as opening the node again gives (fails while unplugged).

        Raises:
            OSError: unplugged.
        """
        if not self.plugged():
            raise UnpluggedError()
        handle = ScriptedSpaceMouse.__new__(ScriptedSpaceMouse)
        handle.__dict__.update(self.__dict__)
        handle._ring = _Ring()  # a new open file starts with an empty ring
        handle._emitter = _Emitter(self.script)
        handle._next_slot = math.ceil((self._clock() - self.t0) / self._period)
        handle.closed = False
        return handle


def descriptor(logical_max: int) -> bytes:
    """A minimal multi-axis report descriptor with +-``logical_max`` on six axes."""
    lo = (-logical_max).to_bytes(2, "little", signed=True)
    hi = logical_max.to_bytes(2, "little", signed=True)
    axes = b"\x05\x01\x09\x30\x09\x31\x09\x32\x16" + lo + b"\x26" + hi + b"\x75\x10\x95\x03\x81\x02"
    rot = b"\x09\x33\x09\x34\x09\x35\x16" + lo + b"\x26" + hi + b"\x75\x10\x95\x03\x81\x02"
    return (
        b"\x05\x01\x09\x08\xa1\x01\xa1\x00\x85\x01"
        + axes
        + b"\xc0\xa1\x00\x85\x02"
        + rot
        + b"\xc0\xc0"
    )


class ReplaySpaceMouse(_PlayedDevice):
    """A device that delivers recorded reports at their recorded times."""

    def __init__(
        self,
        records: list[tuple[float, bytes]],
        clock: Clock = time.monotonic,
        *,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Replay ``records`` ((seconds from start, report bytes), ascending) from now."""
        super().__init__(clock, sleep)
        self.records = records
        self._next = 0

    def _generate(self) -> None:
        now = self._clock() - self.t0
        while self._next < len(self.records) and self.records[self._next][0] <= now:
            self._ring.push(self.records[self._next][1])
            self._next += 1

    def _next_due(self) -> float:
        return self.records[self._next][0] + self.t0 if self._next < len(self.records) else math.inf

    def close(self) -> None:
        """Nothing to release."""


def load_recording(path: str | Path) -> list[tuple[float, bytes]]:
    """A recording's (t, bytes) records.

    Raises:
        ConfigError: unreadable, or a line that is not a record (named by number).
    """
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the recording: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(
            f"{path}: not a text file (a JSON-lines recording from spacemouse record)"
        ) from None
    records: list[tuple[float, bytes]] = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            item: Any = json.loads(line)
            t, data = float(item["t"]), bytes.fromhex(item["data"])
        except (ValueError, KeyError, TypeError):
            raise ConfigError(f'{path}:{n}: not a record {{"t": seconds, "data": "hex"}}') from None
        if records and t < records[-1][0]:
            raise ConfigError(f"{path}:{n}: t = {t} goes back in time")
        records.append((t, data))
    return records
