"""The slave: the control loop, the watchdog and the Zenoh interface around the pure parts.

Threads:

* Zenoh's callback threads validate what arrives and hand it to the loop through an
  :class:`Inbox` (a one-slot mailbox for the owner's latest ``servo_jv``, a queue of
  state commands and liveliness events). They never touch the hardware.
* The loop thread (:meth:`Slave.run`) owns the state machine and the hardware. It ticks
  at ``loop.rate_hz`` on an absolute schedule; a command from the owner wakes it at once
  and is applied to the motors without waiting for the next tick.

Each tick: state commands and liveliness events -> (INIT: the board checks) -> encoders
and the estimate -> one board read -> encoder health -> watchdog -> limits, antagonistic
map, motor speeds -> publish. Every failure becomes a FAULT with a named cause; the
motors are stopped before anything else happens.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import os
import platform
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from typing import Any

from flexbridge.common import __version__
from flexbridge.common.config import to_dict
from flexbridge.common.errors import BoardCheckError, MotorBusError, ProtocolError
from flexbridge.common.kinematics.gripper import delta_l_for_theta_total
from flexbridge.common.messages import (
    JOINT_NAMES,
    Command,
    Diagnostics,
    FaultCause,
    FsmState,
    Info,
    JawMeasuredJs,
    MeasuredJs,
    OperatingState,
    ServoJv,
    SetpointJs,
    StateCommand,
    StateCommandReply,
    crtk_view,
)
from flexbridge.common.session import is_put, state_qos
from flexbridge.slave import control, fsm
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.encoders import EncoderSource
from flexbridge.slave.estimate import (
    EncoderWatch,
    Estimate,
    check_encoder,
    estimate,
    grasp_force_n,
    slider_force_n,
)
from flexbridge.slave.i2c import I2CBus
from flexbridge.slave.motors import MotorBank, is_nack

log = logging.getLogger("flexbridge.slave")

MAX_MASTERS = 32
"""Masters whose latest input the slave tracks; more are dropped and counted."""
STATE_COMMAND_WAIT_S = 1.0
"""How long a state_command query waits for the loop to handle it."""

COUNTERS = (
    "rejected_malformed",
    "rejected_stale_seq",
    "rejected_not_owner",
    "rejected_too_many_masters",
    "rejected_state_command",
    "commands_applied",
    "commands_early",
    "deadman_released",
    "watchdog_timeouts",
    "master_lost",
    "i2c_errors",
    "encoder_faults",
    "encoder_edges_missed",
    "limit_hits",
    "state_commands_accepted",
    "state_commands_refused",
    "faults",
    "publish_errors",
)
"""Every counter in ``diagnostics.counters`` (documented in docs/protocol.md)."""

Vector = tuple[float, float, float, float]
ZERO: Vector = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Arrival:
    """A validated command and when it arrived (loop clock)."""

    command: ServoJv
    t: float


@dataclass
class _Request:
    command: StateCommand
    reply: Future[StateCommandReply] = field(default_factory=Future)


class Inbox:
    """Everything Zenoh's threads hand to the loop; every method is thread-safe."""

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
        self._events: collections.deque[Any] = collections.deque()

    def count(self, name: str, n: int = 1) -> None:
        """Raise a counter."""
        with self._lock:
            self.counters[name] += n

    # --- from Zenoh ---

    def on_servo_jv(self, payload: bytes) -> None:
        """Validate one servo_jv; keep it as its master's latest, wake the loop for the owner's."""
        t = self._clock()
        try:
            cmd = ServoJv.decode(payload)
        except ProtocolError:
            self.count("rejected_malformed")
            return
        with self._lock:
            if cmd.master not in self._latest and len(self._latest) >= MAX_MASTERS:
                self.counters["rejected_too_many_masters"] += 1
                return
            last = self._last_seq.get(cmd.master)
            if last is not None and cmd.seq <= last:
                self.counters["rejected_stale_seq"] += 1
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

    def on_liveliness(self, master: str, alive: bool) -> None:
        """A master's token appeared or went away."""
        with self._lock:
            if alive:
                self._alive.add(master)
                self._last_seq.pop(master, None)  # a new run of that master starts its seq again
            else:
                self._alive.discard(master)
                self._latest.pop(master, None)
                if master == self._owner:
                    self._events.append(("lost", master))
        if not alive:
            self.wake.set()

    def submit(self, command: StateCommand) -> Future[StateCommandReply]:
        """Queue a state command for the loop; its reply arrives in the future."""
        request = _Request(command)
        with self._lock:
            self._events.append(("command", request))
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

    def take_events(self) -> list[Any]:
        """State commands and liveliness losses since the last call."""
        with self._lock:
            events = list(self._events)
            self._events.clear()
            return events

    def latest(self, master: str) -> Arrival | None:
        """That master's newest valid command."""
        with self._lock:
            return self._latest.get(master)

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


