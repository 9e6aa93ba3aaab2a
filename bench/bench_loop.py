"""The slave's control loop: period error and CPU per cycle, and command-to-frame latency.

Loop timing, at 200, 500 and 1000 Hz: the slave runs on the in-process sim bench in TELEOP
with a master streaming at 100 Hz, and is compared with a bare loop on the same absolute
schedule that does nothing but wait (the same run, the same machine). Period error is
``|measured period - nominal period|``. CPU per cycle is the loop thread's own CPU time
(``time.thread_time``) over its cycles; the bench's stepping thread is simulation and is
not counted.

Each is also run while two busy processes compete for the (two) CPUs: the loop holds its
period when its error stays near the bare loop's under the same load.

Latency: a master session publishes servo_jv over real Zenoh on loopback (with its
``time.monotonic()`` as the stamp; one clock for both ends in one process), alternating
between two velocities so every command changes a speed; the slave reports when each
command arrived and when its Set-all-speeds frame was written. The baseline is a plain
subscriber's put-to-callback latency in the same sessions.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack

from bench._procs import flex
from bench._timing import pct, per_call_s, table
from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import ServoJv, StateCommand
from flexbridge.common.realtime import DEPLOYED_PRIORITY, leave_realtime
from flexbridge.common.security import RosterSettings, SlaveSecuritySettings, profile_for
from flexbridge.common.session import command_qos, open_session
from flexbridge.common.states import Command
from flexbridge.slave.config import LoopSettings, SlaveConfig
from flexbridge.slave.node import Slave
from flexbridge.slave.schedule import FixedRate
from flexbridge.slave.sim.bench import SimBench

RATES = (200.0, 500.0, 1000.0)
SECONDS = 2.0


def bare_loop(rate_hz: float, seconds: float) -> tuple[list[float], float]:
    """Periods of a loop that only waits on the slave's own schedule, and its CPU per cycle."""
    wake = threading.Event()
    periods: list[float] = []
    cpu0 = time.thread_time()
    schedule = FixedRate(1.0 / rate_hz, time.monotonic())
    n = 0
    while time.monotonic() - schedule.start < seconds:
        remaining = schedule.remaining(time.monotonic())
        if remaining > 0:
            wake.wait(remaining)
        periods.append(schedule.tick(time.monotonic()).period_s)
        n += 1
    return periods, (time.thread_time() - cpu0) / max(1, n)


def _config(rate_hz: float) -> SlaveConfig:
    cfg = SlaveConfig()
    return dataclasses.replace(cfg, loop=LoopSettings(rate_hz=rate_hz))


def _stream(
    slave: Slave, stop: threading.Event, velocity: Callable[[int], tuple[float, ...]]
) -> None:
    seq = 0
    while not stop.wait(0.01):
        seq += 1
        msg = ServoJv(
            seq=seq, stamp_mono=time.monotonic(), master="m1", velocity=velocity(seq), deadman=True
        )
        slave.inbox.on_servo_jv("m1", msg.encode())


def _enable(slave: Slave) -> None:
    slave.inbox.on_liveliness("m1", True)
    request = StateCommand(command=Command.ENABLE, sender="m1", stamp_epoch=0.0)
    for _ in range(100):  # until the stream has reached the slave
        time.sleep(0.05)
        if slave.inbox.submit(request).result(timeout=2).accepted:
            return
    raise RuntimeError("the slave refused to enable")


class TimedBench:
    """The bench, with the loop thread's CPU time spent inside it (the simulation) summed."""

    def __init__(self, bench: SimBench) -> None:
        self.bench = bench
        self.cpu_s = 0.0

    def i2c_rdwr(self, *msgs: Any) -> None:
        t0 = time.thread_time()
        try:
            self.bench.i2c_rdwr(*msgs)
        finally:
            self.cpu_s += time.thread_time() - t0

    def read(self) -> dict[str, int]:
        t0 = time.thread_time()
        try:
            return self.bench.read()
        finally:
            self.cpu_s += time.thread_time() - t0

    def edge_times(self) -> dict[str, float]:
        return self.bench.edge_times()

    def errors(self) -> int:
        return 0

    def close(self) -> None:
        self.bench.close()


SIM_CPU: dict[float, float] = {}
"""Per rate: the simulation's share of the slave loop's CPU per cycle (s)."""


