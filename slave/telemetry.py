"""Telemetry: the slave's messages, built from one value per tick, and when each is due.

The node hands :class:`Telemetry` a :class:`Snapshot` (the machine, the owner's latest
command, the estimate, the control output, the currents, and when diagnostics are due the
counters, the boards and the loop's timing); it returns the messages due, encoded, and
keeps every sequence number. It is the one place the slave's publications are built:
operating_state on every change and at ``publish.state_rate_hz``; teleop on every change;
setpoint_js, measured_js, jaw/measured_js and jaw/scissor at ``publish.telemetry_rate_hz``
(and setpoint_js at once for a command applied between ticks, the master's round trip);
diagnostics at ``publish.diagnostics_rate_hz``; the link's verdict and each state
command's audit record. (link/ping is the prober's: its seq is the key a pong is matched
by.) Every publication goes through the :class:`Outbox`, which counts a failure once and
never lets it stop the loop. The loop's timing (:class:`LoopStats`) and ``--trace``
(:class:`Trace`) are kept here too.
"""

from __future__ import annotations

import collections
import logging
import platform
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from flexbridge.common import __version__
from flexbridge.common.config import to_dict
from flexbridge.common.counters import Counter
from flexbridge.common.errors import ProtocolError
from flexbridge.common.messages import (
    STATE_PAYLOADS,
    AuditEntry,
    BoardStatus,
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
from flexbridge.slave import fsm
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.control import ControlOutput
from flexbridge.slave.counters import Counters
from flexbridge.slave.estimate import (
    Estimate,
    efforts,
    grasp_force_n,
    jaw_rate,
    joint_velocities,
)
from flexbridge.slave.inbox import Arrival
from flexbridge.slave.link import LinkVerdict
from flexbridge.slave.supervisor import AuditRecord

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
    publisher_cpu: Callable[[], float] = lambda: 0.0
    """CPU seconds a telemetry process of its own has used (``publisher_cpu_s``)."""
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
            "publisher_cpu_s": self.publisher_cpu(),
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

    def window(self) -> tuple[float, float]:
        """(mean, worst) period since the last call, in seconds; starts a new window."""
        periods = self.periods
        mean = sum(periods) / len(periods) if periods else 0.0
        worst = max(periods) if periods else 0.0
        periods.clear()
        return mean, worst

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

    def __init__(self, counters: Counters, trace: Trace | None) -> None:
        """An outbox with no publisher yet; a failure raises ``publish_errors``."""
        self._count = counters.add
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
            self._count(Counter.PUBLISH_ERRORS)
            log.exception("publishing %s failed", key)
            return False
        if self._trace is not None:
            self._trace.published[key] += 1
        return True


class Health(NamedTuple):
    """What diagnostics reports: taken only when they are due.

    Attributes:
        counters: every diagnostics counter, by its wire name.
        boards: every board's status.
        period_mean_s: the loop's mean period since the last report.
        period_max_s: its longest.
        overruns: late ticks since start.
    """

    counters: dict[str, int]
    boards: tuple[BoardStatus, ...]
    period_mean_s: float
    period_max_s: float
    overruns: int


class Snapshot(NamedTuple):
    """The slave at one instant, as its messages report it (immutable, cheap to make).

    Attributes:
        now: the loop clock (every message's ``stamp_mono``).
        epoch: the wall clock (``stamp_epoch``).
        machine: the state machine.
        transitions: how many times it changed since start (a change is published at once).
        homed: INIT's pose is the reference.
        masters: the live masters, sorted.
        owner_latest: in TELEOP, the owner's newest valid command.
        applied_cmd: in TELEOP, the owner's command applied now.
        scale: the motion scale in force.
        output: the control law's last output.
        estimate: the encoders' estimate (None before INIT read them).
        rps: each motor's measured shaft speed.
        current_a: each motor's current, where it is read.
        health: the diagnostics' part, when they are due (None otherwise).
    """

    now: float
    epoch: float
    machine: fsm.Machine
    transitions: int
    homed: bool
    masters: tuple[str, ...]
    owner_latest: Arrival | None
    applied_cmd: Arrival | None
    scale: float
    output: ControlOutput
    estimate: Estimate | None
    rps: Mapping[str, float]
    current_a: Mapping[str, float]
    health: Health | None = None


class TeleopView(NamedTuple):
    """What ``teleop`` says of the owner (its fields are the message's)."""

    master: str | None
    operator_present: bool
    following: bool
    scale: float


class Telemetry:
    """The slave's messages, from one :class:`Snapshot` each, and when each is due."""

    def __init__(
        self,
        cfg: SlaveConfig,
        counters: Counters,
        *,
        hardware: str,
        slider_limits_m: tuple[float, float],
    ) -> None:
        """Telemetry by ``cfg``; an encoding failure raises ``publish_errors``."""
        self.cfg = cfg
        self.keys = cfg.instrument.keys
        self._count = counters.add
        self.hardware = hardware
        self.slider_limits_m = slider_limits_m
        self.timeout_s = cfg.watchdog.command_timeout_ms / 1000.0
        self.scale_bounds = (cfg.teleop.scale_min, cfg.teleop.scale_max)
        self._motors = dict(cfg.motors.enabled())
        self._seqs: dict[type[Message], int] = {}
        self._last_state_pub = -1e9
        self._last_telemetry = -1e9
        self._last_diag = -1e9
        self._published_transitions = -1
        self._teleop_last: TeleopView | None = None
        self._info: bytes | None = None
        self._firmware: dict[int, object] = {}

    def published_keys(self) -> dict[str, type[Message]]:
        """Every key the slave publishes on, and its message type."""
        k = self.keys
        state = {f"{k.base}/{cls.KEY}": cls for cls in STATE_PAYLOADS}
        return {**state, k.link_quality("slave"): LinkQuality}

    # --- the messages, one per function ---

    def _numbered(self, cls: type[Message], now: float, epoch: float) -> dict[str, Any]:
        """The stamps of one ``cls`` message and its seq: the next of that type's own count."""
        seq = self._seqs[cls] = self._seqs.get(cls, 0) + 1
        return {"stamp_mono": now, "stamp_epoch": epoch, "seq": seq}

    def operating_state(self, snap: Snapshot) -> OperatingState:
        """The operating_state message."""
        m = snap.machine
        crtk, busy = crtk_view(m.state, paused=m.paused)
        return OperatingState(
            **self._numbered(OperatingState, snap.now, snap.epoch),
            state=crtk,
            is_homed=snap.homed,
            is_busy=busy,
            fsm_state=m.state,
            fault=m.fault,
            fault_detail=m.fault_detail[:200],
            owner=m.owner,
            masters=snap.masters[:32],
        )

    def teleop_view(self, snap: Snapshot) -> TeleopView:
        """What ``teleop`` reports of the owner, the operator and the scale.

        The operator is present while the owner's latest command, within the command
        timeout, holds the deadman; the instrument follows while, besides, it is in TELEOP
        and not paused.
        """
        m = snap.machine
        owner = m.owner if m.state is FsmState.TELEOP else None
        latest = snap.owner_latest if owner else None
        present = (
            latest is not None and latest.command.deadman and snap.now - latest.t <= self.timeout_s
        )
        return TeleopView(owner, present, present and not m.paused, snap.scale)

    def teleop(self, snap: Snapshot, view: TeleopView | None = None) -> Teleop:
        """The teleop message (of ``view``, when :meth:`teleop_view` made it already)."""
        lo, hi = self.scale_bounds
        told = (view if view is not None else self.teleop_view(snap))._asdict()
        return Teleop(
            **self._numbered(Teleop, snap.now, snap.epoch), **told, scale_min=lo, scale_max=hi
        )

    def setpoint(self, snap: Snapshot) -> SetpointJs:
        """The velocities applied, with the applied command's seq, stamp and master.

        Outside TELEOP no command is applied: seq, cmd_stamp_mono and master are then None.
        """
        teleop = snap.machine.state is FsmState.TELEOP
        last = snap.applied_cmd
        cmd = last.command if teleop and last is not None else None
        return SetpointJs(
            stamp_mono=snap.now,
            stamp_epoch=snap.epoch,
            name=JOINT_NAMES,
            velocity=snap.output.applied,
            limited=snap.output.limited,
            seq=cmd.seq if cmd else None,
            cmd_stamp_mono=cmd.stamp_mono if cmd else None,
            master=cmd.master if cmd else None,
        )

    def messages(self, snap: Snapshot) -> list[tuple[str, bytes]]:
        """setpoint_js (first), measured_js, jaw/measured_js and jaw/scissor."""
        out: list[tuple[str, bytes]] = [(self.keys.setpoint_js, self.setpoint(snap).encode())]
        est = snap.estimate
        if est is None:
            return out
        now, epoch, c = snap.now, snap.epoch, self.cfg
        duty = snap.output.duty
        velocity = joint_velocities(snap.rps, c.motors, est.position[0], c.bending.geometry)
        effort = efforts(snap.current_a, duty, c.motors, c.bending.geometry)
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
            self._count(Counter.PUBLISH_ERRORS)
        if est.jaw is None:
            return out
        current = snap.current_a.get("gripper")
        force = None
        if current is not None:
            gripper = self._motors["gripper"]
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
            self._count(Counter.PUBLISH_ERRORS)
        return out

    def diagnostics(self, snap: Snapshot) -> Diagnostics:
        """The diagnostics message (the snapshot must hold its :class:`Health`).

        Raises:
            ValueError: the snapshot was taken without its health.
        """
        h = snap.health
        if h is None:
            raise ValueError("a diagnostics report needs a snapshot taken with its health")
        log.debug(
            "loop: period mean %.2f ms, max %.2f ms, overruns %d; nonzero counters %s",
            h.period_mean_s * 1000,
            h.period_max_s * 1000,
            h.overruns,
            {k: v for k, v in h.counters.items() if v},
        )
        return Diagnostics(
            stamp_mono=snap.now,
            stamp_epoch=snap.epoch,
            loop_rate_hz=self.cfg.loop.rate_hz,
            loop_period_mean_ms=min(h.period_mean_s * 1000, 60_000.0),
            loop_period_max_ms=min(h.period_max_s * 1000, 60_000.0),
            loop_overruns=h.overruns,
            counters=h.counters,
            boards=h.boards,
        )

    def link_quality(
        self, now: float, epoch: float, peer: str | None, v: LinkVerdict
    ) -> tuple[str, bytes]:
        """The slave's verdict on the followed master's link (link/quality/slave)."""
        msg = LinkQuality(
            **self._numbered(LinkQuality, now, epoch),
            observer="slave",
            peer=peer,
            window_s=self.cfg.link.window_s,
            **v.stats.fields(),
            loss=v.loss,
            speed_scale=v.scale,
            reason=v.reason,
        )
        return self.keys.link_quality("slave"), msg.encode()

    def audit(self, record: AuditRecord, epoch: float) -> tuple[str, bytes] | None:
        """A state command's audit entry (diagnostics/audit); None when it cannot be encoded."""
        entry = AuditEntry(
            **self._numbered(AuditEntry, record.stamp_mono, epoch),
            command=record.command,
            sender=record.sender,
            identity=record.identity,
            accepted=record.accepted,
            fsm_state=record.fsm_state,
            reason=record.reason[:256],
        )
        try:
            return self.keys.audit, entry.encode()
        except ProtocolError:
            self._count(Counter.PUBLISH_ERRORS)
            return None

    def info(self, firmware: Mapping[int, object]) -> Info:
        """The reply of the info queryable; ``firmware``: each board's, by address."""
        c = self.cfg
        lower, upper = self.slider_limits_m
        return Info(
            instrument=c.instrument.id,
            software={
                "flexbridge": __version__,
                "python": platform.python_version(),
                "hardware": self.hardware,
                "firmware": {f"0x{a:02X}": str(f) if f else None for a, f in firmware.items()},
            },
            config=to_dict(c),
            model={
                "gripper": to_dict(c.gripper.geometry),
                "bending": to_dict(c.bending.geometry),
                "body": to_dict(c.body),
                "slider_limits_m": [lower, upper],
            },
        )

    def refresh_info(self, firmware: Mapping[int, object]) -> None:
        """Encode the info reply again (after INIT), so that a query is answered at once."""
        self._firmware = dict(firmware)
        try:
            self._info = self.info(firmware).encode()
        except ProtocolError:
            self._info = None

    def info_payload(self) -> bytes:
        """The info reply's bytes, encoded at INIT (a query is answered at once).

        Raises:
            ProtocolError: it could not be encoded.
        """
        info = self._info
        if info is None:
            info = self.info(self._firmware).encode()
        return info

    # --- when each is due ---

    def diagnostics_due(self, now: float) -> bool:
        """Whether :meth:`due` at ``now`` reports diagnostics (take the health then)."""
        return now - self._last_diag >= 1.0 / self.cfg.publish.diagnostics_rate_hz

    def echo(self, snap: Snapshot) -> tuple[str, bytes]:
        """setpoint_js at once, for a command just applied (the master's round trip)."""
        return self.keys.setpoint_js, self.setpoint(snap).encode()

    def due(self, snap: Snapshot) -> list[tuple[str, bytes]]:
        """The messages due at the snapshot's time.

        operating_state, teleop, the telemetry, diagnostics: in that order.
        """
        k, rates, now = self.keys, self.cfg.publish, snap.now
        out: list[tuple[str, bytes]] = []
        view = self.teleop_view(snap)
        periodic = now - self._last_state_pub >= 1.0 / rates.state_rate_hz
        if snap.transitions != self._published_transitions or periodic:
            out.append((k.operating_state, self.operating_state(snap).encode()))
            self._last_state_pub = now
            self._published_transitions = snap.transitions
        if periodic or view != self._teleop_last:
            out.append((k.teleop, self.teleop(snap, view).encode()))
            self._teleop_last = view
        if now - self._last_telemetry >= 1.0 / rates.telemetry_rate_hz - 1e-4:
            out.extend(self.messages(snap))
            self._last_telemetry = now
        if snap.health is not None and self.diagnostics_due(now):
            out.append((k.diagnostics, self.diagnostics(snap).encode()))
            self._last_diag = now
        return out
