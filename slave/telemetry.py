"""Telemetry: the slave's messages, when each is due, and the one outbox they leave by.

operating_state on every change and at ``publish.state_rate_hz``; setpoint_js,
measured_js, jaw/measured_js and jaw/scissor at ``publish.telemetry_rate_hz`` (and
setpoint_js at once for a command applied between ticks, the master's round trip);
diagnostics at ``publish.diagnostics_rate_hz``. Every publication goes through the
:class:`Outbox`, which counts a failure once and never lets it stop the loop. The loop's
timing (:class:`LoopStats`) and ``--trace`` (:class:`Trace`) are kept here too.
"""

from __future__ import annotations

import collections
import logging
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from flexbridge.common import __version__
from flexbridge.common.config import to_dict
from flexbridge.common.errors import ProtocolError
from flexbridge.common.messages import (
    STATE_PAYLOADS,
    Diagnostics,
    Info,
    JawMeasuredJs,
    JawScissor,
    LinkQuality,
    MeasuredJs,
    Message,
    OperatingState,
    SetpointJs,
    Teleop,
)
from flexbridge.common.states import JAW_NAME, JOINT_NAMES, FsmState, crtk_view
from flexbridge.slave.estimate import efforts, grasp_force_n, jaw_rate, joint_velocities

if TYPE_CHECKING:  # the slave owns its telemetry; the type is only annotated here
    from flexbridge.slave.node import Slave

log = logging.getLogger("flexbridge.slave")

STALL_MEMORY_S = 2.0
"""How long the slave remembers its worst late tick, to explain a board timeout."""


@dataclass
class Trace:
    """What ``flexbridge slave --trace FILE`` writes on exit (for the benchmarks)."""

    periods: list[float] = field(default_factory=list)
    published: collections.Counter[str] = field(default_factory=collections.Counter)
    measured_stamps: list[float] = field(default_factory=list)
    """``stamp_mono`` of every measured_js published: what an observer should have heard."""
    commands: list[tuple[float, float, float, int, int]] = field(default_factory=list)
    """(command stamp, arrival, applied, frames sent, seq) for each owner command applied:
    applied is when its frame was written where it changed a speed (frames > 0), when the
    drive found nothing to change otherwise (the board already has its speeds). Kept only
    under ``--trace``: a slave that runs for hours keeps none (about 190 bytes each)."""
    simulation_cpu: Callable[[], float] = lambda: 0.0
    """CPU seconds the simulated bench has used (in this process), excluded from ``cpu_s``."""
    _start: tuple[float, float, float] | None = None

    def loop_started(self) -> None:
        """Start the CPU window here: start-up (imports, INIT, the first collection) is out."""
        self._start = (time.monotonic(), time.process_time(), self.simulation_cpu())

    def document(self) -> dict[str, Any]:
        """The JSON document: periods, per-command latency, publications, CPU.

        ``cpu_s`` is the process's CPU (every thread: the loop, Zenoh's callbacks and its
        runtime) from the loop's start to now, less the simulated bench's; ``wall_s`` is
        the same window's length.
        """
        wall, cpu, sim = self._start or (time.monotonic(), time.process_time(), 0.0)
        sim_s = self.simulation_cpu() - sim
        return {
            "periods_s": self.periods,
            "commands": [list(x) for x in self.commands],
            "published": dict(self.published),
            "measured_stamps": self.measured_stamps,
            "cpu_s": time.process_time() - cpu - sim_s,
            "simulation_cpu_s": sim_s,
            "wall_s": time.monotonic() - wall,
        }


@dataclass
class LoopStats:
    """Loop timing since the last diagnostics report, and since start."""

    periods: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=100_000)
    )
    overruns: int = 0
    worst_late: tuple[float, float] | None = None
    """(when, how late) of the worst late tick in the last ``STALL_MEMORY_S``."""

    def late(self, now: float, late_s: float) -> None:
        """Remember a late tick."""
        w = self.worst_late
        if w is None or now - w[0] > STALL_MEMORY_S or late_s >= w[1]:
            self.worst_late = (now, late_s)

    def last_stall(self, now: float) -> tuple[float, float] | None:
        """(seconds ago, seconds late) of the worst recent late tick, if any."""
        w = self.worst_late
        if w is None or now - w[0] > STALL_MEMORY_S:
            return None
        return now - w[0], w[1]


