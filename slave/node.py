"""The slave: its control loop, and the parts it runs.

Each part has one job and a module of its own:

* :mod:`.inbox`: what Zenoh's threads hand to the loop, validated in one place;
* :mod:`.supervisor`: the state machine carried out, INIT, state requests and their
  audit, every judgment and exception turned into a FAULT with its true cause;
* :mod:`.sensing`: the encoders read and timed, the rates, the estimate, plausibility;
* :mod:`.drive`: the owner's command through the control law to the motors;
* :mod:`.telemetry`: the messages, their rates and the one outbox they leave by;
* :mod:`.wiring`: what the slave declares on a Zenoh session.

The pure parts below them are alone and tested alone: the state machine (:mod:`.fsm`),
the safety judgments (:mod:`.watchdog`), the control law (:mod:`.control`), the estimate
(:mod:`.estimate`), the link's probes (:mod:`.link`) and the fixed-rate schedule
(:mod:`.schedule`).

Threads: Zenoh's callback threads validate what arrives and hand it to the loop through
the inbox; they never wait and never touch the hardware. The loop thread (:meth:`Slave.run`)
owns the state machine and the hardware. It ticks at ``loop.rate_hz`` on an absolute
schedule; a command from the owner wakes it at once and is applied to the motors without
waiting for the next tick.

Each tick, in this order: **events** (state requests, owner losses; INIT's checks) ->
**sense** (the encoders, stamped with their read time; the estimate; one board's status)
-> **judge** (plausibility, the board, the owner's silence) -> **drive** (the control law,
the motor speeds) -> **publish**. The motors are stopped before anything else happens on
a FAULT.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from flexbridge.common.messages import LinkPing, LinkQuality
from flexbridge.common.realtime import make_realtime, settle_heap
from flexbridge.common.states import Command, FaultCause, FsmState
from flexbridge.common.systemd import Notifier
from flexbridge.slave import fsm, watchdog, wiring
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.cpustat import CpuClock, CpuTimes
from flexbridge.slave.drive import Drive
from flexbridge.slave.encoders import EncoderSource
from flexbridge.slave.estimate import Estimate
from flexbridge.slave.i2c import I2CBus
from flexbridge.slave.inbox import Arrival, Inbox
from flexbridge.slave.link import LinkGuard
from flexbridge.slave.motors import MotorBank
from flexbridge.slave.schedule import FixedRate, Tick
from flexbridge.slave.sensing import Sensing
from flexbridge.slave.supervisor import Supervisor
from flexbridge.slave.telemetry import LoopStats, Outbox, Telemetry, Trace

log = logging.getLogger("flexbridge.slave")

T = TypeVar("T")


class Alias(Generic[T]):
    """A read-only attribute that is another part's: ``Alias("supervisor.machine")``."""

    def __init__(self, path: str) -> None:
        """An alias of ``path``, dotted from the owner."""
        self.path = path.split(".")

    def __get__(self, owner: Any, cls: type | None = None) -> T:
        """The aliased value now."""
        value = owner
        for name in self.path:
            value = getattr(value, name)
        result: T = value
        return result


