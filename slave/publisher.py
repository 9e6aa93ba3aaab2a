"""Where the slave's periodic messages are built and put: the loop, or a process of its own.

Telemetry is a function of one :class:`~.telemetry.Snapshot` per tick
(:meth:`~.telemetry.Telemetry.due`), so who runs it is a choice (``flexbridge slave
--publisher``):

* :class:`InLoop`: the loop thread builds and puts them after its tick (the default);
* :class:`InProcess`: the loop writes the snapshot, compactly encoded (about 6 us), into
  shared memory and wakes a process of its own, which builds and puts the messages on a
  Zenoh session of its own; the loop's process then does commands in, frames out, the
  watchdog, and little else. That session is one more peer, which the slave's own session
  does not route for: it reaches the subscribers through a router (``--mode client``),
  which is how many monitors reach a slave anyway.

A thread of the slave's process was tried too and not kept: it builds the same messages
under the same GIL, and an interleaved A/B showed no gain (docs/performance.md).

Neither can hold the loop back: :meth:`Publisher.submit` never waits. A telemetry process
that stops (SIGSTOP, a full pipe) only delays the telemetry, counted in ``skipped``; one
that dies is noticed at the next snapshot (its pipe is broken), said once in the journal,
and the loop publishes from then on itself. The motors, the state machine and the watchdog
never depend on it. The echo of a command applied between ticks, the audit records and the
link's verdict are put by the loop itself, as they are rare or timed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import multiprocessing
import os
import time
import zlib
from multiprocessing import shared_memory
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Protocol

import msgpack

from flexbridge.common.config import ZenohSettings
from flexbridge.common.counters import Counter
from flexbridge.common.kinematics.gripper import GripperPose
from flexbridge.common.messages import BoardStatus, ServoJv
from flexbridge.common.security import Profile
from flexbridge.common.states import FaultCause, FsmState
from flexbridge.slave import fsm
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.control import ControlOutput
from flexbridge.slave.counters import Counters
from flexbridge.slave.estimate import Estimate
from flexbridge.slave.inbox import Arrival
from flexbridge.slave.telemetry import Health, Outbox, Snapshot, Telemetry, Trace

log = logging.getLogger("flexbridge.slave")

PUBLISHERS = ("loop", "process")
"""The names of the publishers (the benchmark's ``--publisher``)."""


class Publisher(Protocol):
    """Builds and puts the periodic messages of each snapshot it is given."""

    def submit(self, snap: Snapshot) -> None:
        """Publish what is due at the snapshot (never waits)."""
        ...

    def close(self) -> None:
        """Stop publishing."""
        ...


def put_due(telemetry: Telemetry, outbox: Outbox, trace: Trace | None, snap: Snapshot) -> None:
    """Build the messages due at ``snap`` and put them (``--trace`` counts measured_js)."""
    measured = telemetry.keys.measured_js
    for key, payload in telemetry.due(snap):
        if outbox.put(key, payload) and trace is not None and key == measured:
            trace.measured_stamps.append(snap.now)


class InLoop:
    """The loop's own thread builds and puts the messages (the default)."""

    def __init__(self, telemetry: Telemetry, outbox: Outbox, trace: Trace | None) -> None:
        """Publish ``telemetry``'s messages through ``outbox``."""
        self._parts = (telemetry, outbox, trace)

    def submit(self, snap: Snapshot) -> None:
        """Build and put now."""
        put_due(*self._parts, snap)

    def close(self) -> None:
        """Nothing to stop."""


# --- the process: the snapshot through shared memory ---

HEADER_BYTES = 24
"""Shared memory layout: the write count (8 bytes, odd while a write is under way), the
payload's length (4 bytes), its CRC-32 (4 bytes), the process's publish errors so far (8
bytes, written by the process only), the payload (msgpack of :func:`snapshot_to_wire`). A
read that a write overlapped, or that saw the stores out of order, fails the count or the
CRC and is dropped: a snapshot is published whole or not at all."""
_ERRORS = slice(16, 24)
SHM_BYTES = 1 << 16


def _arrival(a: Arrival | None) -> list[Any] | None:
    if a is None:
        return None
    c = a.command
    return [a.t, c.seq, c.stamp_mono, c.master, list(c.velocity), c.deadman]


def _arrival_back(x: list[Any] | None) -> Arrival | None:
    if x is None:
        return None
    t, seq, stamp, master, velocity, deadman = x
    command = ServoJv(
        seq=seq, stamp_mono=stamp, master=master, velocity=tuple(velocity), deadman=deadman
    )
    return Arrival(command, t)


_POSE = tuple(GripperPose.__dataclass_fields__)


def snapshot_to_wire(s: Snapshot) -> bytes:
    """A snapshot as compact bytes (plain values only: cheap to write and to read back)."""
    m, o, e, h = s.machine, s.output, s.estimate, s.health
    est = None
    if e is not None:
        jaw = None if e.jaw is None else [getattr(e.jaw, f) for f in _POSE]
        est = [list(e.position), e.travel, e.bend_mismatch_rad, jaw]
    health = None
    if h is not None:
        boards = [[b.address, b.status_flags, b.vin, b.errors] for b in h.boards]
        health = [h.counters, boards, h.period_mean_s, h.period_max_s, h.overruns]
    doc = [
        s.now,
        s.epoch,
        [m.state.value, m.owner, m.fault.value if m.fault else None, m.fault_detail, m.paused],
        s.transitions,
        s.homed,
        list(s.masters),
        _arrival(s.owner_latest),
        _arrival(s.applied_cmd),
        s.scale,
        [o.speeds, list(o.applied), list(o.limited), o.duty],
        est,
        dict(s.rps),
        dict(s.current_a),
        health,
    ]
    packed: bytes = msgpack.packb(doc)
    return packed


def snapshot_from_wire(data: bytes) -> Snapshot:
    """The snapshot :func:`snapshot_to_wire` wrote."""
    now, epoch, m, transitions, homed, masters, owner, applied, scale, o, e, rps, cur, h = (
        msgpack.unpackb(data, strict_map_key=False)
    )
    state, who, fault, detail, paused = m
    machine = fsm.Machine(
        FsmState(state), who, FaultCause(fault) if fault else None, detail, paused
    )
    speeds, applied_v, limited, duty = o
    output = ControlOutput(speeds, tuple(applied_v), tuple(limited), duty)
    estimate = None
    if e is not None:
        position, travel, mismatch, jaw = e
        pose = None if jaw is None else GripperPose(*jaw)
        estimate = Estimate(tuple(position), travel, mismatch, pose)
    health = None
    if h is not None:
        counters, boards, mean, worst, overruns = h
        statuses = tuple(
            BoardStatus(address=a, status_flags=f, vin=v, errors=n) for a, f, v, n in boards
        )
        health = Health(counters, statuses, mean, worst, overruns)
    return Snapshot(  # in the order of snapshot_to_wire
        now, epoch, machine, transitions, homed, tuple(masters), _arrival_back(owner),
        _arrival_back(applied), scale, output, estimate, rps, cur, health,
    )  # fmt: skip


class InProcess:
    """A process of its own builds and puts the messages on a Zenoh session of its own."""

    def __init__(
        self,
        cfg: SlaveConfig,
        settings: ZenohSettings,
        profile: Profile | None,
        *,
        hardware: str,
        slider_limits_m: tuple[float, float],
        fallback: Publisher,
        counters: Counters,
    ) -> None:
        """Start the process; it opens ``settings``' session under ``profile``.

        ``fallback`` publishes once the process is gone (the loop's own publisher); the
        process's publish errors are raised in ``counters`` (the slave's) as it reports them.
        Where the slave runs real-time (``cfg.loop.realtime_priority``), the process runs at
        the priority below it: never ahead of the loop, never behind the machine's other
        programs.
        """
        self._fallback = fallback
        self._gone = False
        self._closed = False
        self._shm = shared_memory.SharedMemory(create=True, size=SHM_BYTES)
        buf = self._shm.buf
        assert buf is not None
        self._buf = buf
        buf[:HEADER_BYTES] = bytes(HEADER_BYTES)
        self._writes = 0
        self._counters = counters
        self._errors_seen = 0
        self._final_cpu: float | None = None
        self.skipped = 0
        """Snapshots too large for the shared memory, or not woken for (the pipe was full)."""
        ctx = multiprocessing.get_context("spawn")
        reader, self._wake = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=_child,
            args=(
                self._shm.name,
                reader,
                cfg,
                settings,
                profile,
                hardware,
                slider_limits_m,
                logging.getLevelName(logging.getLogger("flexbridge").getEffectiveLevel()),
            ),
            name="flexbridge-telemetry",
            daemon=True,
        )
        self._proc.start()
        reader.close()
        log.info("telemetry: process %d publishes the periodic messages", self._proc.pid)
        os.set_blocking(self._wake.fileno(), False)

    def submit(self, snap: Snapshot) -> None:
        """Write the snapshot into shared memory and wake the process (never waits)."""
        if self._closed:
            return
        if self._gone:
            self._fallback.submit(snap)
            return
        self._take_errors()
        data = snapshot_to_wire(snap)
        buf = self._buf
        if len(data) > SHM_BYTES - HEADER_BYTES:
            self.skipped += 1
            return
        self._writes += 1  # odd: a write is under way
        buf[0:8] = self._writes.to_bytes(8, "little")
        buf[8:12] = len(data).to_bytes(4, "little")
        buf[12:16] = zlib.crc32(data).to_bytes(4, "little")
        buf[HEADER_BYTES : HEADER_BYTES + len(data)] = data
        self._writes += 1
        buf[0:8] = self._writes.to_bytes(8, "little")
        try:
            self._wake.send_bytes(b"")
        except BlockingIOError:
            self.skipped += 1  # it is behind: it reads the newest when it wakes
        except OSError:  # its end is closed: it is gone
            self._gone = True
            self._proc.join(timeout=0.1)
            log.error(
                "the telemetry process exited (%s): the loop publishes the telemetry from now on",
                self._proc.exitcode,
            )
            self._fallback.submit(snap)

    def _take_errors(self) -> None:
        """Raise ``publish_errors`` by what the process reported since the last look."""
        n = read_errors(self._buf)
        if n > self._errors_seen:
            self._counters.add(Counter.PUBLISH_ERRORS, n - self._errors_seen)
            self._errors_seen = n

    def cpu_seconds(self) -> float:
        """The process's CPU (user and system) so far, from /proc.

        Once it has stopped, the last figure read before it did.
        """
        if self._final_cpu is not None:
            return self._final_cpu
        try:
            stat = Path(f"/proc/{self._proc.pid}/stat").read_text()
            fields = stat.rsplit(")", 1)[1].split()
        except OSError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        """Stop the process and free the shared memory (again: nothing)."""
        if self._closed:
            return
        self._closed = True
        self._fallback.close()
        if self._final_cpu is None:
            self._final_cpu = self.cpu_seconds()
        with contextlib.suppress(OSError):
            self._wake.close()
        self._proc.join(timeout=3.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=3.0)
        self._take_errors()
        self._buf.release()
        self._shm.close()
        with contextlib.suppress(FileNotFoundError):
            self._shm.unlink()