class Outbox:
    """The slave's publishers, and the one place a failed publication is counted.

    A publication must never stop the loop: :meth:`put` logs a failure, raises
    ``publish_errors`` and returns False. Nothing is published before :meth:`open` (the
    slave is not attached to a session) nor after :meth:`close`.
    """

    def __init__(self, count: Callable[[str], None], trace: Trace | None) -> None:
        """An outbox with no publisher yet; ``count`` raises a diagnostics counter."""
        self._count = count
        self._trace = trace
        self._publishers: dict[str, Any] = {}

    @property
    def is_open(self) -> bool:
        """Whether the publishers are declared."""
        return bool(self._publishers)

    def open(self, publishers: dict[str, Any]) -> None:
        """Publish through ``publishers`` (key -> a Zenoh publisher) from now on."""
        self._publishers = dict(publishers)

    def close(self) -> None:
        """Publish nothing from now on."""
        self._publishers = {}

    def put(self, key: str, payload: bytes) -> bool:
        """Publish ``payload`` on ``key``; False when it failed (counted) or nothing is open."""
        pub = self._publishers.get(key)
        if pub is None:
            return False
        try:
            pub.put(payload)
        except Exception:  # a publication must never stop the loop
            self._count("publish_errors")
            log.exception("publishing %s failed", key)
            return False
        if self._trace is not None:
            self._trace.published[key] += 1
        return True