def slave_loop(rate_hz: float, seconds: float, priority: int = 0) -> tuple[list[float], float]:
    """Periods of the slave's loop in TELEOP on the sim bench, and its CPU per cycle."""
    cfg = _config(rate_hz)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, realtime_priority=priority))
    bench = SimBench(cfg)
    bench.start()
    timed = TimedBench(bench)
    slave = Slave(cfg, timed, timed)
    stop, done = threading.Event(), threading.Event()
    cpu: list[float] = []

    def loop() -> None:
        t0 = time.thread_time()
        slave.run(done)
        cpu.append(time.thread_time() - t0)

    runner = threading.Thread(target=loop)
    runner.start()
    # zeros until enabled, then a slow wave on the rotations: the loop drives real frames
    moving = threading.Event()
    streamer = threading.Thread(
        target=_stream,
        args=(
            slave,
            stop,
            lambda s: (0.0, 0.2 if moving.is_set() and s % 200 < 100 else 0.0, 0.0, 0.0),
        ),
    )
    streamer.start()
    try:
        _enable(slave)
        moving.set()
        slave.stats.periods.clear()
        time.sleep(seconds)
        periods = list(slave.stats.periods)
    finally:
        stop.set()
        streamer.join()
        done.set()
        runner.join()
        bench.stop()
    cycles = max(1, len(periods))
    SIM_CPU[rate_hz] = timed.cpu_s / cycles
    return periods, cpu[0] / cycles if cpu else float("nan")


HOGS = 2
RT_PRIORITY = DEPLOYED_PRIORITY
LoopRun = Callable[[float, float], tuple[list[float], float]]