def read_newest(buf: memoryview, last: int) -> tuple[int, bytes | None]:
    """The newest snapshot's bytes, if one was written since ``last`` and read whole."""
    for _ in range(3):
        before = int.from_bytes(buf[0:8], "little")
        if before == last or before % 2:
            time.sleep(0.0002)
            continue
        n = min(int.from_bytes(buf[8:12], "little"), len(buf) - HEADER_BYTES)
        crc = int.from_bytes(buf[12:16], "little")
        data = bytes(buf[HEADER_BYTES : HEADER_BYTES + n])
        # the count says no write overlapped the copy; the CRC says so whatever order the
        # other core saw the stores in (a weakly ordered CPU, the Pi's)
        if int.from_bytes(buf[0:8], "little") == before and zlib.crc32(data) == crc:
            return before, data
    return last, None


def read_errors(buf: memoryview) -> int:
    """The publish errors the process has reported (read until two reads agree)."""
    n = int.from_bytes(buf[_ERRORS], "little")
    for _ in range(3):
        again = int.from_bytes(buf[_ERRORS], "little")
        if again == n:
            return n
        n = again
    return 0  # still changing under the reader: the next look takes it


def write_errors(buf: memoryview, n: int) -> None:
    """Report ``n`` publish errors so far (the process's side)."""
    buf[_ERRORS] = n.to_bytes(8, "little")