class Telemetry:
    """The slave's messages, built from its parts, and when each is due."""

    def __init__(self, slave: Slave) -> None:
        """Telemetry of ``slave`` (read, never changed, but for the sequence numbers)."""
        self.slave = slave
        self.cfg = slave.cfg
        self.keys = slave.keys
        self.wall_clock = slave.wall_clock
        self._state_seq = 0
        self._last_state_pub = -1e9
        self._last_telemetry = -1e9
        self._last_diag = -1e9
        self.changed = True
        """The state changed since operating_state was last published: publish it now."""
        self._info: bytes | None = None
        self._teleop_seq = 0
        self._teleop_last: tuple[object, ...] | None = None

    def published_keys(self) -> dict[str, type[Message]]:
        """Every key the slave publishes on, and its message type."""
        k = self.keys
        state = {f"{k.base}/{cls.KEY}": cls for cls in STATE_PAYLOADS}
        return {**state, k.link_quality("slave"): LinkQuality}

    def operating_state(self, now: float) -> OperatingState:
        """The operating_state message for now."""
        s = self.slave
        m = s.supervisor.machine
        crtk, busy = crtk_view(m.state, paused=m.paused)
        self._state_seq += 1
        return OperatingState(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            seq=self._state_seq,
            state=crtk,
            is_homed=s.supervisor.homed,
            is_busy=busy,
            fsm_state=m.state,
            fault=m.fault,
            fault_detail=m.fault_detail[:200],
            owner=m.owner,
            masters=s.inbox.alive_masters()[:32],
        )

    def teleop_view(self, now: float) -> tuple[str | None, bool, bool, float]:
        """(owner, operator present, following, scale): what ``teleop`` reports now.

        The operator is present while the owner's latest command, within the command
        timeout, holds the deadman; the instrument follows while, besides, it is in TELEOP
        and not paused.
        """
        s = self.slave
        m = s.supervisor.machine
        owner = m.owner if m.state is FsmState.TELEOP else None
        latest = s.inbox.latest(owner) if owner else None
        present = (
            latest is not None
            and latest.command.deadman
            and now - latest.t <= s.supervisor.timeout_s
        )
        return owner, present, present and not m.paused, s.drive.scale

    def teleop(self, now: float) -> Teleop:
        """The teleop message for now."""
        owner, present, following, scale = self.teleop_view(now)
        lo, hi = self.slave.drive.scale_bounds
        self._teleop_seq += 1
        return Teleop(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            seq=self._teleop_seq,
            master=owner,
            operator_present=present,
            following=following,
            scale=scale,
            scale_min=lo,
            scale_max=hi,
        )

    def setpoint(self, now: float) -> SetpointJs:
        """The velocities applied now, with the applied command's seq, stamp and master.

        Outside TELEOP no command is applied: seq, cmd_stamp_mono and master are then None.
        """
        s = self.slave
        teleop = s.supervisor.machine.state is FsmState.TELEOP
        last = s.drive.last_cmd
        cmd = last.command if teleop and last is not None else None
        return SetpointJs(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            name=JOINT_NAMES,
            velocity=s.drive.output.applied,
            limited=s.drive.output.limited,
            seq=cmd.seq if cmd else None,
            cmd_stamp_mono=cmd.stamp_mono if cmd else None,
            master=cmd.master if cmd else None,
        )

    def messages(self, now: float) -> list[tuple[str, bytes]]:
        """setpoint_js (first), measured_js, jaw/measured_js and jaw/scissor for now."""
        s = self.slave
        out: list[tuple[str, bytes]] = [(self.keys.setpoint_js, self.setpoint(now).encode())]
        est = s.sensing.est
        if est is None:
            return out
        epoch = self.wall_clock()
        c = self.cfg
        duty = s.drive.output.duty
        velocity = joint_velocities(s.sensing.rps, c.motors, est.position[0], c.bending.geometry)
        effort = efforts(s.bank.current_a, duty, c.motors, c.bending.geometry)
        try:
            measured = MeasuredJs(
                stamp_mono=now,
                stamp_epoch=epoch,
                name=JOINT_NAMES,
                position=est.position,
                velocity=velocity,
                effort=effort,
            )
            out.append((self.keys.measured_js, measured.encode()))
        except ProtocolError:
            s.inbox.count("publish_errors")
        if est.jaw is None:
            return out
        current = s.bank.current_a.get("gripper")
        force = None
        if current is not None:
            gripper = s.bank.motors["gripper"]
            force = grasp_force_n(current, duty.get("gripper", 0.0) < 0, est.jaw, gripper)
        rate = jaw_rate(est.jaw, velocity[2] if velocity else None, c.gripper.geometry)
        try:
            jaw = JawMeasuredJs(
                stamp_mono=now,
                stamp_epoch=epoch,
                name=(JAW_NAME,),
                position=(est.jaw.theta_total_rad,),
                velocity=() if rate is None else (rate,),
                effort=() if force is None else (force,),
            )
            out.append((self.keys.jaw_measured_js, jaw.encode()))
            scissor = JawScissor(
                stamp_mono=now,
                stamp_epoch=epoch,
                delta_l=est.jaw.delta_l_mm / 1000.0,
                theta_total=est.jaw.theta_total_rad,
                theta_jaw=est.jaw.theta_jaw_rad,
                width=est.jaw.width_mm / 1000.0,
                grasp_force=force,
            )
            out.append((self.keys.jaw_scissor, scissor.encode()))
        except ProtocolError:
            s.inbox.count("publish_errors")
        return out

    def diagnostics(self, now: float) -> Diagnostics:
        """The diagnostics message for now (resets the period window)."""
        s = self.slave
        stats = s.stats
        periods = stats.periods
        mean = sum(periods) / len(periods) if periods else 0.0
        worst = max(periods) if periods else 0.0
        periods.clear()
        counters = s.inbox.snapshot_counters()
        counters["i2c_errors"] = max(counters["i2c_errors"], s.bank.errors())
        counters["encoder_edges_missed"] = s.encoders.errors()
        log.debug(
            "loop: period mean %.2f ms, max %.2f ms, overruns %d; nonzero counters %s",
            mean * 1000,
            worst * 1000,
            stats.overruns,
            {k: v for k, v in counters.items() if v},
        )
        return Diagnostics(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            loop_rate_hz=self.cfg.loop.rate_hz,
            loop_period_mean_ms=min(mean * 1000, 60_000.0),
            loop_period_max_ms=min(worst * 1000, 60_000.0),
            loop_overruns=stats.overruns,
            counters=counters,
            boards=s.bank.statuses(),
        )

    def info(self) -> Info:
        """The reply of the info queryable."""
        s = self.slave
        c = self.cfg
        limits = s.drive.limits
        return Info(
            instrument=c.instrument.id,
            software={
                "flexbridge": __version__,
                "python": platform.python_version(),
                "hardware": s.hardware,
                "firmware": {
                    f"0x{a:02X}": str(b.firmware) if b.firmware else None
                    for a, b in s.bank.boards.items()
                },
            },
            config=to_dict(c),
            model={
                "gripper": to_dict(c.gripper.geometry),
                "bending": to_dict(c.bending.geometry),
                "body": to_dict(c.body),
                "slider_limits_m": [limits.lower[2], limits.upper[2]],
            },
        )

    def refresh_info(self) -> None:
        """Encode the info reply again (after INIT), so that a query is answered at once."""
        try:
            self._info = self.info().encode()
        except ProtocolError:
            self._info = None

    def info_payload(self) -> bytes:
        """The info reply's bytes, encoded once per INIT (a query is answered at once)."""
        if self._info is None:
            self._info = self.info().encode()
        return self._info

    def echo(self, now: float) -> None:
        """Publish setpoint_js at once for a command just applied (the master's RTT)."""
        self.slave.outbox.put(self.keys.setpoint_js, self.setpoint(now).encode())

    def publish(self, now: float) -> None:
        """Publish what is due: operating_state, the telemetry, diagnostics."""
        outbox, k, rates = self.slave.outbox, self.keys, self.cfg.publish
        if not outbox.is_open:
            return
        view = self.teleop_view(now)
        periodic = now - self._last_state_pub >= 1.0 / rates.state_rate_hz
        if self.changed or periodic:
            outbox.put(k.operating_state, self.operating_state(now).encode())
            self._last_state_pub = now
            self.changed = False
        if periodic or view != self._teleop_last:
            outbox.put(k.teleop, self.teleop(now).encode())
            self._teleop_last = view
        if now - self._last_telemetry >= 1.0 / rates.telemetry_rate_hz - 1e-4:
            trace = self.slave.trace
            for key, payload in self.messages(now):
                if outbox.put(key, payload) and trace is not None and key == k.measured_js:
                    trace.measured_stamps.append(now)
            self._last_telemetry = now
        if now - self._last_diag >= 1.0 / rates.diagnostics_rate_hz:
            outbox.put(k.diagnostics, self.diagnostics(now).encode())
            self._last_diag = now