@dataclass
class LoopStats:
    """Loop timing since the last diagnostics report, and since start."""

    periods: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=100_000)
    )
    overruns: int = 0
    latencies: collections.deque[tuple[float, float, float]] = field(
        default_factory=lambda: collections.deque(maxlen=4096)
    )
    """(command stamp, arrival, frame written) for each command that changed a speed."""


class Slave:
    """The slave process's state: configuration, hardware, state machine and publishers."""

    def __init__(
        self,
        cfg: SlaveConfig,
        bus: I2CBus,
        encoders: EncoderSource,
        *,
        clock: Callable[[], float] = time.monotonic,
        hardware: str = "sim",
    ) -> None:
        """A slave on ``bus`` and ``encoders``; nothing happens until :meth:`run`."""
        self.cfg = cfg
        self.keys = cfg.instrument.keys
        self.clock = clock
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
        self.stats = LoopStats()
        self.est: Estimate | None = None
        self.counts: dict[str, int] = {}
        self.watch = {role: EncoderWatch() for role in self.bank.motors}
        self.pi = {role: control.VelocityPI() for role in self.bank.motors}
        self.rps: dict[str, float] = dict.fromkeys(self.bank.motors, 0.0)
        self.duty: dict[str, float] = dict.fromkeys(self.bank.motors, 0.0)
        self.applied: Vector = ZERO
        self.limited = (False, False, False, False)
        self.last_cmd: Arrival | None = None
        self.last_cmd_t = 0.0
        self.homed = False
        self.paused = False
        """TELEOP with the owner's deadman released (CRTK PAUSED)."""
        self._state_seq = 0
        self._last_state_pub = -1e9
        self._last_telemetry = -1e9
        self._last_diag = -1e9
        self._publishers: dict[str, Any] = {}
        self._publish_changed = True
        self._tick_t = 0.0

    # --- the state machine, carried out ---

    def _apply(self, event: fsm.Event) -> fsm.Outcome:
        before = self.machine
        self.machine, outcome = fsm.step(before, event)
        if outcome.stop_motors:
            self._stop_motors()
        if self.machine.state is FsmState.FAULT and before.state is not FsmState.FAULT:
            self.inbox.count("faults")
            log.error("FAULT: %s (%s)", self.machine.fault, self.machine.fault_detail)
        if self.machine != before:
            self.inbox.set_owner(self.machine.owner)
            self._publish_changed = True
            self.paused = False
            if self.machine.state is FsmState.TELEOP:
                latest = self.inbox.latest(self.machine.owner or "")
                self.last_cmd_t = latest.t if latest else self.clock()
                self.last_cmd = None
            log.info("state %s -> %s", before.state, self.machine.state)
        return outcome

    def fault(self, cause: FaultCause, detail: str) -> None:
        """Enter FAULT with ``cause`` (a no-op if already there)."""
        self._apply(fsm.FaultEvent(cause, detail))

    def _stop_motors(self) -> None:
        self.applied = ZERO
        self.duty = dict.fromkeys(self.duty, 0.0)
        self.pi = {role: control.VelocityPI() for role in self.pi}
        if self.machine.state is FsmState.FAULT:
            failed = self.bank.stop()
            if failed:
                self.inbox.count("i2c_errors", len(failed))
        else:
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
            self.counts = self.encoders.read()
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
        self.watch = {role: EncoderWatch() for role in self.bank.motors}
        if cause is None:
            self.homed = True
        self._apply(fsm.InitDone(cause, detail))

    def _estimate(self, counts: dict[str, int]) -> Estimate:
        c = self.cfg
        return estimate(counts, c.motors, c.bending.geometry, c.gripper.geometry)

    # --- state commands ---

    def _handle(self, request: _Request) -> None:
        cmd = request.command
        now = self.clock()
        alive = self.inbox.is_alive(cmd.sender)
        if cmd.command is Command.ENABLE:
            latest = self.inbox.latest(cmd.sender)
            if self.machine.state is FsmState.IDLE and (
                latest is None or now - latest.t > self.timeout_s
            ):
                outcome = fsm.Outcome(
                    False,
                    f"no servo_jv from {cmd.sender} in the last "
                    f"{self.cfg.watchdog.command_timeout_ms} ms: stream commands (zeros at "
                    "rest), then enable",
                )
            else:
                neutral = latest is not None and latest.command.is_neutral
                outcome = self._apply(fsm.CommandEvent(cmd.command, cmd.sender, neutral, alive))
        else:
            neutral = self.inbox.inputs_neutral(now, self.timeout_s)
            outcome = self._apply(fsm.CommandEvent(cmd.command, cmd.sender, neutral, alive))
        self.inbox.count(
            "state_commands_accepted" if outcome.accepted else "state_commands_refused"
        )
        if outcome.reinitialize:
            self.initialize()
        reply = StateCommandReply(
            command=cmd.command,
            accepted=outcome.accepted,
            state=self.machine.state,
            reason=outcome.reason,
        )
        request.reply.set_result(reply)

    def _events(self) -> None:
        for kind, item in self.inbox.take_events():
            if kind == "command":
                self._handle(item)
            elif (
                kind == "lost"
                and self.machine.state is FsmState.TELEOP
                and item == self.machine.owner
            ):
                self.inbox.count("master_lost")
                self.fault(FaultCause.MASTER_LOST, f"master {item}'s liveliness token is gone")

    # --- one cycle ---

    def tick(self, now: float) -> None:
        """One full control cycle at ``now``."""
        self._events()
        if self.machine.state is FsmState.INIT:
            self.initialize()
        try:
            self._sense(now)
            self._watchdog(now)
            self._drive(now, self.inbox.take_pending())
        except MotorBusError as e:
            self.inbox.count("i2c_errors")
            self.fault(FaultCause.I2C_ERROR, str(e))
        self._tick_t = now

    def _sense(self, now: float) -> None:
        try:
            counts = self.encoders.read()
        except Exception as e:
            self.fault(
                FaultCause.INTERNAL_ERROR, f"encoders cannot be read: {type(e).__name__}: {e}"
            )
            return
        dt = now - self._tick_t if self._tick_t else 0.0
        state = self.machine.state
        if self.counts and state in (FsmState.IDLE, FsmState.TELEOP):
            self._check_encoders(counts, dt)
        if self.counts and dt > 0:
            for role, m in self.bank.motors.items():
                delta = counts[role] - self.counts[role]
                self.rps[role] = (
                    m.transmission.direction * delta / m.transmission.counts_per_motor_rev / dt
                )
        self.counts = counts
        self.est = self._estimate(counts)
        if state is FsmState.FAULT:
            return  # the boards are stopped; INIT re-reads them on reset
        found = self.bank.poll()
        if found is not None:
            addr, cause, detail = found
            self.fault(cause, f"board 0x{addr:02X}: {detail}")

    def _check_encoders(self, counts: dict[str, int], dt: float) -> None:
        e = self.cfg.encoders
        for role, m in self.bank.motors.items():
            max_rate = m.free_speed_rps * m.transmission.counts_per_motor_rev * e.jump_margin
            stalled = self.bank.current_a.get(role, 0.0) >= m.stalled_above_a
            self.watch[role], problem = check_encoder(
                self.watch[role],
                counts[role] - self.counts[role],
                self.duty.get(role, 0.0),
                dt,
                max_counts_per_s=max_rate,
                stuck_s=e.stuck_ms / 1000.0,
                stuck_min_duty=e.stuck_min_duty,
                stalled=stalled,
            )
            if problem is not None:
                self.inbox.count("encoder_faults")
                cause = FaultCause.ENCODER_STUCK if problem == "stuck" else FaultCause.ENCODER_JUMP
                delta = counts[role] - self.counts[role]
                self.fault(
                    cause,
                    f"{role} encoder {problem} (change {delta} counts in {dt * 1000:.1f} ms, "
                    f"duty {self.duty.get(role, 0.0):+.2f})",
                )
                return

    def _watchdog(self, now: float) -> None:
        if self.machine.state is not FsmState.TELEOP:
            return
        owner = self.machine.owner or ""
        if not self.inbox.is_alive(owner):
            self.inbox.count("master_lost")
            self.fault(FaultCause.MASTER_LOST, f"master {owner} has no liveliness token")
            return
        silent = now - self.last_cmd_t
        if silent > self.timeout_s:
            self.inbox.count("watchdog_timeouts")
            self.fault(
                FaultCause.COMMAND_TIMEOUT,
                f"no valid servo_jv from {owner} for {silent * 1000:.0f} ms "
                f"(timeout {self.cfg.watchdog.command_timeout_ms} ms)",
            )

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
        paused = self.last_cmd is not None and not self.last_cmd.command.deadman
        if paused != self.paused:
            self.paused = paused
            self._publish_changed = True
        if state is FsmState.TELEOP and self.last_cmd is not None and not paused:
            v = self.last_cmd.command.velocity
            velocity = (v[0], v[1], v[2], v[3])
        speeds = self._speeds(velocity, now)
        sent = self.bank.command(speeds, now)
        if arrival is not None and sent:
            self.stats.latencies.append((arrival.command.stamp, arrival.t, self.clock()))

    def _speeds(self, velocity: Vector, now: float) -> dict[str, int]:
        est = self.est
        if est is None or velocity == ZERO:
            self.applied, self.limited = ZERO, (False, False, False, False)
            self.duty = dict.fromkeys(self.duty, 0.0)
            self.pi = {role: control.VelocityPI() for role in self.pi}
            return {}
        applied, limited = control.limit_velocities(est.position, velocity, self.limits)
        if any(limited) and not any(self.limited):
            self.inbox.count("limit_hits")
        self.applied, self.limited = applied, limited
        c = self.cfg
        if "extension" in self.bank.motors:
            tendons = control.antagonistic_rates(
                est.position[0],
                applied[0],
                est.travel["extension"],
                c.bending.geometry,
                c.antagonistic,
            )
        else:
            slope_f, _ = control.tendon_slopes(est.position[0], c.bending.geometry)
            tendons = (slope_f * applied[0], 0.0)
        rates = control.joint_travel_rates(applied, tendons)
        speeds: dict[str, int] = {}
        dt = self.period_s
        vl = c.velocity_loop
        for role, m in self.bank.motors.items():
            board = self.bank.boards[m.board]
            duty = control.feedforward_duty(rates[role], m, board.vin)
            if vl.enabled:
                ref = control.shaft_rps(rates[role], m)
                self.pi[role], extra = self.pi[role].step(
                    ref, self.rps[role], dt, kp=vl.kp, ki=vl.ki, limit=vl.integral_limit
                )
                duty = max(-1.0, min(1.0, duty + extra))
            self.duty[role] = duty
            speeds[role] = control.motor_speed(duty, m)
        return speeds

    # --- publishing ---

    def operating_state(self, now: float) -> OperatingState:
        """The operating_state message for now."""
        m = self.machine
        crtk, busy = crtk_view(m.state, paused=self.paused)
        self._state_seq += 1
        return OperatingState(
            stamp=now,
            seq=self._state_seq,
            state=m.state,
            crtk_state=crtk,
            is_homed=self.homed,
            is_busy=busy,
            fault=m.fault,
            fault_detail=m.fault_detail[:200],
            owner=m.owner,
        )

    def setpoint(self, now: float) -> SetpointJs:
        """The velocities applied now, with the last command's seq, stamp and master."""
        cmd = self.last_cmd.command if self.last_cmd else None
        return SetpointJs(
            stamp=now,
            name=JOINT_NAMES,
            velocity=self.applied,
            limited=self.limited,
            seq=cmd.seq if cmd else None,
            cmd_stamp=cmd.stamp if cmd else None,
            master=cmd.master if cmd else None,
        )

    def telemetry(self, now: float) -> list[tuple[str, bytes]]:
        """setpoint_js (first), measured_js and jaw/measured_js for now."""
        out: list[tuple[str, bytes]] = [(self.keys.setpoint_js, self.setpoint(now).encode())]
        est = self.est
        if est is None:
            return out
        velocity = self._joint_velocity()
        effort = self._efforts()
        try:
            measured = MeasuredJs(
                stamp=now, name=JOINT_NAMES, position=est.position, velocity=velocity, effort=effort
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
            try:
                jaw = JawMeasuredJs(
                    stamp=now,
                    delta_l=est.jaw.delta_l_mm / 1000.0,
                    theta_total=est.jaw.theta_total_rad,
                    theta_jaw=est.jaw.theta_jaw_rad,
                    width=est.jaw.width_mm / 1000.0,
                    grasp_force=force,
                )
                out.append((self.keys.jaw_measured_js, jaw.encode()))
            except ProtocolError:
                self.inbox.count("publish_errors")
        return out

    def _joint_velocity(self) -> tuple[float, ...]:
        m = self.bank.motors
        rate = {
            r: self.rps[r] / m[r].transmission.gear_ratio * m[r].transmission.units_per_output_rev
            for r in m
        }
        if self.est is None:
            return ()
        slope_f, _ = control.tendon_slopes(self.est.position[0], self.cfg.bending.geometry)
        return (
            rate["flexion"] / slope_f,
            math.radians(rate["head"]),
            rate["gripper"] / 1000.0,
            math.radians(rate["rod"]),
        )

    def _efforts(self) -> tuple[float, ...]:
        cur = self.bank.current_a
        motors = self.bank.motors
        if any(role not in cur for role in motors):
            return ()

        def signed(role: str, value: float) -> float:
            d = self.duty.get(role, 0.0)
            return 0.0 if d == 0 else math.copysign(value, d)

        def tension(role: str) -> float:
            m = motors[role]
            radius_m = m.transmission.units_per_output_rev / (2 * math.pi) / 1000.0
            return m.output_torque_nm(cur[role]) / radius_m

        d_m = self.cfg.bending.geometry.tendon_offset_mm / 1000.0
        ext = tension("extension") if "extension" in motors else 0.0
        return (
            (tension("flexion") - ext) * d_m,
            signed("head", motors["head"].output_torque_nm(cur["head"])),
            signed("gripper", slider_force_n(cur["gripper"], motors["gripper"])),
            signed("rod", motors["rod"].output_torque_nm(cur["rod"])),
        )

    def diagnostics(self, now: float) -> Diagnostics:
        """The diagnostics message for now (resets the period window)."""
        periods = self.stats.periods
        mean = sum(periods) / len(periods) if periods else 0.0
        worst = max(periods) if periods else 0.0
        self.stats.periods.clear()
        counters = self.inbox.snapshot_counters()
        counters["i2c_errors"] = max(counters["i2c_errors"], self.bank.errors())
        counters["encoder_edges_missed"] = self.encoders.errors()
        return Diagnostics(
            stamp=now,
            loop_rate_hz=self.cfg.loop.rate_hz,
            loop_period_mean_ms=min(mean * 1000, 60_000.0),
            loop_period_max_ms=min(worst * 1000, 60_000.0),
            loop_overruns=self.stats.overruns,
            counters=counters,
            boards=self.bank.statuses(),
        )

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
                self._last_state_pub = now
                self._publish_changed = False
            if now - self._last_telemetry >= 1.0 / self.cfg.publish.telemetry_rate_hz - 1e-4:
                for key, payload in self.telemetry(now):
                    pubs[key].put(payload)
                self._last_telemetry = now
            if now - self._last_diag >= 1.0 / self.cfg.publish.diagnostics_rate_hz:
                pubs[self.keys.diagnostics].put(self.diagnostics(now).encode())
                self._last_diag = now
        except Exception:  # a publication must never stop the loop
            self.inbox.count("publish_errors")
            log.exception("publishing failed")

    # --- Zenoh ---

    @contextlib.contextmanager
    def attached(self, session: Any) -> Iterator[None]:
        """Declare the subscribers, queryables, publishers and liveliness token on ``session``."""
        k = self.keys
        declared: list[Any] = []
        prefix = k.alive_master("x")[:-1]

        def on_servo(sample: Any) -> None:
            self.inbox.on_servo_jv(bytes(sample.payload.to_bytes()))

        def on_alive(sample: Any) -> None:
            key = str(sample.key_expr)
            if not key.startswith(prefix):
                return
            self.inbox.on_liveliness(key[len(prefix) :], is_put(sample))

        def on_state_command(query: Any) -> None:
            payload = query.payload
            try:
                if payload is None:
                    raise ProtocolError("a state_command query needs a StateCommand payload")
                command = StateCommand.decode(bytes(payload.to_bytes()))
            except ProtocolError as e:
                self.inbox.count("rejected_state_command")
                query.reply_err(str(e).encode())
                return
            future = self.inbox.submit(command)
            try:
                reply = future.result(timeout=STATE_COMMAND_WAIT_S)
            except FutureTimeout:
                query.reply_err(b"the slave's loop did not answer in time")
                return
            query.reply(query.key_expr, reply.encode())

        def on_info(query: Any) -> None:
            try:
                query.reply(query.key_expr, self.info().encode())
            except ProtocolError as e:
                query.reply_err(str(e).encode())

        try:
            declared.append(session.declare_subscriber(k.servo_jv, on_servo))
            declared.append(
                session.liveliness().declare_subscriber(k.alive_masters, on_alive, history=True)
            )
            declared.append(session.declare_queryable(k.state_command, on_state_command))
            declared.append(session.declare_queryable(k.info, on_info))
            for key in (
                k.operating_state,
                k.measured_js,
                k.jaw_measured_js,
                k.setpoint_js,
                k.diagnostics,
            ):
                self._publishers[key] = session.declare_publisher(key, **state_qos())
            declared.extend(self._publishers.values())
            declared.append(session.liveliness().declare_token(k.alive_slave))
            yield
        finally:
            self._publishers = {}
            for entity in reversed(declared):
                with contextlib.suppress(Exception):
                    entity.undeclare()

    # --- the loop ---

    def run(self, stop: threading.Event) -> None:
        """Run the loop until ``stop`` is set; the motors are stopped on the way out."""
        _realtime(self.cfg.loop.realtime_priority)
        period = self.period_s
        overrun_s = self.cfg.loop.overrun_fault_ms / 1000.0
        start = self.clock()
        n = 0
        last = start
        self.tick(start)
        self.publish(start)
        try:
            while not stop.is_set():
                n += 1
                deadline = start + n * period
                while True:
                    remaining = deadline - self.clock()
                    if remaining <= 0 or stop.is_set():
                        break
                    if self.inbox.wake.wait(remaining):
                        self.inbox.wake.clear()
                        self._early()
                if stop.is_set():
                    break
                now = self.clock()
                late = now - deadline
                self.stats.periods.append(now - last)
                last = now
                if late > period:
                    self.stats.overruns += 1
                    missed = int(late / period)
                    n += missed  # skip the ticks that cannot be caught up
                    if late > overrun_s and self.machine.state is FsmState.TELEOP:
                        self.fault(
                            FaultCause.LOOP_OVERRUN,
                            f"a cycle ended {late * 1000:.1f} ms late "
                            f"(bound {self.cfg.loop.overrun_fault_ms:g} ms)",
                        )
                try:
                    self.tick(now)
                except Exception as e:
                    log.error("internal error in the loop:\n%s", traceback.format_exc())
                    self.fault(FaultCause.INTERNAL_ERROR, f"{type(e).__name__}: {e}")
                self.publish(now)
        finally:
            self.shutdown()

    def _early(self) -> None:
        """Woken between ticks: handle state commands at once, apply a new owner command at once."""
        try:
            self._events()
            arrival = self.inbox.take_pending()
            if arrival is not None:
                self.inbox.count("commands_early")
                now = self.clock()
                self._drive(now, arrival)
                self._echo(now)
        except MotorBusError as e:
            self.inbox.count("i2c_errors")
            self.fault(FaultCause.I2C_ERROR, str(e))
        except Exception as e:
            log.error("internal error applying a command:\n%s", traceback.format_exc())
            self.fault(FaultCause.INTERNAL_ERROR, f"{type(e).__name__}: {e}")

    def shutdown(self) -> None:
        """Stop every motor (best effort, before anything else closes)."""
        failed = self.bank.stop()
        if failed:
            log.error("could not stop %d board(s) on the way out: %s", len(failed), failed[0])


def _realtime(priority: int) -> None:
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        log.warning("loop.realtime_priority = %d: not applied (%s)", priority, e)
