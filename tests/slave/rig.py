"""An in-process slave on the sim bench with a fake clock: every FSM path without sleeping.

The slave and the bench share one fake clock; :meth:`Rig.run` advances it tick by tick
and, like a master at 100 Hz, streams the current velocity while ``streaming`` is on.
Commands and liveliness reach the slave through its :class:`Inbox`, exactly as Zenoh's
callbacks deliver them (the bytes of a real payload), so nothing of flexbridge is mocked.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from flexbridge.common.messages import LinkPing, LinkPong, ServoJv, StateCommand, StateCommandReply
from flexbridge.common.states import Command
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.node import Slave
from flexbridge.slave.sim.bench import SimBench


class FakeClock:
    """Seconds that pass only when told."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class TroubledEncoders:
    """A bench's encoder source that can stall once (a starved process) or fail to read.

    ``delay_s``: the next read sleeps that long first. ``fail``: every read raises, as a
    GPIO chip that went away.
    """

    def __init__(self, bench: SimBench) -> None:
        self.bench = bench
        self.delay_s = 0.0
        self.fail = False

    def read(self) -> dict[str, int]:
        delay, self.delay_s = self.delay_s, 0.0
        time.sleep(delay)
        if self.fail:
            raise OSError(19, "No such device")
        return self.bench.read()

    def edge_times(self) -> dict[str, float]:
        return self.bench.edge_times()

    def errors(self) -> int:
        return 0

    def close(self) -> None:
        pass


class Rig:
    """One slave, one bench, one master called ``m1``."""

    MASTER = "m1"

    def __init__(self, cfg: SlaveConfig | None = None, **changes: Any) -> None:
        cfg = cfg or SlaveConfig()
        if changes:
            cfg = dataclasses.replace(cfg, **changes)
        self.cfg = cfg
        self.clock = FakeClock()
        self.bench = SimBench(cfg, clock=self.clock)
        self.slave = Slave(cfg, self.bench, self.bench, clock=self.clock)
        self.period = 1.0 / cfg.loop.rate_hz
        self.seq = 0
        self.velocity: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.deadman = True
        self.streaming = False
        self._next_send = self.clock.t
        self.answering = True
        """Whether the master answers the slave's link probes."""
        self.rtt = 0.0
        """The round trip the answers take (a multiple of the period, in effect)."""
        self._pings: list[LinkPing] = []

    # --- a master ---

    def send(
        self,
        velocity: tuple[float, ...] | None = None,
        *,
        master: str = MASTER,
        deadman: bool | None = None,
        seq: int | None = None,
        key_id: str | None = None,
    ) -> None:
        """Deliver one servo_jv as Zenoh would (encoded bytes, on servo_jv/<key_id>)."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        msg = ServoJv(
            seq=seq,
            stamp_mono=self.clock.t,
            master=master,
            velocity=tuple(self.velocity if velocity is None else velocity),
            deadman=self.deadman if deadman is None else deadman,
        )
        self.slave.inbox.on_servo_jv(master if key_id is None else key_id, msg.encode())

    def alive(self, master: str = MASTER, present: bool = True) -> None:
        """A master's liveliness token appears (or goes)."""
        self.slave.inbox.on_liveliness(master, present)

    def command(self, command: Command, sender: str = MASTER) -> StateCommandReply:
        """A state command, answered by the next tick."""
        future = self.slave.inbox.submit(
            StateCommand(command=command, sender=sender, stamp_epoch=0.0)
        )
        self.tick()
        return future.result(timeout=0)

    def connect(self) -> None:
        """Token present and streaming zeros, as a master at rest."""
        self.alive()
        self.velocity = (0.0, 0.0, 0.0, 0.0)
        self.streaming = True
        self.run(0.05)

    def enable(self) -> StateCommandReply:
        """Connect and enable (asserting it was accepted)."""
        self.connect()
        reply = self.command(Command.ENABLE)
        assert reply.accepted, reply.reason
        return reply

    # --- time ---

    def tick(self) -> None:
        """One control cycle after one period; the master answers the slave's probes."""
        self.clock.t += self.period
        if self.streaming and self.clock.t >= self._next_send:
            self.send()
            self._next_send = self.clock.t + 0.01
        self.slave.tick(self.clock.t)
        self._answer_probe()

    def _answer_probe(self) -> None:
        """Answer the slave's probes, as a master does, ``self.rtt`` seconds after each."""
        ping = self.slave.link.last_ping
        if ping is not None and (not self._pings or self._pings[-1].seq < ping.seq):
            self._pings.append(ping)
        while self._pings and self.clock.t >= self._pings[0].stamp_mono + self.rtt - 1e-9:
            ping = self._pings.pop(0)
            if self.answering:
                pong = LinkPong(
                    master=self.MASTER, seq=ping.seq, nonce=ping.nonce, stamp_mono=self.clock.t
                )
                self.slave.link.prober.answer(pong, self.MASTER, self.clock.t)

    def run(self, seconds: float) -> None:
        """Tick for ``seconds``."""
        for _ in range(round(seconds / self.period)):
            self.tick()

    # --- what to look at ---

    @property
    def state(self) -> str:
        return str(self.slave.supervisor.machine.state)

    @property
    def fault(self) -> str | None:
        f = self.slave.supervisor.machine.fault
        return None if f is None else str(f)

    def speeds(self) -> list[int]:
        """Every emulated motor's current speed."""
        return [b.current_speed(m) for b in self.bench.boards.values() for m in (1, 2)]

    def travel(self, role: str) -> float:
        """A joint's true travel in the plant."""
        return self.bench.plant.channels[role].travel

    def counter(self, name: str) -> int:
        return self.slave.counters.snapshot()[name]
