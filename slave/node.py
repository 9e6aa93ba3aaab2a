"""The slave: the control loop and the Zenoh interface around the pure parts.

The pure parts, each alone and tested alone: the state machine (:mod:`.fsm`), the
safety judgments (:mod:`.watchdog`: command silence, liveliness, stalls, the boards' own
timeout, encoder plausibility, the keep-alive rule), the control law
(:class:`.control.Controller`), the estimate and its physics (:mod:`.estimate`), the
fixed-rate schedule (:mod:`.schedule`). This module measures, carries out and publishes.

Threads:

* Zenoh's callback threads validate what arrives and hand it to the loop through an
  :class:`Inbox` (a one-slot mailbox for the owner's latest ``servo_jv``, a queue of
  typed events: state requests and owner losses). They never wait and never touch the
  hardware: a state request is queued with its Zenoh query and answered by the loop.
* The loop thread (:meth:`Slave.run`) owns the state machine and the hardware. It ticks
  at ``loop.rate_hz`` on an absolute schedule; a command from the owner wakes it at once
  and is applied to the motors without waiting for the next tick.

Each tick: events -> (INIT: the board checks) -> the owner's pending command is taken ->
encoders (stamped with their read time), the estimate, encoder plausibility -> one board
read -> the watchdog -> the control law and motor speeds -> publish. Every failure
becomes a FAULT with a named cause in one place (:meth:`Slave._faults_named`); the
motors are stopped before anything else happens.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import platform
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from flexbridge.common import __version__
from flexbridge.common.config import to_dict
from flexbridge.common.cpustat import CpuClock
from flexbridge.common.errors import (
    BoardCheckError,
    IdentityInUseError,
    MotorBusError,
    ProtocolError,
)
from flexbridge.common.kinematics.gripper import delta_l_for_theta_total
from flexbridge.common.messages import (
    DIAGNOSTICS_COUNTERS,
    JAW_NAME,
    JOINT_NAMES,
    AuditEntry,
    Command,
    Diagnostics,
    FaultCause,
    FsmState,
    Info,
    JawMeasuredJs,
    JawScissor,
    LinkPing,
    LinkPong,
    LinkQuality,
    MeasuredJs,
    Message,
    OperatingState,
    ServoJv,
    SetpointJs,
    StateCommand,
    StateCommandReply,
    crtk_view,
)
from flexbridge.common.realtime import make_realtime, settle_heap
from flexbridge.common.session import command_qos, is_put, payload_encoding, state_qos
from flexbridge.common.systemd import Notifier
from flexbridge.slave import control, fsm, watchdog
from flexbridge.slave.config import ROTATION_ROLES, SlaveConfig
from flexbridge.slave.encoders import EncoderError, EncoderSource
from flexbridge.slave.estimate import (
    Estimate,
    efforts,
    estimate,
    grasp_force_n,
    jaw_rate,
    joint_velocities,
)
from flexbridge.slave.i2c import I2CBus
from flexbridge.slave.link import LinkGuard
from flexbridge.slave.motors import MotorBank, is_nack
from flexbridge.slave.schedule import FixedRate

log = logging.getLogger("flexbridge.slave")

MAX_MASTERS = 32
"""Masters whose latest input the slave tracks; more are dropped and counted. A slot is
held only by a master whose liveliness token is present, and freed when it goes."""
SEQ_RATE_MAX_HZ = 2000.0
"""A master's seq may not run ahead of its own stamps faster than this (plus SEQ_SLACK):
a seq far ahead of the last one is a forgery or a corruption, never a gap in the link."""
SEQ_SLACK = 64
GRASP_DIRECTION = {"gripper": -1}
"""Motors that close on what they hold, and which way: the gripper closes as dL shrinks."""
STALL_MEMORY_S = 2.0
"""How long the slave remembers its worst late tick, to explain a board timeout."""
SILENCE_MEMORY_S = 10.0
"""How long after a command_timeout the slave waits for the master, to say who was silent."""

COUNTERS = DIAGNOSTICS_COUNTERS
"""Every counter in ``diagnostics.counters`` (documented in docs/protocol.md)."""

Vector = tuple[float, float, float, float]
ZERO: Vector = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Arrival:
    """A validated command and when it arrived (loop clock)."""

    command: ServoJv
    t: float


@dataclass(slots=True)
class StateRequest:
    """A state command waiting for the loop; ``respond`` answers its Zenoh query."""

    command: StateCommand
    identity: str | None = None
    """The certificate name the access rules bind to the key it came on (None: no TLS)."""
    reply: Future[StateCommandReply] = field(default_factory=Future)
    respond: Callable[[StateCommandReply | None, str], None] | None = None

    def answer(self, reply: StateCommandReply | None, error: str = "") -> None:
        """Complete the request (``reply`` None: refused with ``error``)."""
        if reply is not None:
            self.reply.set_result(reply)
        else:
            self.reply.set_exception(RuntimeError(error))
        if self.respond is not None:
            try:
                self.respond(reply, error)
            except Exception:  # a query whose asker is gone
                log.debug("could not answer a state_command query", exc_info=True)


@dataclass(frozen=True, slots=True)
class OwnerLost:
    """The owner's liveliness token went away."""

    master: str


@dataclass(frozen=True, slots=True)
class TwinSeen:
    """Another slave declared itself for this instrument."""

    token: str


Event = StateRequest | OwnerLost | TwinSeen