class Slave:
    """The slave process: its parts, and the loop that runs them in order."""

    machine: Alias[fsm.Machine] = Alias("supervisor.machine")
    homed: Alias[bool] = Alias("supervisor.homed")
    est: Alias[Estimate | None] = Alias("sensing.est")
    applied: Alias[tuple[float, ...]] = Alias("drive.output.applied")
    """The joint velocities applied now."""
    limited: Alias[tuple[bool, ...]] = Alias("drive.output.limited")
    """Which joints a limit holds back now."""
    operating_state = Alias[Any]("reports.operating_state")
    setpoint = Alias[Any]("reports.setpoint")
    telemetry = Alias[Any]("reports.messages")
    diagnostics = Alias[Any]("reports.diagnostics")
    info_payload = Alias[Any]("reports.info_payload")
    initialize = Alias[Any]("supervisor.initialize")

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
        self.inbox = Inbox(self.keys, clock)
        self.bank = MotorBank(bus, cfg, clock)
        self.encoders = encoders
        self.sensing = Sensing(cfg, self.bank, encoders, clock)
        self.drive = Drive(cfg, self.bank, self.inbox.count)
        self.link = LinkGuard(cfg.link)
        """The link's probes, their answers and the speed scale (slave/link.py)."""
        self.outbox = Outbox(self.inbox.count, self.trace)
        self.reports = Telemetry(self)
        """The messages, their rates and when each is due (slave/telemetry.py)."""
        self.supervisor = Supervisor(self)
        self._link_seq = 0

    def fault(self, cause: FaultCause, detail: str) -> None:
        """Enter FAULT with ``cause`` (a no-op if already there)."""
        self.supervisor.fault(cause, detail)

    def attached(self, session: Any) -> contextlib.AbstractContextManager[None]:
        """Declare the slave's subscribers, queryables, publishers and token on ``session``."""
        return wiring.attached(self, session)

    # --- one cycle ---

    def tick(self, now: float, late_s: float = 0.0) -> None:
        """One full control cycle at ``now``; ``late_s``: how late the schedule ran it."""
        sup = self.supervisor
        with sup.faults_named("the state requests"):
            sup.events()
        if sup.machine.state is FsmState.INIT:
            sup.initialize()
        with sup.faults_named("the control cycle"):
            arrival = self.inbox.take_pending()  # heard before silence is judged
            found = self.sensing.sense(check=sup.machine.state in _CHECKED)
            sup.judge(found)
            if sup.machine.state is not FsmState.FAULT:  # the boards are stopped there
                address = self.bank.poll()
                if address is not None:
                    sup.judge_board(address, self.sensing.read_t.after)
            # a command that came while the bus was read goes out with this cycle's frame,
            # not after the telemetry and the next wake-up (that wait was the p99's tail)
            arrival = self.inbox.take_pending() or arrival
            sup.watch(now, arrival, late_s)
            self._drive(now, arrival)
        ping = self.link.due(now)  # 20 times a second: the rest of the ticks do nothing here
        if ping is not None:
            with sup.faults_named("the link's probe"):
                self._probe(now, ping)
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
                self.inbox.count("link_holds")
            (log.warning if v.scale < 1.0 and teleop else log.info)(
                "link to %s: speed %.0f%%, %s", peer or "(no master)", v.scale * 100, v.reason
            )
        self._link_seq += 1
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
        self.outbox.put(self.keys.link_quality("slave"), msg.encode())

    def publish(self, now: float) -> None:
        """Publish what is due."""
        self.reports.publish(now)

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
        self.notifier.ready(f"{self.machine.state}, loop {self.cfg.loop.rate_hz:g} Hz")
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
                cause = watchdog.stall_cause(lost, tick.period_s, cpu.cpus, realtime=self.realtime)
                self.supervisor.late(tick.late_s, overrun_s, cause)
        return now

    def _early(self) -> None:
        """Woken between ticks: handle state requests at once, apply a new owner command at once."""
        sup = self.supervisor
        with sup.faults_named("applying a command"):
            before = sup.machine
            sup.events()
            arrival = self.inbox.take_pending()
            if arrival is None and sup.machine != before and sup.machine.state is FsmState.TELEOP:
                self._drive(self.clock(), None)  # a pause holds the joints now, not at the tick
            if arrival is not None:
                self.inbox.count("commands_early")
                now = self.clock()
                self._drive(now, arrival)
                self.reports.echo(now)

    def shutdown(self) -> None:
        """Stop every motor (best effort, before anything else closes); refuse what waits."""
        self.notifier.stopping()
        failed = self.bank.stop()
        if failed:
            log.error("could not stop %d board(s) on the way out: %s", len(failed), failed[0])
        self.supervisor.refuse_waiting("the slave is stopping")


_CHECKED = (FsmState.IDLE, FsmState.TELEOP)
"""The states whose encoder readings are judged (INIT reads them itself, FAULT is stopped)."""