def _realtime_allowed() -> bool:
    """Whether this process may use SCHED_FIFO (root, or CAP_SYS_NICE)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def rt_slave_loop(rate_hz: float, seconds: float) -> tuple[list[float], float]:
    """The slave loop with ``loop.realtime_priority`` set (every thread of this process)."""
    try:
        return slave_loop(rate_hz, seconds, priority=RT_PRIORITY)
    finally:
        leave_realtime()  # the benchmarks after it run on the default scheduler


def loaded(fn: LoopRun) -> LoopRun:
    """``fn`` run while HOGS busy processes compete for the CPUs."""

    def run(rate_hz: float, seconds: float) -> tuple[list[float], float]:
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(HOGS)]
        try:
            return fn(rate_hz, seconds)
        finally:
            for hog in hogs:
                hog.kill()
                hog.wait()

    return run


def _timing_rows() -> list[list[str]]:
    rows = []
    for rate in RATES:
        nominal = 1.0 / rate
        variants: list[tuple[str, LoopRun]] = [
            ("bare sleep loop", bare_loop),
            ("slave loop", slave_loop),
            (f"bare sleep loop, {HOGS} CPU hogs", loaded(bare_loop)),
            (f"slave loop, {HOGS} CPU hogs", loaded(slave_loop)),
        ]
        if _realtime_allowed():
            variants.append(
                (
                    f"slave loop, SCHED_FIFO {RT_PRIORITY} (every thread), {HOGS} CPU hogs",
                    loaded(rt_slave_loop),
                )
            )
        for name, fn in variants:
            periods, cpu = fn(rate, SECONDS)
            err = [abs(p - nominal) * 1e6 for p in periods[1:]]
            sim = SIM_CPU.get(rate, 0.0) if name.startswith("slave loop") else 0.0
            rows.append(
                [
                    f"{rate:g}",
                    name,
                    str(len(periods)),
                    f"{pct(err, 0.5):.0f}",
                    f"{pct(err, 0.99):.0f}",
                    f"{max(err):.0f}",
                    f"{cpu * 1e6:.0f}",
                    f"{sim * 1e6:.0f}",
                    f"{(cpu - sim) * 1e6:.0f}",
                    f"{cpu / nominal * 100:.1f}",
                ]
            )
    return rows


def latency(
    rate_hz: float, commands: int = 300, certs: Path | None = None
) -> tuple[list[float], list[float], list[float], list[float]]:
    """(baseline put->callback, put->arrival, arrival->frame, put->frame), in seconds.

    ``certs``: a folder of certificates (``slave.lap1``, ``master.m1``): both sessions
    then run the security profile, mutual TLS and the slave's access rules.
    """
    from flexbridge.demos.children import free_port

    proto = "tls" if certs else "tcp"
    endpoint = f"{proto}/127.0.0.1:{free_port()}"
    sec = SlaveSecuritySettings(
        enabled=certs is not None,
        certs_dir=str(certs or ""),
        roster=RosterSettings(masters=("m1",)),
    )
    cfg = dataclasses.replace(
        _config(rate_hz),
        zenoh=ZenohSettings(listen=(endpoint,), lease_ms=1000),
        security=sec,
    )
    keys = Keys()
    s_profile = profile_for(sec, "slave", "lap1", keys, sec.roster)
    m_profile = profile_for(sec, "master", "m1")
    bench = SimBench(cfg)
    bench.start()
    slave = Slave(cfg, bench, bench, trace=True)
    trace = slave.trace
    assert trace is not None
    done = threading.Event()
    baseline: list[float] = []
    with open_session(cfg.zenoh, "slave", s_profile) as s_session, slave.attached(s_session):
        probe = s_session.declare_subscriber(
            keys.servo_jv("m1"),
            lambda sample: baseline.append(
                time.monotonic() - ServoJv.decode(sample.payload.to_bytes()).stamp_mono
            ),
        )
        runner = threading.Thread(target=slave.run, args=(done,))
        runner.start()
        with open_session(
            ZenohSettings(connect=(endpoint,), lease_ms=1000), "master", m_profile
        ) as m_session:
            token = m_session.liveliness().declare_token(keys.alive_master("m1"))
            pub = m_session.declare_publisher(keys.servo_jv("m1"), **command_qos())
            seq = 0

            def put(v: tuple[float, ...]) -> None:
                nonlocal seq
                seq += 1
                pub.put(
                    ServoJv(
                        seq=seq, stamp_mono=time.monotonic(), master="m1", velocity=v, deadman=True
                    ).encode()
                )

            for _ in range(30):
                put((0.0, 0.0, 0.0, 0.0))
                time.sleep(0.01)
            from flexbridge.common.client import request_state

            for _ in range(100):  # until the slave has seen the token and the stream
                if request_state(m_session, keys, Command.ENABLE, "m1").accepted:
                    break
                put((0.0, 0.0, 0.0, 0.0))
                time.sleep(0.05)
            else:
                raise RuntimeError("the slave refused to enable")
            trace.commands.clear()
            baseline.clear()
            for i in range(commands):
                put((0.0, 0.3 if i % 2 else 0.1, 0.0, 0.0))
                time.sleep(0.0123)  # off the loop's period, so arrivals fall anywhere in a tick
            time.sleep(0.05)
            done.set()  # stop the slave before its master leaves: no master_lost fault
            runner.join()
            token.undeclare()  # type: ignore[no-untyped-call]
        probe.undeclare()  # type: ignore[no-untyped-call]
    bench.stop()
    samples = [x for x in trace.commands if x[3]]  # those that changed a speed
    zenoh = [a - s for s, a, *_ in samples]
    apply = [f - a for _, a, f, *_ in samples]
    total = [f - s for s, _, f, *_ in samples]
    return baseline, zenoh, apply, total


def callback_rows() -> list[list[str]]:
    """The work each Zenoh callback of the slave does (the GIL is held for that long)."""
    cfg = SlaveConfig()
    bench = SimBench(cfg)
    slave = Slave(cfg, bench, bench)
    slave.initialize()
    inbox = slave.inbox
    inbox.on_liveliness("m1", True)
    seq = iter(range(1, 10**9))
    payload = ServoJv(
        seq=1, stamp_mono=0.0, master="m1", velocity=(0.0, 0.1, 0.0, 0.0), deadman=True
    ).encode()
    request = StateCommand(command=Command.DISABLE, sender="m1", stamp_epoch=0.0).encode()

    def on_servo() -> None:
        cmd = ServoJv(
            seq=next(seq), stamp_mono=0.0, master="m1", velocity=(0, 0.1, 0, 0), deadman=True
        )
        inbox.on_servo_jv("m1", cmd.encode())

    def encode_only() -> None:
        ServoJv(
            seq=next(seq), stamp_mono=0.0, master="m1", velocity=(0, 0.1, 0, 0), deadman=True
        ).encode()

    def on_state_command() -> None:
        inbox.submit(StateCommand.decode(request), lambda reply, error: None)
        inbox.take_events()

    baseline = per_call_s(lambda: msgpack.unpackb(payload))
    servo = per_call_s(on_servo) - per_call_s(encode_only)  # the test's own encode removed
    rows = [
        ["baseline: msgpack.unpackb(servo_jv)", f"{baseline * 1e6:.2f}", "1.0x"],
        ["servo_jv: validate, mailbox, wake", f"{servo * 1e6:.2f}", f"{servo / baseline:.1f}x"],
    ]
    for name, fn in (
        ("liveliness: token appears", lambda: inbox.on_liveliness("m2", True)),
        ("state_command: validate and queue", on_state_command),
        ("info: the cached reply", slave.reports.info_payload),
    ):
        t = per_call_s(fn)
        rows.append([name, f"{t * 1e6:.2f}", f"{t / baseline:.1f}x"])
    return rows


def _ms(values: list[float]) -> list[str]:
    if not values:
        return ["-", "-", "-"]
    return [
        f"{pct(values, 0.5) * 1e3:.3f}",
        f"{pct(values, 0.99) * 1e3:.3f}",
        f"{max(values) * 1e3:.3f}",
    ]


def run() -> str:
    """Both tables, as markdown."""
    out = ["### Control loop timing (slave on the in-process sim bench, TELEOP)", ""]
    out.append(
        table(
            [
                "rate [Hz]",
                "loop",
                "cycles",
                "period error p50 [us]",
                "p99 [us]",
                "max [us]",
                "CPU/cycle [us]",
                "of which sim [us]",
                "slave's own [us]",
                "CPU [%]",
            ],
            _timing_rows(),
        )
    )
    out += ["", "### Work on Zenoh's callback threads (the GIL is held this long)", ""]
    out.append(table(["callback", "per call [us]", "vs baseline"], callback_rows()))
    out += ["", "### Command arrival to I2C frame (real Zenoh on loopback, one process)", ""]
    rows = []
    for rate in (200.0, 1000.0):
        baseline, zenoh, apply, total = latency(rate)
        rows.append(
            [f"{rate:g}", "baseline: put -> plain subscriber", str(len(baseline)), *_ms(baseline)]
        )
        rows.append([f"{rate:g}", "put -> slave inbox (validated)", str(len(zenoh)), *_ms(zenoh)])
        rows.append([f"{rate:g}", "inbox -> Set all speeds written", str(len(apply)), *_ms(apply)])
        rows.append([f"{rate:g}", "put -> frame written", str(len(total)), *_ms(total)])
        if total:
            rows.append(
                [
                    f"{rate:g}",
                    "(half a loop period: the mean wait without the early wake)",
                    "",
                    f"{500 / rate:.3f}",
                    "",
                    "",
                ]
            )
    out.append(table(["rate [Hz]", "path", "n", "p50 [ms]", "p99 [ms]", "max [ms]"], rows))
    out.append("")
    out.append(
        "Without the early wake a command would wait for the next tick: half a period on "
        "average (the last row of each rate)."
    )
    out.append("")
    out.append("Command latency over mutual TLS and the access rules vs plain TCP, same run:")
    out.append("")
    out.append(security_table())
    return "\n".join(out)


def security_table(rate_hz: float = 200.0, commands: int = 300) -> str:
    """put -> slave inbox and put -> frame, plain TCP then mTLS + ACL, interleaved twice."""
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp)
        flexbridge = flex("certs")
        subprocess.run([*flexbridge, "init", "--dir", tmp], check=True, capture_output=True)
        for role, ident in (("slave", "lap1"), ("master", "m1")):
            subprocess.run(
                [*flexbridge, "issue", "--dir", tmp, role, ident], check=True, capture_output=True
            )
        runs: dict[str, list[tuple[list[float], list[float]]]] = {"tcp": [], "mTLS + ACL": []}
        for _ in range(2):  # interleaved, so that a noisy spell hits both
            for name, folder in (("tcp", None), ("mTLS + ACL", certs)):
                _, zenoh_s, _, total = latency(rate_hz, commands, folder)
                runs[name].append((zenoh_s, total))
    rows = []
    base: dict[str, float] = {}
    for name, pairs in runs.items():
        inbox = [x for z, _ in pairs for x in z]
        frame = [x for _, t in pairs for x in t]
        p50 = pct(inbox, 0.5) * 1000 if inbox else float("nan")
        base.setdefault("p50", p50)
        rows.append(
            [name, "put -> slave inbox", str(len(inbox)), *_ms(inbox), f"{p50 / base['p50']:.2f}x"]
        )
        rows.append([name, "put -> frame written", str(len(frame)), *_ms(frame), ""])
    return table(["link", "path", "n", "p50 [ms]", "p99 [ms]", "max [ms]", "p50 vs tcp"], rows)


if __name__ == "__main__":
    print(run())