class Inbox:
    """Everything Zenoh's threads hand to the loop; every method is thread-safe and brief."""

    def __init__(self, clock: Callable[[], float], counters: collections.Counter[str]) -> None:
        """An empty inbox; ``counters`` is shared with the loop (guarded by the lock)."""
        self._clock = clock
        self._lock = threading.Lock()
        self.counters = counters
        self.wake = threading.Event()
        self._latest: dict[str, Arrival] = {}
        self._last_seq: dict[str, int] = {}
        self._alive: set[str] = set()
        self._owner: str | None = None
        self._pending: Arrival | None = None
        self._events: collections.deque[Event] = collections.deque()

    def count(self, name: str, n: int = 1) -> None:
        """Raise a counter."""
        with self._lock:
            self.counters[name] += n

    # --- from Zenoh ---

    def on_servo_jv(self, key_id: str | None, payload: bytes) -> None:
        """Validate one servo_jv; keep it as its master's latest, wake the loop for the owner's.

        ``key_id`` is the id the key ends in: a payload that claims another master is refused.
        """
        t = self._clock()
        try:
            cmd = ServoJv.decode(payload)
        except ProtocolError:
            self.count("rejected_malformed")
            return
        with self._lock:
            refused = self._refusal(cmd, key_id)
            if refused:
                self.counters[refused] += 1
                return
            self._last_seq[cmd.master] = cmd.seq
            arrival = Arrival(cmd, t)
            self._latest[cmd.master] = arrival
            if self._owner is None:
                return
            if cmd.master != self._owner:
                self.counters["rejected_not_owner"] += 1
                return
            self._pending = arrival
        self.wake.set()

    def _refusal(self, cmd: ServoJv, key_id: str | None) -> str | None:  # noqa: PLR0911 - one return per rule
        """The counter of the rule ``cmd`` breaks, or None (call with the lock held)."""
        if cmd.master != key_id:
            return "rejected_identity"
        if cmd.master not in self._alive:
            return "rejected_no_token"
        if cmd.master not in self._latest and len(self._latest) >= MAX_MASTERS:
            return "rejected_too_many_masters"
        last = self._last_seq.get(cmd.master)
        if last is None:
            return None
        if cmd.seq <= last:
            return "rejected_stale_seq"
        before = self._latest.get(cmd.master)
        span = max(0.0, cmd.stamp_mono - before.command.stamp_mono) if before else 0.0
        if cmd.seq - last > SEQ_SLACK + span * SEQ_RATE_MAX_HZ:
            return "rejected_seq_jump"
        return None

    def on_liveliness(self, master: str, alive: bool) -> None:
        """A master's token appeared or went away (its slot is freed with it)."""
        with self._lock:
            if alive:
                self._alive.add(master)
                self._last_seq.pop(master, None)  # a new run of that master starts its seq again
            else:
                self._alive.discard(master)
                self._latest.pop(master, None)
                self._last_seq.pop(master, None)
                if master == self._owner:
                    self._events.append(OwnerLost(master))
        log.debug("master %s's liveliness token %s", master, "appeared" if alive else "went away")
        if not alive:
            self.wake.set()

    def on_twin(self, token: str) -> None:
        """Another slave's token for this instrument appeared."""
        with self._lock:
            self.counters["twin_slaves"] += 1
            self._events.append(TwinSeen(token))
        self.wake.set()

    def submit(
        self,
        command: StateCommand,
        respond: Callable[[StateCommandReply | None, str], None] | None = None,
        identity: str | None = None,
    ) -> Future[StateCommandReply]:
        """Queue a state command for the loop; its reply arrives in the future (and ``respond``)."""
        request = StateRequest(command, identity, respond=respond)
        with self._lock:
            self._events.append(request)
        self.wake.set()
        return request.reply

    # --- from the loop ---

    def set_owner(self, owner: str | None) -> None:
        """Who owns the instrument now (commands from others are then refused)."""
        with self._lock:
            self._owner = owner
            self._pending = None

    def take_pending(self) -> Arrival | None:
        """The owner's newest command since the last call, if any."""
        with self._lock:
            pending, self._pending = self._pending, None
            return pending

    def take_events(self) -> list[Event]:
        """State requests and owner losses since the last call."""
        with self._lock:
            events = list(self._events)
            self._events.clear()
            return events

    def latest(self, master: str) -> Arrival | None:
        """That master's newest valid command."""
        with self._lock:
            return self._latest.get(master)

    def alive_masters(self) -> tuple[str, ...]:
        """The ids whose liveliness tokens are present, sorted."""
        with self._lock:
            return tuple(sorted(self._alive))

    def is_alive(self, master: str) -> bool:
        """Whether the master's liveliness token is present."""
        with self._lock:
            return master in self._alive

    def inputs_neutral(self, now: float, fresh_s: float) -> bool:
        """True when no master has sent a non-neutral command within ``fresh_s``."""
        with self._lock:
            return all(
                a.command.is_neutral or not a.command.deadman
                for a in self._latest.values()
                if now - a.t <= fresh_s
            )

    def snapshot_counters(self) -> dict[str, int]:
        """A copy of every counter."""
        with self._lock:
            return {name: int(self.counters[name]) for name in COUNTERS}


@dataclass(frozen=True, slots=True)
class ReadTime:
    """When an encoder read began and ended: the counts were taken in between."""

    before: float
    after: float

    def since(self, previous: ReadTime) -> float:
        """The best estimate of the time between two reads (their midpoints).

        The error of one interval is at most half of both reads' durations, and it does not
        add up: the midpoints' differences telescope over consecutive reads.
        """
        return 0.5 * (self.before + self.after - previous.before - previous.after)

    def longest_since(self, previous: ReadTime) -> float:
        """The longest the time between two reads can have been."""
        return self.after - previous.before