def _child(  # noqa: PLR0917 - the process's whole configuration, pickled
    shm_name: str,
    wake: Connection,
    cfg: SlaveConfig,
    settings: ZenohSettings,
    profile: Profile | None,
    hardware: str,
    slider_limits_m: tuple[float, float],
    log_level: str,
) -> None:
    """The telemetry process: wait, read the newest snapshot, build and put its messages.

    Its publish errors (a message that could not be encoded or put, a snapshot that failed)
    go back through the shared memory, for the slave's own ``publish_errors``.
    """
    from flexbridge.common.logs import setup_logging  # noqa: PLC0415
    from flexbridge.common.realtime import make_realtime  # noqa: PLC0415

    setup_logging(log_level)  # as the slave logs: its journal, its level
    from flexbridge.common.session import open_session, payload_encoding, state_qos  # noqa: PLC0415

    shm = shared_memory.SharedMemory(name=shm_name)
    # one more peer beside the slave's session: it listens nowhere (its role's rule, in
    # peer mode too), and reaches the subscribers through the router (or the slave's
    # endpoint) the slave connects to
    settings = dataclasses.replace(settings, listen=(), connect=settings.connect or settings.listen)
    counters = Counters()
    telemetry = Telemetry(cfg, counters, hardware=hardware, slider_limits_m=slider_limits_m)
    outbox = Outbox(counters, None)
    last = failures = reported = 0
    try:
        with open_session(settings, "telemetry", profile) as session:
            outbox.open(
                {
                    key: session.declare_publisher(
                        key, encoding=payload_encoding(cls), **state_qos()
                    )
                    for key, cls in telemetry.published_keys().items()
                }
            )
            priority = cfg.loop.realtime_priority
            if priority > 0:  # every thread, the session's too: they exist now
                outcome = make_realtime(max(1, priority - 1))
                (log.info if outcome.granted else log.warning)(
                    "telemetry process: %s", outcome.describe()
                )
            while True:
                try:
                    wake.recv_bytes()
                    while wake.poll():  # woken more than once: the newest snapshot is enough
                        wake.recv_bytes()
                except (EOFError, OSError):
                    return  # the slave closed its end: it stopped
                buf = shm.buf
                assert buf is not None
                last, data = read_newest(buf, last)
                if data is None:
                    continue
                try:
                    put_due(telemetry, outbox, None, snapshot_from_wire(data))
                except Exception:  # whole by its CRC: a failure here is a defect, said
                    failures += 1
                    if failures == 1 or failures % 1000 == 0:
                        log.exception("telemetry process: a snapshot failed (%d so far)", failures)
                errors = counters[Counter.PUBLISH_ERRORS] + failures
                if errors != reported:
                    write_errors(buf, errors)
                    reported = errors
    finally:
        shm.close()
