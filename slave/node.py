"""The slave: its control loop, and the parts it runs.

Each part has one job and a module of its own, and gets only what it uses:

* :mod:`.inbox`: what Zenoh's threads hand to the loop, validated in one place;
* :mod:`.supervisor`: the state machine carried out, INIT, state requests, every judgment
  and exception turned into a FAULT with its true cause; it stops the motors itself and
  returns every other effect (the owner, the drive's new state, an audit record, a reply);
* :mod:`.sensing`: the encoders read and timed, the rates, the estimate, plausibility;
* :mod:`.drive`: the owner's command (and the motion scale) through the control law to the
  motors;
* :mod:`.telemetry`: every message, built from one :class:`~.telemetry.Snapshot` per tick,
  their rates and the one outbox they leave by;
* :mod:`.wiring`: what the slave declares on a Zenoh session;
* :mod:`.counters`: the diagnostics counters, owned here and raised by every part.

The pure parts below them are alone and tested alone: the state machine (:mod:`.fsm`),
the safety judgments (:mod:`.silence`, :mod:`.stall`, :mod:`.board_status`,
:mod:`.plausibility`), the control law (:mod:`.control`), the estimate (:mod:`.estimate`),
the link's probes (:mod:`.link`) and the fixed-rate schedule (:mod:`.schedule`).

Threads: Zenoh's callback threads validate what arrives and hand it to the loop through
the inbox; they never wait and never touch the hardware. The loop thread (:meth:`Slave.run`)
owns the state machine and the hardware. It ticks at ``loop.rate_hz`` on an absolute
schedule; a command from the owner wakes it at once and is applied to the motors without
waiting for the next tick.

Each tick, in this order: **events** (state requests, set_scale, owner losses; INIT's
checks) -> **sense** (the encoders, stamped with their read time; the estimate; one
board's status) -> **judge** (plausibility, the board, the owner's silence) -> **drive**
(the control law, the motor speeds) -> **publish** (a snapshot, to the messages due). The
node carries out the supervisor's effects between the steps; the motors are stopped
before anything else happens on a FAULT.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from flexbridge.common.counters import Counter
from flexbridge.common.messages import LinkPing
from flexbridge.common.realtime import make_realtime, settle_heap
from flexbridge.common.states import Command, FaultCause, FsmState
from flexbridge.common.systemd import Notifier
from flexbridge.slave import stall, wiring
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.counters import Counters
from flexbridge.slave.cpustat import CpuClock, CpuTimes
from flexbridge.slave.drive import Drive
from flexbridge.slave.encoders import EncoderSource
from flexbridge.slave.i2c import I2CBus
from flexbridge.slave.inbox import Arrival, Inbox, ScaleRequest, StateRequest
from flexbridge.slave.link import LinkGuard
from flexbridge.slave.motors import MotorBank
from flexbridge.slave.publisher import InLoop, Publisher
from flexbridge.slave.schedule import FixedRate, Tick
from flexbridge.slave.sensing import Sensing
from flexbridge.slave.supervisor import (
    Answer,
    AuditRecord,
    InfoChanged,
    Limits,
    Supervisor,
    Transition,
)
from flexbridge.slave.telemetry import Health, LoopStats, Outbox, Snapshot, Telemetry, Trace

log = logging.getLogger("flexbridge.slave")


class Slave:
    """The slave process: its parts, and the loop that runs them in order."""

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
        self.hardware = hardware
        self.identity_of = identity_of
        self.notifier = notifier or Notifier()
        """systemd's notify socket: READY once up, WATCHDOG from every loop cycle."""
        self.trace: Trace | None = Trace() if trace else None
        self.realtime = False
        """Whether the loop runs under SCHED_FIFO (set by :meth:`run`): a stall's advice."""
        """Every period, command latency and publication, for ``--trace`` (benchmarks)."""
        self.period_s = 1.0 / cfg.loop.rate_hz
        self.stats = LoopStats()
        self.counters = Counters()
        """Every diagnostics counter: the parts raise them, diagnostics reports them."""
        self.inbox = Inbox(self.keys, clock, self.counters)
        self.bank = MotorBank(bus, cfg, clock)
        self.encoders = encoders
        self.sensing = Sensing(cfg, self.bank, encoders, clock)
        self.drive = Drive(cfg, self.bank, self.counters)
        self.link = LinkGuard(cfg.link)
        """The link's probes, their answers and the speed scale (slave/link.py)."""
        self.outbox = Outbox(self.counters, self.trace)
        self.reports = Telemetry(
            cfg,
            self.counters,
            hardware=hardware,
            slider_limits_m=(self.drive.limits.lower[2], self.drive.limits.upper[2]),
        )
        """The messages, their rates and when each is due (slave/telemetry.py)."""
        self.publisher: Publisher = InLoop(self.reports, self.outbox, self.trace)
        """Who builds and puts the periodic messages (slave/publisher.py): the loop itself."""
        self.reports.refresh_info(self._firmware())
        self.supervisor = Supervisor(
            Limits(
                command_timeout_s=cfg.watchdog.command_timeout_ms / 1000.0,
                board_timeout_s=cfg.boards.command_timeout_ms / 1000.0,
                period_s=self.period_s,
                simulated=hardware == "sim",
                instrument=self.keys.instrument,
            ),
            bank=self.bank,
            sensing=self.sensing,
            heard=self.inbox,
            counters=self.counters,
            notifier=self.notifier,
            clock=clock,
        )

    def fault(self, cause: FaultCause, detail: str) -> None:
        """Enter FAULT with ``cause`` (a no-op if already there)."""
        self.supervisor.fault(cause, detail)
        self._carry_out()

    def attached(self, session: Any) -> contextlib.AbstractContextManager[None]:
        """Declare the slave's subscribers, queryables, publishers and token on ``session``."""
        r = self.reports
        ports = wiring.Ports(
            self.keys, self.inbox, self.link.prober, self.counters, self.clock, self.identity_of,
            r.info_payload, r.published_keys(), self.outbox,
        )  # fmt: skip
        return wiring.attached(session, ports)

    def initialize(self) -> None:
        """INIT's checks (ends in IDLE or FAULT), and what they change."""
        self.supervisor.initialize()
        self._carry_out()

    # --- the supervisor's effects ---

    def _events(self) -> None:
        """Hand what the inbox queued to the part it is for, in the order it came."""
        for event in self.inbox.take_events():
            if isinstance(event, ScaleRequest):
                self.drive.set_scale(event, self.supervisor.machine)
            else:
                self.supervisor.on_event(event)
            self._carry_out()

    def _carry_out(self) -> None:
        """Carry out the supervisor's effects, in the order it decided them."""
        effects = self.supervisor.take_effects()
        if not effects:
            return
        for effect in effects:
            if isinstance(effect, Transition):
                self._transition(effect)
            elif isinstance(effect, AuditRecord):
                entry = self.reports.audit(effect, self.wall_clock())
                if entry is not None:
                    self.outbox.put(*entry)
            elif isinstance(effect, Answer):
                effect.send()  # after its audit record: the record is out first
            elif isinstance(effect, InfoChanged):
                self.reports.refresh_info(self._firmware())

    def _transition(self, t: Transition) -> None:
        """The machine changed (the motors are stopped already where it asked for that)."""
        if t.stopped:
            self.drive.reset()
        if t.after == t.before:
            return
        self.inbox.set_owner(t.after.owner)
        heard = None
        if t.after.state is FsmState.TELEOP:
            latest = self.inbox.latest(t.after.owner or "")
            heard = latest.t if latest else self.clock()
        self.drive.new_state(heard)

    def _firmware(self) -> dict[int, object]:
        return {address: board.firmware for address, board in self.bank.boards.items()}

    # --- the snapshot the messages are built from ---

    def snapshot(self, now: float, *, health: bool = False) -> Snapshot:
        """The slave at ``now``, as its messages report it.

        ``health``: take the diagnostics' part too (the counters, the boards, the loop's
        period window, which it starts again).
        """
        m = self.supervisor.machine
        owner = m.owner if m.state is FsmState.TELEOP else None
        return Snapshot(
            now=now,
            epoch=self.wall_clock(),
            machine=m,
            transitions=self.supervisor.transitions,
            homed=self.supervisor.homed,
            masters=self.inbox.alive_masters(),
            owner_latest=self.inbox.latest(owner) if owner else None,
            applied_cmd=self.drive.last_cmd,
            scale=self.drive.scale,
            output=self.drive.output,
            estimate=self.sensing.est,
            rps=dict(self.sensing.rps),
            current_a=dict(self.bank.current_a),
            health=self._health() if health else None,
        )

    def _health(self) -> Health:
        counters = self.counters.snapshot()
        counters[Counter.I2C_ERRORS] = max(counters[Counter.I2C_ERRORS], self.bank.errors())
        counters[Counter.ENCODER_EDGES_MISSED] = self.encoders.errors()
        mean, worst = self.stats.window()
        return Health(
            counters=counters,
            boards=self.bank.statuses(),
            period_mean_s=mean,
            period_max_s=worst,
            overruns=self.stats.overruns,
        )

    # --- one cycle ---

    def tick(self, now: float, late_s: float = 0.0) -> None:
        """One full control cycle at ``now``; ``late_s``: how late the schedule ran it."""
        sup = self.supervisor
        with sup.faults_named("the state requests"):
            self._events()
        self._carry_out()
        if sup.machine.state is FsmState.INIT:
            self.initialize()
        with sup.faults_named("the control cycle"):
            arrival = self.inbox.take_pending()  # heard before silence is judged
            found = self.sensing.sense(check=sup.machine.state in _CHECKED)
            sup.judge(found, self.stats.last_stall(self.clock()))
            if sup.machine.state is not FsmState.FAULT:  # the boards are stopped there
                address = self.bank.poll()
                if address is not None:
                    read = self.sensing.read_t.after
                    sup.judge_board(address, read, self.stats.last_stall(read))
            self._carry_out()
            # a command that came while the bus was read goes out with this cycle's frame,
            # not after the telemetry and the next wake-up (that wait was the p99's tail)
            arrival = self.inbox.take_pending() or arrival
            sup.watch(now, arrival.t if arrival is not None else self.drive.last_cmd_t, late_s)
            self._carry_out()
            self._drive(now, arrival)
        self._carry_out()
        ping = self.link.due(now)  # 20 times a second: the rest of the ticks do nothing here
        if ping is not None:
            with sup.faults_named("the link's probe"):
                self._probe(now, ping)
            self._carry_out()
        sup.explain_silence(now)

    def _drive(self, now: float, arrival: Arrival | None) -> None:
        """Compute and send motor speeds; ``arrival`` is a newly arrived owner command."""
        machine = self.supervisor.machine
        if machine.state is FsmState.FAULT:
            return
        velocity = self.drive.command(machine, arrival)
        sent = self.drive.step(now, velocity, self.sensing.est, self.sensing.rps, self.link.scale)
        if arrival is not None and self.trace is not None:
            c = arrival.command
            self.trace.commands.append((c.stamp_mono, arrival.t, self.clock(), sent, c.seq))

    def followed(self) -> str | None:
        """The master whose link sets the speed scale: the owner, else the first alive."""
        owner = self.supervisor.machine.owner
        if owner is not None:
            return owner
        alive = self.inbox.alive_masters()
        return alive[0] if alive else None

    def _probe(self, now: float, ping: LinkPing) -> None:
        """Send ``ping``, judge the followed master's link, publish the verdict."""
        self.outbox.put(self.keys.link_ping, ping.encode())
        peer = self.followed()
        before = self.link.scale
        v = self.link.judge(peer, now)
        if v.changed:
            teleop = self.supervisor.machine.state is FsmState.TELEOP
            if v.scale == 0.0 and before > 0.0 and teleop:
                self.counters.add(Counter.LINK_HOLDS)
            (log.warning if v.scale < 1.0 and teleop else log.info)(
                "link to %s: speed %.0f%%, %s", peer or "(no master)", v.scale * 100, v.reason
            )
        self.outbox.put(*self.reports.link_quality(now, self.wall_clock(), peer, v))

    def publish(self, now: float) -> None:
        """Hand the publisher one snapshot at ``now``: it publishes what is due."""
        if not self.outbox.is_open:
            return
        self.publisher.submit(self.snapshot(now, health=self.reports.diagnostics_due(now)))

    def use_publisher(self, publisher: Publisher) -> None:
        """Publish the periodic messages through ``publisher`` from now on (slave/publisher.py).

        The one in place is not closed: ``publisher`` may fall back to it.
        """
        self.publisher = publisher

    # --- the loop ---

    def run(self, stop: threading.Event) -> None:
        """Run the loop until ``stop`` is set; the motors are stopped on the way out."""
        outcome = make_realtime(self.cfg.loop.realtime_priority)
        self.realtime = outcome.granted
        (log.info if outcome.granted or outcome.priority <= 0 else log.warning)(
            "%s", outcome.describe()
        )
        start = self.clock()
        self.tick(start)  # INIT's checks: as long as the boards take, before the schedule
        self.publish(start)
        self.notifier.ready(f"{self.supervisor.machine.state}, loop {self.cfg.loop.rate_hz:g} Hz")
        settle_heap()
        if self.trace is not None:
            self.trace.loop_started()
        cpu = CpuClock()
        try:
            cpu_before = cpu.sample()
            schedule = FixedRate(self.period_s, self.clock())
            while not stop.is_set():
                self._wait(schedule, stop)
                if stop.is_set():
                    break
                tick = schedule.tick(self.clock())
                cpu_before = self._judge_late(tick, cpu, cpu_before)
                self.tick(tick.now, tick.late_s)
                self.publish(tick.now)
                self.notifier.watchdog(tick.now)  # from the loop: a hung loop is restarted
        finally:
            cpu.close()
            self.shutdown()

    def _wait(self, schedule: FixedRate, stop: threading.Event) -> None:
        """Until the next tick is due: handle what wakes the loop early, at once."""
        while True:
            remaining = schedule.remaining(self.clock())
            if remaining <= 0 or stop.is_set():
                return
            if self.inbox.wake.wait(remaining):
                self.inbox.wake.clear()
                self._early()

    def _judge_late(self, tick: Tick, cpu: CpuClock, before: CpuTimes | None) -> CpuTimes | None:
        """Count the tick's period; a late one, with the CPU the machine lost to say why.

        Returns the CPU sample taken now, the next tick's ``before``.
        """
        now = cpu.sample()
        self.stats.periods.append(tick.period_s)
        if self.trace is not None:
            self.trace.periods.append(tick.period_s)
        if tick.late_s > self.period_s:
            self.stats.overruns += 1
            self.stats.late(tick.now, tick.late_s)
            overrun_s = self.cfg.loop.overrun_fault_ms / 1000.0
            if tick.late_s > overrun_s:
                lost = now - before if now and before else None
                cause = stall.stall_cause(lost, tick.period_s, cpu.cpus, realtime=self.realtime)
                self.supervisor.late(tick.late_s, overrun_s, cause)
        return now

    def _early(self) -> None:
        """Woken between ticks: handle state requests at once, apply a new owner command at once."""
        sup = self.supervisor
        with sup.faults_named("applying a command"):
            before = sup.machine
            self._events()
            arrival = self.inbox.take_pending()
            if arrival is None and sup.machine != before and sup.machine.state is FsmState.TELEOP:
                self._drive(self.clock(), None)  # a pause holds the joints now, not at the tick
            if arrival is not None:
                self.counters.add(Counter.COMMANDS_EARLY)
                now = self.clock()
                self._drive(now, arrival)
                self.outbox.put(*self.reports.echo(self.snapshot(now)))
        self._carry_out()

    def shutdown(self) -> None:
        """Stop every motor (best effort, before anything else closes); refuse what waits."""
        self.notifier.stopping()
        failed = self.bank.stop()
        if failed:
            log.error("could not stop %d board(s) on the way out: %s", len(failed), failed[0])
        why = "the slave is stopping"
        for event in self.inbox.take_events():
            if isinstance(event, StateRequest):
                event.answer(None, why)
            elif isinstance(event, ScaleRequest):
                self.drive.refuse(event, why)
        self.publisher.close()


_CHECKED = (FsmState.IDLE, FsmState.TELEOP)
"""The states whose encoder readings are judged (INIT reads them itself, FAULT is stopped)."""