@dataclass
class Trace:
    """What ``flexbridge slave --trace FILE`` writes on exit (for the benchmarks)."""

    periods: list[float] = field(default_factory=list)
    published: collections.Counter[str] = field(default_factory=collections.Counter)
    measured_stamps: list[float] = field(default_factory=list)
    """``stamp_mono`` of every measured_js published: what an observer should have heard."""
    simulation_cpu: Callable[[], float] = lambda: 0.0
    """CPU seconds the simulated bench has used (in this process), excluded from ``cpu_s``."""
    _start: tuple[float, float, float] | None = None

    def loop_started(self) -> None:
        """Start the CPU window here: start-up (imports, INIT, the first collection) is out."""
        self._start = (time.monotonic(), time.process_time(), self.simulation_cpu())

    def document(self, stats: LoopStats) -> dict[str, Any]:
        """The JSON document: periods, per-command latency, publications, CPU.

        ``cpu_s`` is the process's CPU (every thread: the loop, Zenoh's callbacks and its
        runtime) from the loop's start to now, less the simulated bench's; ``wall_s`` is
        the same window's length.
        """
        wall, cpu, sim = self._start or (time.monotonic(), time.process_time(), 0.0)
        sim_s = self.simulation_cpu() - sim
        return {
            "periods_s": self.periods,
            "commands": [list(x) for x in stats.latencies],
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
    latencies: collections.deque[tuple[float, float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=4096)
    )
    """(command stamp, arrival, frame written) for each command that changed a speed."""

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


class Slave:
    """The slave process's state: configuration, hardware, state machine and publishers."""

    def __init__(
        self,
        cfg: SlaveConfig,
        bus: I2CBus,
        encoders: EncoderSource,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        hardware: str = "sim",
        identity_of: Callable[[Command, str], str | None] | None = None,
        notifier: Notifier | None = None,
        trace: bool = False,
    ) -> None:
        """A slave on ``bus`` and ``encoders``; nothing happens until :meth:`run`.

        ``clock`` times everything (the watchdog, the loop, ``stamp_mono``); ``wall_clock``
        only stamps ``stamp_epoch`` for consumers that need an epoch. ``identity_of``
        names the certificate the access rules bind to a command key (the audit trail).
        """
        self.cfg = cfg
        self.keys = cfg.instrument.keys
        self.clock = clock
        self.wall_clock = wall_clock
        self.identity_of = identity_of
        self.notifier = notifier or Notifier()
        """systemd's notify socket: READY once up, WATCHDOG from every loop cycle."""
        self.trace: Trace | None = Trace() if trace else None
        """Every period, command latency and publication, for ``--trace`` (benchmarks)."""
        self.hardware = hardware
        self.inbox = Inbox(clock, collections.Counter())
        self.bank = MotorBank(bus, cfg)
        self.encoders = encoders
        self.machine = fsm.Machine()
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.timeout_s = cfg.watchdog.command_timeout_ms / 1000.0
        g = cfg.gripper.geometry
        closed_mm, usable_mm = g.usable_mm
        opening_mm = delta_l_for_theta_total(math.radians(cfg.limits.gripper_max_opening_deg), g)
        self.limits = control.JointLimits.from_settings(
            cfg.limits, (closed_mm / 1000.0, min(usable_mm, opening_mm) / 1000.0)
        )
        self.controller = control.Controller(
            self.bank.motors,
            self.limits,
            cfg.bending.geometry,
            cfg.antagonistic,
            cfg.velocity_loop,
            self.period_s,
        )
        e, b = cfg.encoders, cfg.boards
        self.motion_limits = {
            role: watchdog.MotionCheck(
                bound=e.unseen_travel_deg if role in ROTATION_ROLES else e.unseen_travel_mm,
                credit=e.speed_credit,
                accel=b.accel,
                decel=b.decel,
                jump_counts_per_s=m.free_speed_rps
                * m.transmission.counts_per_motor_rev
                * e.jump_margin,
                grasp_direction=GRASP_DIRECTION.get(role, 0),
            )
            for role, m in self.bank.motors.items()
        }
        self.stats = LoopStats()
        self.est: Estimate | None = None
        self.counts: dict[str, int] = {}
        self.read_t = ReadTime(0.0, 0.0)
        """When the encoders were last read (loop clock)."""
        self.motion = {role: watchdog.MotionWatch() for role in self.bank.motors}
        self.rps: dict[str, float] = dict.fromkeys(self.bank.motors, 0.0)
        self.output = self.controller.reset()
        self.last_cmd: Arrival | None = None
        self.last_cmd_t = 0.0
        self.homed = False
        self._state_seq = 0
        self._audit_seq = 0
        self._last_state_pub = -1e9
        self._last_telemetry = -1e9
        self._last_diag = -1e9
        self._publishers: dict[str, Any] = {}
        self._publish_changed = True
        self._info: bytes | None = None
        self._silence: tuple[Arrival, float] | None = None
        """The owner's last command before a command_timeout, and when the fault was."""
        self.link = LinkGuard(cfg.link)
        """The link's probes, their answers and the speed scale (slave/link.py)."""
        self._link_seq = 0
        self._ping_pub: Any = None

    @property
    def applied(self) -> Vector:
        """The joint velocities applied now."""
        return self.output.applied

    @property
    def limited(self) -> tuple[bool, bool, bool, bool]:
        """Which joints a limit holds back now."""
        return self.output.limited

    @property
    def duty(self) -> dict[str, float]:
        """Every motor's duty now."""
        return self.output.duty

    # --- the state machine, carried out ---

    def _apply(self, event: fsm.Event) -> fsm.Outcome:
        before = self.machine
        self.machine, outcome = fsm.step(before, event)
        if outcome.stop_motors:
            self._stop_motors()
        if self.machine.state is FsmState.FAULT and before.state is not FsmState.FAULT:
            self.inbox.count("faults")
            log.error("FAULT: %s (%s)", self.machine.fault, self.machine.fault_detail)
            self.notifier.status(f"FAULT {self.machine.fault}: {self.machine.fault_detail[:120]}")
        if self.machine != before:
            self.inbox.set_owner(self.machine.owner)
            self._publish_changed = True
            self.last_cmd = None  # a new state (or a pause, a resume) applies nothing from before
            if self.machine.state is FsmState.TELEOP:
                latest = self.inbox.latest(self.machine.owner or "")
                self.last_cmd_t = latest.t if latest else self.clock()
            log.info("state %s -> %s", before.state, self.machine.state)
            if self.machine.state is not FsmState.FAULT:
                owner = f", owner {self.machine.owner}" if self.machine.owner else ""
                self.notifier.status(f"{self.machine.state}{owner}")
        return outcome

    def fault(self, cause: FaultCause, detail: str) -> None:
        """Enter FAULT with ``cause`` (a no-op if already there)."""
        self._apply(fsm.FaultEvent(cause, detail))

    def _verdict(self, verdict: watchdog.Verdict) -> None:
        if verdict.counter:
            self.inbox.count(verdict.counter)
        self.fault(verdict.cause, verdict.detail)

    @contextlib.contextmanager
    def _faults_named(self, where: str) -> Iterator[None]:
        """The one place an exception becomes a named FAULT: I2C, encoders, anything else."""
        try:
            yield
        except MotorBusError as e:
            self.inbox.count("i2c_errors")
            self.fault(FaultCause.I2C_ERROR, str(e))
        except EncoderError as e:
            log.error("%s", e)
            self.fault(FaultCause.INTERNAL_ERROR, str(e))
        except Exception as e:
            log.error("internal error in %s:\n%s", where, traceback.format_exc())
            self.fault(FaultCause.INTERNAL_ERROR, f"{where}: {type(e).__name__}: {e}")

    def _stop_motors(self) -> None:
        self.output = self.controller.reset()
        if self.machine.state is FsmState.FAULT:
            failed = self.bank.stop()
            if failed:
                self.inbox.count("i2c_errors", len(failed))
            return
        try:
            self.bank.command({}, self.clock(), force=True)
        except MotorBusError as e:
            self.inbox.count("i2c_errors")
            self.bank.stop()
            self.fault(FaultCause.I2C_ERROR, str(e))

    def initialize(self) -> None:
        """INIT's checks; ends in IDLE or FAULT."""
        cause: FaultCause | None = None
        detail = ""
        try:
            self.bank.configure()
            before = self.clock()
            self.counts = self.encoders.read()
            self.read_t = ReadTime(before, self.clock())
            missing = set(self.bank.motors) - set(self.counts)
            if missing:
                raise LookupError(f"no encoder reading for {', '.join(sorted(missing))}")
            self.est = self._estimate(self.counts)
        except MotorBusError as e:
            self.inbox.count("i2c_errors")
            cause = FaultCause.BOARD_MISSING if is_nack(e) else FaultCause.I2C_ERROR
            detail = str(e)
        except BoardCheckError as e:
            cause, detail = e.cause, str(e)
        except Exception as e:  # an encoder source or bench link that cannot be read
            cause, detail = FaultCause.INIT_FAILED, f"{type(e).__name__}: {e}"
        self.motion = {role: watchdog.MotionWatch() for role in self.bank.motors}
        if cause is None:
            self.homed = True
            for address, board in self.bank.boards.items():
                log.debug(
                    "INIT: board 0x%02X firmware %s, VIN %s V, flags 0x%04X",
                    address,
                    board.firmware,
                    board.vin,
                    board.flags,
                )
            log.debug("INIT: encoder counts %s", self.counts)
        self._apply(fsm.InitDone(cause, detail))
        try:  # encoded here, so that an info query is answered at once
            self._info = self.info().encode()
        except ProtocolError:
            self._info = None

    def _estimate(self, counts: dict[str, int]) -> Estimate:
        c = self.cfg
        return estimate(counts, c.motors, c.bending.geometry, c.gripper.geometry)

    # --- state requests and events ---

    def _handle(self, request: StateRequest) -> None:
        cmd = request.command
        now = self.clock()
        alive = self.inbox.is_alive(cmd.sender)
        if cmd.command in (Command.ENABLE, Command.RESUME):
            latest = self.inbox.latest(cmd.sender)
            streaming = latest is not None and now - latest.t <= self.timeout_s
            neutral = latest is not None and latest.command.is_neutral
        else:
            streaming = True
            neutral = self.inbox.inputs_neutral(now, self.timeout_s)
        outcome = self._apply(fsm.CommandEvent(cmd.command, cmd.sender, neutral, alive, streaming))
        self.inbox.count(
            "state_commands_accepted" if outcome.accepted else "state_commands_refused"
        )
        if outcome.reinitialize:
            self.initialize()
        crtk, _ = crtk_view(self.machine.state, paused=self.machine.paused)
        self._audit(request, outcome)
        request.answer(
            StateCommandReply(
                command=cmd.command,
                accepted=outcome.accepted,
                state=crtk,
                fsm_state=self.machine.state,
                reason=outcome.reason,
            )
        )

    def _audit(self, request: StateRequest, outcome: fsm.Outcome) -> None:
        """One line in the journal and one message on diagnostics/audit, per state command."""
        cmd = request.command
        who = cmd.sender + (f" (certificate {request.identity})" if request.identity else "")
        verdict = "accepted" if outcome.accepted else f"refused: {outcome.reason}"
        (log.info if outcome.accepted else log.warning)(
            "audit: %s from %s %s; now %s", cmd.command, who, verdict, self.machine.state
        )
        self._audit_seq += 1
        entry = AuditEntry(
            stamp_mono=self.clock(),
            stamp_epoch=self.wall_clock(),
            seq=self._audit_seq,
            command=cmd.command,
            sender=cmd.sender,
            identity=request.identity,
            accepted=outcome.accepted,
            fsm_state=self.machine.state,
            reason=outcome.reason[:256],
        )
        pub = self._publishers.get(self.keys.audit)
        if pub is None:
            return
        try:
            pub.put(entry.encode())
        except Exception:  # a publication must never stop the loop
            self.inbox.count("publish_errors")
            log.exception("publishing the audit entry failed")

    def _events(self) -> None:
        for event in self.inbox.take_events():
            if isinstance(event, StateRequest):
                self._handle(event)
            elif isinstance(event, TwinSeen):
                log.error("another slave declared itself for %s: %s", self.keys.base, event.token)
                self.fault(
                    FaultCause.TWIN_SLAVE,
                    f"another slave declared itself for instrument {self.keys.instrument} "
                    f"({event.token}): two slaves must never answer one master",
                )
            elif self.machine.state is FsmState.TELEOP and event.master == self.machine.owner:
                self._verdict(
                    watchdog.Verdict(
                        FaultCause.MASTER_LOST,
                        f"master {event.master}'s liveliness token is gone",
                        "master_lost",
                    )
                )

    # --- one cycle ---

    def tick(self, now: float, late_s: float = 0.0) -> None:
        """One full control cycle at ``now``; ``late_s``: how late the schedule ran it."""
        with self._faults_named("the state requests"):
            self._events()
        if self.machine.state is FsmState.INIT:
            self.initialize()
        with self._faults_named("the control cycle"):
            arrival = self.inbox.take_pending()  # heard before silence is judged
            self._sense()
            # a command that came while the bus was read goes out with this cycle's frame,
            # not after the telemetry and the next wake-up (that wait was the p99's tail)
            arrival = self.inbox.take_pending() or arrival
            self._watchdog(now, arrival, late_s)
            self._drive(now, arrival)
        ping = self.link.due(now)  # 20 times a second: the rest of the ticks do nothing here
        if ping is not None:
            with self._faults_named("the link's probe"):
                self._probe(now, ping)
        if self._silence is not None:
            self._explain_silence(now)

    def followed(self) -> str | None:
        """The master whose link sets the speed scale: the owner, else the first alive."""
        if self.machine.owner is not None:
            return self.machine.owner
        alive = self.inbox.alive_masters()
        return alive[0] if alive else None

    def _probe(self, now: float, ping: LinkPing) -> None:
        """Send ``ping``, judge the followed master's link, publish the verdict."""
        if self._ping_pub is not None:
            try:
                self._ping_pub.put(ping.encode())
            except Exception:  # a publication must never stop the loop
                self.inbox.count("publish_errors")
                log.exception("publishing link/ping failed")
        peer = self.followed()
        before = self.link.scale
        v = self.link.judge(peer, now)
        if v.changed:
            teleop = self.machine.state is FsmState.TELEOP
            if v.scale == 0.0 and before > 0.0 and teleop:
                self.inbox.count("link_holds")
            (log.warning if v.scale < 1.0 and teleop else log.info)(
                "link to %s: speed %.0f%%, %s", peer or "(no master)", v.scale * 100, v.reason
            )
        self._link_seq += 1
        pub = self._publishers.get(self.keys.link_quality("slave"))
        if pub is None:
            return
        msg = LinkQuality(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            seq=self._link_seq,
            observer="slave",
            peer=peer,
            window_s=self.cfg.link.window_s,
            samples=v.stats.samples,
            rtt_p50_s=v.stats.rtt_p50_s,
            rtt_p90_s=v.stats.rtt_p90_s,
            jitter_s=v.stats.jitter_s,
            loss=v.loss,
            speed_scale=v.scale,
            reason=v.reason,
        )
        try:
            pub.put(msg.encode())
            if self.trace is not None:
                self.trace.published[self.keys.link_quality("slave")] += 1
        except Exception:  # a publication must never stop the loop
            self.inbox.count("publish_errors")
            log.exception("publishing link/quality failed")

    def _explain_silence(self, now: float) -> None:
        """After a command_timeout: once the master is heard again, say which side was silent."""
        assert self._silence is not None
        before, when = self._silence
        latest = self.inbox.latest(before.command.master)
        if latest is None or latest.t <= before.t:
            if now - when > SILENCE_MEMORY_S:
                self._silence = None  # it never came back: nothing more to tell
            return
        self._silence = None
        side, text = watchdog.explain_silence(
            before.command.master,
            latest.command.stamp_mono - before.command.stamp_mono,
            latest.t - before.t,
        )
        self.inbox.count(f"silences_{side}_side")
        log.warning("command_timeout explained: %s", text)

    def _sense(self) -> None:
        # The counts were taken somewhere between the two stamps: a thread can wait for the
        # GIL or a CPU on either side of the read, for milliseconds on a busy machine.
        before = self.clock()
        try:
            counts = self.encoders.read()
        except Exception as e:
            raise EncoderError(f"encoders cannot be read: {type(e).__name__}: {e}") from e
        after = self.clock()
        read = ReadTime(before, after)
        previous = self.read_t
        dt = read.since(previous)
        if self.counts and self.machine.state in (FsmState.IDLE, FsmState.TELEOP):
            self._check_encoders(counts, dt, read.longest_since(previous))
        if self.counts and dt > 0:
            for role, m in self.bank.motors.items():
                delta = counts[role] - self.counts[role]
                t = m.transmission
                self.rps[role] = t.direction * delta / t.counts_per_motor_rev / dt
        self.counts, self.read_t = counts, read
        self.est = self._estimate(counts)
        if self.machine.state is FsmState.FAULT:
            return  # the boards are stopped; INIT re-reads them on reset
        address = self.bank.poll()
        if address is not None:
            self._judge_board(address, after)

    def _judge_board(self, address: int, now: float) -> bool:
        """Act on a board's last status read; True when it showed something to act on."""
        board = self.bank.boards[address]
        unfed = board.unfed_s(now)
        action = watchdog.board_timeout_action(
            self.machine.state,
            board.flags,
            address,
            unfed_s=unfed,
            board_timeout_s=self.cfg.boards.command_timeout_ms / 1000.0,
            last_stall=self.stats.last_stall(now),
            simulated=self.hardware == "sim",
        )
        if action == "clear":
            self.bank.rearm(address)
            for role, m in self.bank.motors.items():
                if m.board == address:  # it stopped: the prediction starts again from rest
                    self.motion[role] = watchdog.MotionWatch()
            self.inbox.count("board_timeouts_cleared")
            log.warning(
                "board 0x%02X: its own command timeout latched while IDLE (the slave sent it "
                "nothing for %.0f ms); every speed was zero already: cleared",
                address,
                unfed * 1000,
            )
            return True
        if isinstance(action, watchdog.Verdict):
            self._verdict(action)
            return True
        found = self.bank.status_fault(address)
        if found is None:
            return False
        cause, detail = found
        self.fault(cause, f"board 0x{address:02X}: {detail}")
        return True

    def _check_encoders(self, counts: dict[str, int], dt: float, longest_dt: float) -> None:
        """Jumps over the longest the interval can have been; motion over its best estimate."""
        for role, m in self.bank.motors.items():
            delta = counts[role] - self.counts[role]
            limits = self.motion_limits[role]
            jump = watchdog.jump_verdict(role, delta, longest_dt, limits.jump_counts_per_s)
            if jump is not None:
                self._verdict(jump)
                return
            board = self.bank.boards[m.board]
            self.motion[role], unseen = watchdog.check_motion(
                self.motion[role],
                target_speed=self.bank.sent_speed(role),
                dt=dt,
                measured=m.transmission.rate(delta),  # the travel of delta counts
                vin_v=board.vin,
                motor=m,
                limits=limits,
                held=watchdog.is_held(
                    self.bank.current_a.get(role, 0.0),
                    self.motion[role].speed,
                    board.vin,
                    m,
                    fraction=self.cfg.encoders.held_fraction,
                ),
            )
            if unseen is not None:
                self._implausible(role, unseen)
                return

    def _implausible(self, role: str, unseen: float) -> None:
        """A motor moved less than its speeds say: unless its board explains why, the encoder."""
        m = self.bank.motors[role]
        self.bank.read_status(m.board)
        if self._judge_board(m.board, self.clock()):
            return  # the board explains it: it stopped or failed
        unit = "deg" if role in ROTATION_ROLES else "mm"
        self.inbox.count("encoder_faults")
        self.fault(
            FaultCause.ENCODER_STUCK,
            f"{role} encoder stuck or slipping: the speeds sent should have moved it "
            f"{unseen:.2f} {unit} more than its encoder reports (bound "
            f"{self.motion_limits[role].bound:g} {unit}; sent speed "
            f"{self.bank.sent_speed(role):+d} of 800)",
        )

    def _watchdog(self, now: float, arrival: Arrival | None, late_s: float) -> None:
        if self.machine.state is not FsmState.TELEOP:
            return
        owner = self.machine.owner or ""
        heard = arrival.t if arrival is not None else self.last_cmd_t
        verdict = watchdog.link_verdict(
            owner,
            alive=self.inbox.is_alive(owner),
            silent_s=now - heard,
            timeout_s=self.timeout_s,
            tick_late_s=late_s,
            period_s=self.period_s,
        )
        if verdict is not None:
            if verdict.cause is FaultCause.COMMAND_TIMEOUT:
                last = self.inbox.latest(owner)
                self._silence = (last, now) if last is not None else None
            self._verdict(verdict)

    def _drive(self, now: float, arrival: Arrival | None) -> None:
        """Compute and send motor speeds; ``arrival`` is a newly arrived owner command."""
        state = self.machine.state
        if state is FsmState.FAULT:
            return
        if arrival is not None and state is FsmState.TELEOP:
            self.last_cmd = arrival
            self.last_cmd_t = arrival.t
            self.inbox.count("commands_applied")
            if not arrival.command.deadman:
                self.inbox.count("deadman_released")
        velocity: Vector = ZERO
        held = self.machine.paused or (
            self.last_cmd is not None and not self.last_cmd.command.deadman
        )
        if state is FsmState.TELEOP and self.last_cmd is not None and not held:
            v = self.last_cmd.command.velocity
            velocity = (v[0], v[1], v[2], v[3])
        est = self.est
        vin = {role: self.bank.boards[m.board].vin for role, m in self.bank.motors.items()}
        before = self.output
        self.output = self.controller.step(
            est.position if est else None,
            est.travel.get("extension", 0.0) if est else 0.0,
            velocity,
            vin,
            self.rps,
            speed_scale=self.link.scale,
        )
        if any(self.output.limited) and not any(before.limited):
            self.inbox.count("limit_hits")
        sent = self.bank.command(self.output.speeds, now)
        if arrival is not None and sent:
            self.stats.latencies.append((arrival.command.stamp_mono, arrival.t, self.clock()))

    # --- publishing ---

    def operating_state(self, now: float) -> OperatingState:
        """The operating_state message for now."""
        m = self.machine
        crtk, busy = crtk_view(m.state, paused=m.paused)
        self._state_seq += 1
        return OperatingState(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            seq=self._state_seq,
            state=crtk,
            is_homed=self.homed,
            is_busy=busy,
            fsm_state=m.state,
            fault=m.fault,
            fault_detail=m.fault_detail[:200],
            owner=m.owner,
            masters=self.inbox.alive_masters()[:32],
        )

    def setpoint(self, now: float) -> SetpointJs:
        """The velocities applied now, with the applied command's seq, stamp and master.

        Outside TELEOP no command is applied: seq, cmd_stamp_mono and master are then None.
        """
        teleop = self.machine.state is FsmState.TELEOP
        cmd = self.last_cmd.command if teleop and self.last_cmd is not None else None
        return SetpointJs(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            name=JOINT_NAMES,
            velocity=self.applied,
            limited=self.output.limited,
            seq=cmd.seq if cmd else None,
            cmd_stamp_mono=cmd.stamp_mono if cmd else None,
            master=cmd.master if cmd else None,
        )

    def telemetry(self, now: float) -> list[tuple[str, bytes]]:
        """setpoint_js (first), measured_js, jaw/measured_js and jaw/scissor for now."""
        epoch = self.wall_clock()
        out: list[tuple[str, bytes]] = [(self.keys.setpoint_js, self.setpoint(now).encode())]
        est = self.est
        if est is None:
            return out
        c = self.cfg
        velocity = joint_velocities(self.rps, c.motors, est.position[0], c.bending.geometry)
        effort = efforts(self.bank.current_a, self.duty, c.motors, c.bending.geometry)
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
            self.inbox.count("publish_errors")
        if est.jaw is not None:
            gripper = self.bank.motors["gripper"]
            current = self.bank.current_a.get("gripper")
            force = None
            if current is not None:
                force = grasp_force_n(current, self.duty.get("gripper", 0.0) < 0, est.jaw, gripper)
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
                self.inbox.count("publish_errors")
        return out

    def diagnostics(self, now: float) -> Diagnostics:
        """The diagnostics message for now (resets the period window)."""
        periods = self.stats.periods
        mean = sum(periods) / len(periods) if periods else 0.0
        worst = max(periods) if periods else 0.0
        self.stats.periods.clear()
        counters = self.inbox.snapshot_counters()
        counters["i2c_errors"] = max(counters["i2c_errors"], self.bank.errors())
        counters["encoder_edges_missed"] = self.encoders.errors()
        log.debug(
            "loop: period mean %.2f ms, max %.2f ms, overruns %d; nonzero counters %s",
            mean * 1000,
            worst * 1000,
            self.stats.overruns,
            {k: v for k, v in counters.items() if v},
        )
        return Diagnostics(
            stamp_mono=now,
            stamp_epoch=self.wall_clock(),
            loop_rate_hz=self.cfg.loop.rate_hz,
            loop_period_mean_ms=min(mean * 1000, 60_000.0),
            loop_period_max_ms=min(worst * 1000, 60_000.0),
            loop_overruns=self.stats.overruns,
            counters=counters,
            boards=self.bank.statuses(),
        )

    def info_payload(self) -> bytes:
        """The info reply's bytes, encoded once per INIT (a query is answered at once)."""
        if self._info is None:
            self._info = self.info().encode()
        return self._info

    def info(self) -> Info:
        """The reply of the info queryable."""
        c = self.cfg
        return Info(
            instrument=c.instrument.id,
            software={
                "flexbridge": __version__,
                "python": platform.python_version(),
                "hardware": self.hardware,
                "firmware": {
                    f"0x{a:02X}": str(b.firmware) if b.firmware else None
                    for a, b in self.bank.boards.items()
                },
            },
            config=to_dict(c),
            model={
                "gripper": to_dict(c.gripper.geometry),
                "bending": to_dict(c.bending.geometry),
                "slider_limits_m": [self.limits.lower[2], self.limits.upper[2]],
            },
        )

    def _echo(self, now: float) -> None:
        """Publish setpoint_js at once for a command just applied (the master's RTT)."""
        pub = self._publishers.get(self.keys.setpoint_js)
        if pub is None:
            return
        try:
            pub.put(self.setpoint(now).encode())
            if self.trace is not None:
                self.trace.published[self.keys.setpoint_js] += 1
        except Exception:  # a publication must never stop the loop
            self.inbox.count("publish_errors")
            log.exception("publishing setpoint_js failed")

    def publish(self, now: float) -> None:
        """Publish what is due."""
        pubs = self._publishers
        if not pubs:
            return
        try:
            if (
                self._publish_changed
                or now - self._last_state_pub >= 1.0 / self.cfg.publish.state_rate_hz
            ):
                pubs[self.keys.operating_state].put(self.operating_state(now).encode())
                if self.trace is not None:
                    self.trace.published[self.keys.operating_state] += 1
                self._last_state_pub = now
                self._publish_changed = False
            if now - self._last_telemetry >= 1.0 / self.cfg.publish.telemetry_rate_hz - 1e-4:
                for key, payload in self.telemetry(now):
                    pubs[key].put(payload)
                    if self.trace is not None:
                        self.trace.published[key] += 1
                        if key == self.keys.measured_js:
                            self.trace.measured_stamps.append(now)
                self._last_telemetry = now
            if now - self._last_diag >= 1.0 / self.cfg.publish.diagnostics_rate_hz:
                pubs[self.keys.diagnostics].put(self.diagnostics(now).encode())
                self._last_diag = now
        except Exception:  # a publication must never stop the loop
            self.inbox.count("publish_errors")
            log.exception("publishing failed")

    # --- Zenoh ---

    def published_keys(self) -> dict[str, type[Message]]:
        """Every key the slave publishes on, and its message type."""
        k = self.keys
        return {
            k.operating_state: OperatingState,
            k.measured_js: MeasuredJs,
            k.jaw_measured_js: JawMeasuredJs,
            k.jaw_scissor: JawScissor,
            k.setpoint_js: SetpointJs,
            k.diagnostics: Diagnostics,
            k.audit: AuditEntry,
            k.link_quality("slave"): LinkQuality,
        }

    def _refuse_twin(self, live: Any) -> None:
        """Refuse to start beside a live slave of the same instrument.

        Raises:
            IdentityInUseError: another slave's token answers.
        """
        k = self.keys
        twins = [str(r.ok.key_expr) for r in live.get(k.alive_slaves, timeout=0.5) if r.ok]
        if twins:
            raise IdentityInUseError(
                f"instrument {k.instrument!r} already has a live slave ({twins[0]}): two "
                "slaves must never answer one master; stop it, or give this one another "
                "[instrument] id"
            )

    def _command_of(self, key: str, payload: Any) -> tuple[StateCommand, str]:
        """The state command a query carries and the sender its key names.

        Raises:
            ProtocolError: no valid payload, not a command key, a payload that names
                another sender than the key (counted ``rejected_identity``), or a command
                that does not travel on that key.
        """
        if payload is None:
            raise ProtocolError("a state command query needs a StateCommand payload")
        command = StateCommand.decode(bytes(payload.to_bytes()))
        allowed = self.keys.commands_allowed_on(key)
        if allowed is None:
            raise ProtocolError(f"{key}: not a state command key")
        commands, sender = allowed
        if command.sender != sender:
            self.inbox.count("rejected_identity")
            raise ProtocolError(
                f"sender = {command.sender!r} but the key is {sender!r}'s: a command is "
                "accepted only on its sender's own key"
            )
        if command.command not in commands:
            raise ProtocolError(
                f"{command.command} does not travel on {key}: CRTK's commands go to "
                "state_command/<sender>, reset and estop to safety/<command>/<sender>"
            )
        return command, sender

    @contextlib.contextmanager
    def attached(self, session: Any) -> Iterator[None]:  # noqa: PLR0915 - the callbacks are short closures
        """Declare the subscribers, queryables, publishers and liveliness token on ``session``.

        Every callback is brief and never waits: a state command is decoded, checked against
        the key it came on, and queued with the query itself; the loop replies to it when
        it has handled it.
        """
        k = self.keys
        declared: list[Any] = []
        own_token = k.alive_slave(str(session.zid()))  # a twin's session id differs
        live = session.liveliness()
        self._refuse_twin(live)

        def on_servo(sample: Any) -> None:
            key_id = k.last_chunk(str(sample.key_expr), "servo_jv")
            self.inbox.on_servo_jv(key_id, bytes(sample.payload.to_bytes()))

        def on_alive(sample: Any) -> None:
            master = k.last_chunk(str(sample.key_expr), "alive/master")
            if master is not None:
                alive = is_put(sample)
                self.inbox.on_liveliness(master, alive)
                if not alive:
                    self.link.prober.forget(master)

        def on_pong(sample: Any) -> None:
            now = self.clock()
            try:
                pong = LinkPong.decode(bytes(sample.payload.to_bytes()))
            except ProtocolError:
                self.inbox.count("rejected_malformed")
                return
            key_id = k.last_chunk(str(sample.key_expr), "link/pong")
            refused = self.link.prober.answer(pong, key_id, now)
            if refused:
                self.inbox.count(refused)

        def on_slave_alive(sample: Any) -> None:
            key = str(sample.key_expr)
            if key != own_token and is_put(sample):
                self.inbox.on_twin(key)

        def on_state_command(query: Any) -> None:
            payload = query.payload
            try:
                command, sender = self._command_of(str(query.key_expr), payload)
            except ProtocolError as e:
                self.inbox.count("rejected_state_command")
                with query:
                    query.reply_err(str(e).encode())
                return

            def respond(reply: StateCommandReply | None, error: str) -> None:
                with query:  # the final reply: the query ends when this block does
                    if reply is None:
                        query.reply_err(error.encode())
                    else:
                        query.reply(
                            query.key_expr,
                            reply.encode(),
                            encoding=payload_encoding(StateCommandReply),
                        )

            identity = self.identity_of(command.command, sender) if self.identity_of else None
            self.inbox.submit(command, respond, identity)

        def on_info(query: Any) -> None:
            with query:
                try:
                    query.reply(
                        query.key_expr, self.info_payload(), encoding=payload_encoding(Info)
                    )
                except ProtocolError as e:
                    query.reply_err(str(e).encode())

        try:
            declared.append(session.declare_subscriber(k.servo_jv_all, on_servo))
            declared.append(live.declare_subscriber(k.alive_masters, on_alive, history=True))
            declared.append(live.declare_subscriber(k.alive_slaves, on_slave_alive, history=True))
            declared.append(session.declare_queryable(k.state_commands, on_state_command))
            declared.append(session.declare_queryable(k.safety_commands, on_state_command))
            declared.append(session.declare_queryable(k.info, on_info))
            declared.append(session.declare_subscriber(k.link_pong_all, on_pong))
            self._ping_pub = session.declare_publisher(
                k.link_ping, encoding=payload_encoding(LinkPing), **command_qos()
            )
            declared.append(self._ping_pub)
            for key, cls in self.published_keys().items():
                self._publishers[key] = session.declare_publisher(
                    key, encoding=payload_encoding(cls), **state_qos()
                )
            declared.extend(self._publishers.values())
            declared.append(live.declare_token(own_token))
            yield
        finally:
            self._publishers = {}
            self._ping_pub = None
            for entity in reversed(declared):
                with contextlib.suppress(Exception):
                    entity.undeclare()

    # --- the loop ---

    def run(self, stop: threading.Event) -> None:
        """Run the loop until ``stop`` is set; the motors are stopped on the way out."""
        outcome = make_realtime(self.cfg.loop.realtime_priority)
        (log.info if outcome.granted or outcome.priority <= 0 else log.warning)(
            "%s", outcome.describe()
        )
        overrun_s = self.cfg.loop.overrun_fault_ms / 1000.0
        start = self.clock()
        self.tick(start)  # INIT's checks: as long as the boards take, before the schedule
        self.publish(start)
        self.notifier.ready(f"{self.machine.state}, loop {self.cfg.loop.rate_hz:g} Hz")
        settle_heap()
        if self.trace is not None:
            self.trace.loop_started()
        cpu = CpuClock()
        cpu_before = cpu.sample()
        schedule = FixedRate(self.period_s, self.clock())
        try:
            while not stop.is_set():
                while True:
                    remaining = schedule.remaining(self.clock())
                    if remaining <= 0 or stop.is_set():
                        break
                    if self.inbox.wake.wait(remaining):
                        self.inbox.wake.clear()
                        self._early()
                if stop.is_set():
                    break
                tick = schedule.tick(self.clock())
                cpu_now = cpu.sample()
                self.stats.periods.append(tick.period_s)
                if self.trace is not None:
                    self.trace.periods.append(tick.period_s)
                if tick.late_s > self.period_s:
                    self.stats.overruns += 1
                    self.stats.late(tick.now, tick.late_s)
                    if tick.late_s > overrun_s:
                        lost = cpu_now - cpu_before if cpu_now and cpu_before else None
                        cause = watchdog.stall_cause(lost, tick.period_s, cpu.cpus)
                        verdict = watchdog.overrun_verdict(
                            tick.late_s, overrun_s, self.machine.state, cause
                        )
                        if verdict is not None:
                            self._verdict(verdict)
                        else:
                            log.warning(
                                "the slave stalled: a cycle ran %.1f ms late in %s: %s (every "
                                "speed is zero there: counted, not a fault)",
                                tick.late_s * 1000,
                                self.machine.state,
                                cause,
                            )
                cpu_before = cpu_now
                self.tick(tick.now, tick.late_s)
                self.publish(tick.now)
                self.notifier.watchdog(tick.now)  # from the loop: a hung loop is restarted
        finally:
            cpu.close()
            self.shutdown()

    def _early(self) -> None:
        """Woken between ticks: handle state requests at once, apply a new owner command at once."""
        with self._faults_named("applying a command"):
            before = self.machine
            self._events()
            arrival = self.inbox.take_pending()
            if arrival is None and self.machine != before and self.machine.state is FsmState.TELEOP:
                self._drive(self.clock(), None)  # a pause holds the joints now, not at the tick
            if arrival is not None:
                self.inbox.count("commands_early")
                now = self.clock()
                self._drive(now, arrival)
                self._echo(now)

    def shutdown(self) -> None:
        """Stop every motor (best effort, before anything else closes); refuse what waits."""
        self.notifier.stopping()
        failed = self.bank.stop()
        if failed:
            log.error("could not stop %d board(s) on the way out: %s", len(failed), failed[0])
        for event in self.inbox.take_events():
            if isinstance(event, StateRequest):
                event.answer(None, "the slave is stopping")
