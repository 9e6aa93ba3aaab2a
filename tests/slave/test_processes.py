"""The slave as a real process, over real Zenoh on loopback, with masters that die.

* A test master process enables and commands motion; the plant moves. SIGKILL the
  master: the slave is in FAULT within command_timeout plus two periods, every emulated
  motor at zero.
* The bench in its own process, the slave reaching it over a socket: SIGKILL the slave
  while it drives, and the emulated boards stop their motors by their own timeout.
* Fuzzed servo_jv payloads through a real publisher never move a motor and are counted.
* A fault injected from the command line ends in FAULT; reset works once it is cleared.

Timestamps: the slave stamps its messages with ``time.monotonic()``, which on Linux is one
clock for every process on the machine, so the test can compare them with its own.
"""

from __future__ import annotations

import json
import math
import random
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from flexbridge.common.client import request_info, request_state
from flexbridge.common.keys import Keys
from flexbridge.common.messages import (
    Diagnostics,
    JawMeasuredJs,
    MeasuredJs,
    OperatingState,
    ServoJv,
    SetpointJs,
)
from flexbridge.common.session import open_session
from flexbridge.common.states import Command
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.motoron.protocol import Cmd, Status
from flexbridge.slave.sim.remote import RemoteBench
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command, wait_for

KEYS = Keys()
PERIOD = 1 / 200
TIMEOUT = 0.100


class StateWatch:
    """Every operating_state the test's own session receives."""

    def __init__(self, session: Any) -> None:
        self.states: list[OperatingState] = []
        self.diagnostics: list[Diagnostics] = []
        self.telemetry: dict[str, list[Any]] = {"setpoint": [], "measured": [], "jaw": []}
        self._subs = [
            session.declare_subscriber(KEYS.operating_state, self._on_state),
            session.declare_subscriber(KEYS.diagnostics, self._on_diag),
            session.declare_subscriber(KEYS.setpoint_js, self._on("setpoint", SetpointJs)),
            session.declare_subscriber(KEYS.measured_js, self._on("measured", MeasuredJs)),
            session.declare_subscriber(KEYS.jaw_measured_js, self._on("jaw", JawMeasuredJs)),
        ]

    def _on(self, name: str, cls: Any) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            self.telemetry[name].append(cls.decode(sample.payload.to_bytes()))

        return on_sample

    def _on_state(self, sample: Any) -> None:
        self.states.append(OperatingState.decode(sample.payload.to_bytes()))

    def _on_diag(self, sample: Any) -> None:
        self.diagnostics.append(Diagnostics.decode(sample.payload.to_bytes()))

    def first(self, state: str, timeout: float = 15.0) -> OperatingState:
        found: OperatingState = wait_for(
            lambda: next((s for s in self.states if s.fsm_state == state), None), timeout, state
        )
        return found


def speeds(bench: RemoteBench) -> list[int]:
    snap = bench.snapshot()
    return [s for b in snap["boards"].values() for s in b["speed"]]


def test_master_killed_slave_faults_in_time_with_every_motor_stopped(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    sock = str(tmp_path / "bench.sock")
    # both under SCHED_FIFO where allowed, as deployed: the bound is the slave's, not the
    # scheduler's on a busy test machine
    slave = procs(
        flexbridge(
            "slave",
            "--listen",
            loopback_endpoint,
            "--sim-socket",
            sock,
            *AS_DEPLOYED,
        )
    )
    with open_session(connector(loopback_endpoint)) as session:
        watch = StateWatch(session)
        watch.first("IDLE")
        master = procs(master_command(loopback_endpoint, extra=AS_DEPLOYED))
        master.expect("ENABLED")
        bench = RemoteBench(sock)
        wait_for(
            lambda: bench.snapshot()["motors"]["gripper"]["travel"] > 0.2, 5, "gripper opening"
        )
        alive = list(session.liveliness().get(KEYS.alive_slaves, timeout=2))
        tokens = [str(r.ok.key_expr) for r in alive if r.ok]
        assert len(tokens) == 1 and tokens[0].startswith(KEYS.alive_slaves[:-1])
        setpoint = watch.telemetry["setpoint"][-1]
        assert setpoint.master == "m1"
        assert setpoint.seq is not None and setpoint.seq > 30
        assert setpoint.velocity == (0.0, 0.0, 0.001, 0.0)
        assert watch.telemetry["measured"][-1].position[2] > 0.0001  # m, the slider opening
        assert watch.telemetry["jaw"][-1].position[0] > 0.01
        assert len(watch.telemetry["setpoint"]) > 20  # about 100 Hz
        before = time.monotonic()  # the kill comes between these two: this process may be
        master.kill()  # preempted on either side while the real-time slave already faults
        killed = time.monotonic()
        fault = watch.first("FAULT")
        assert fault.fault in ("command_timeout", "master_lost")
        assert fault.stamp_mono >= before, "a FAULT before the kill"
        assert fault.stamp_mono - killed <= TIMEOUT + 2 * PERIOD
        assert speeds(bench) == [0] * 6
        bench.close()
    slave.kill(signal.SIGTERM)
    assert slave.p.wait(timeout=10) == 0


def test_slave_killed_boards_stop_by_their_own_timeout(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    sock = str(tmp_path / "bench.sock")
    procs(flexbridge("sim", "serve", "--socket", sock)).expect("serving on")
    slave = procs(
        flexbridge(
            "slave", "--hardware", "sim-remote", "--sim-socket", sock, "--listen", loopback_endpoint
        )
    )
    slave.expect("INIT -> IDLE")
    master = procs(master_command(loopback_endpoint, 0, 0, 0, 2))
    master.expect("ENABLED")
    bench = RemoteBench(sock)
    wait_for(lambda: any(speeds(bench)), 5, "the rod motor driven")
    killed = time.monotonic()
    slave.kill()
    wait_for(lambda: speeds(bench) == [0] * 6, 2, "every motor stopped")
    stopped = time.monotonic()
    # the board's timeout (100 ms) runs from the slave's last frame, before the kill
    assert stopped - killed <= TIMEOUT + 0.02
    status = bench.snapshot()["boards"]["0x12"]["status"]
    assert status & Status.COMMAND_TIMEOUT_LATCHED  # latched: it stays stopped
    bench.close()


WRONG: dict[str, list[Any]] = {
    "seq": [-1, 1.5, "7", None, True, []],
    "stamp_mono": [math.nan, math.inf, "now", None, []],
    "master": ["a/b*", "", 5, None, "x" * 65],
    "deadman": [1, "yes", None, 0.0],
}
"""For each scalar field, values that are wrong for it."""


def _fuzz_payloads(rng: random.Random, n: int) -> Iterator[bytes]:
    """Payloads the slave must drop: each invalid in a different way, none at neutral."""
    good = ServoJv(seq=1, stamp_mono=1.0, master="m1", velocity=(0.5, 1, 0.001, 1), deadman=True)
    base = good.to_wire()
    bad_values: list[Any] = [
        math.nan,
        math.inf,
        -math.inf,
        1e308,
        "1",
        None,
        [],
        {},
        True,
        2**64 - 1,
        -(2**63),
    ]
    for i in range(n):
        kind = i % 8
        if kind == 0:
            yield rng.randbytes(rng.randint(0, 120))
        elif kind == 1:
            v = list(base["velocity"])
            v[rng.randrange(4)] = rng.choice(bad_values)
            yield msgpack.packb({**base, "velocity": v, "seq": 10**9 + i})
        elif kind == 2:
            yield msgpack.packb({**base, "velocity": base["velocity"][: rng.randint(0, 3)]})
        elif kind == 3:
            yield msgpack.packb({**base, "v": rng.choice([0, 1, 99, "2", 2.0])})
        elif kind == 4:
            field = rng.choice(list(WRONG))
            yield msgpack.packb({**base, field: rng.choice(WRONG[field])})
        elif kind == 5:
            yield msgpack.packb({k: v for k, v in base.items() if k != rng.choice(list(base))})
        elif kind == 6:  # a stranger's commands, well formed, on m1's key
            yield ServoJv(
                seq=i, stamp_mono=1.0, master="intruder", velocity=good.velocity, deadman=True
            ).encode()
        else:  # the owner's own id, replayed with an old seq
            yield ServoJv(
                seq=1, stamp_mono=1.0, master="m1", velocity=good.velocity, deadman=True
            ).encode()


def test_fuzzed_commands_never_move_a_motor_and_are_counted(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    sock = str(tmp_path / "bench.sock")
    # the slave and the owner's stream run as deployed (real-time): a loaded machine then
    # delays neither the loop nor the stream, and only the fuzz is on trial
    procs(flexbridge("slave", "--listen", loopback_endpoint, "--sim-socket", sock, *AS_DEPLOYED))
    with open_session(connector(loopback_endpoint)) as session:
        watch = StateWatch(session)
        watch.first("IDLE")
        # the fuzzer must not lose its own payloads on a loaded machine: it blocks, not drops
        fuzzer = session.declare_publisher(
            KEYS.servo_jv("m1"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        master = procs(master_command(loopback_endpoint, 0, 0, 0, 0, extra=AS_DEPLOYED))
        master.expect("ENABLED")
        bench = RemoteBench(sock)
        before = bench.snapshot()["motors"]
        n = 400
        for payload in _fuzz_payloads(random.Random(20261213), n):
            fuzzer.put(payload)
            time.sleep(0.001)
            if len(payload) % 16 == 0:
                assert speeds(bench) == [0] * 6
        time.sleep(1.0)
        after = bench.snapshot()["motors"]
        assert {k: v["counts"] for k, v in after.items()} == {
            k: v["counts"] for k, v in before.items()
        }
        assert speeds(bench) == [0] * 6
        last = watch.states[-1]
        assert last.fsm_state == "TELEOP", f"{last.fault}: {last.fault_detail}"  # nothing faulted

        def counted() -> int | None:
            if not watch.diagnostics:
                return None
            c = watch.diagnostics[-1].counters
            total = c["rejected_malformed"] + c["rejected_stale_seq"] + c["rejected_identity"]
            return total if total >= n else None

        assert wait_for(counted, 5, "every fuzzed payload counted") == n
        bench.close()


def test_a_fault_injected_from_the_command_line_and_cleared(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    sock = str(tmp_path / "bench.sock")
    procs(flexbridge("slave", "--listen", loopback_endpoint, "--sim-socket", sock))
    with open_session(connector(loopback_endpoint)) as session:
        watch = StateWatch(session)
        watch.first("IDLE")
        done = subprocess.run(
            flexbridge("sim", "inject", "--socket", sock, "nack", "0x11"),
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
        assert "0x11 no longer acknowledges" in done.stdout
        fault = watch.first("FAULT")
        assert fault.fault == "i2c_error"
        assert "0x11" in fault.fault_detail
        reply = request_state(session, KEYS, Command.RESET, "console")
        assert reply.accepted and reply.fsm_state == "FAULT"  # INIT's checks fail: still unplugged
        ctl = subprocess.run(
            flexbridge("ctl", "reset", "--connect", loopback_endpoint),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert ctl.returncode == 1  # a reset that leaves it in FAULT did nothing useful
        assert "still in FAULT" in ctl.stderr
        bad = subprocess.run(
            flexbridge("sim", "inject", "--socket", sock, "nack", "0x42"),
            capture_output=True,
            text=True,
        )
        assert bad.returncode == 2
        assert "no simulated board at 66" in bad.stderr
        subprocess.run(
            flexbridge("sim", "inject", "--socket", sock, "clear"), check=True, capture_output=True
        )
        reply = request_state(session, KEYS, Command.RESET, "console")
        assert reply.accepted and reply.fsm_state == "IDLE"


def test_sigterm_stops_the_motors_first_and_exits_cleanly(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    sock = str(tmp_path / "bench.sock")
    log = tmp_path / "i2c.jsonl"
    procs(flexbridge("sim", "serve", "--socket", sock)).expect("serving on")
    slave = procs(
        flexbridge(
            "slave",
            "--hardware",
            "sim-remote",
            "--sim-socket",
            sock,
            "--listen",
            loopback_endpoint,
            "--i2c-log",
            str(log),
        )
    )
    slave.expect("INIT -> IDLE")
    with open_session(connector(loopback_endpoint)) as session:
        info = request_info(session, KEYS)
        assert info.instrument == "lap1"
        assert info.software["hardware"] == "sim-remote"
        assert info.software["firmware"] == {"0x10": "1.04", "0x11": "1.04", "0x12": "1.04"}
        assert info.config["motors"]["gripper"]["board"] == 0x11
    master = procs(master_command(loopback_endpoint, 0, 2, 0, 0))
    master.expect("ENABLED")
    bench = RemoteBench(sock)
    wait_for(lambda: any(speeds(bench)), 5, "the head motor driven")
    slave.kill(signal.SIGTERM)
    assert slave.p.wait(timeout=10) == 0
    assert speeds(bench) == [0] * 6
    bench.close()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert {r["addr"] for r in records} == {0x10, 0x11, 0x12}
    assert {r["op"] for r in records} == {"read", "write"}
    # the slave's own last words to every board: Coast now, acknowledged (the boards'
    # timeout would also have stopped them, 100 ms later; it may latch after the exit)
    coast = p.simple(Cmd.COAST_NOW, crc=True).hex(" ")
    last = {r["addr"]: r for r in records if r["op"] == "write"}
    assert {a: r["data"] for a, r in last.items()} == dict.fromkeys((0x10, 0x11, 0x12), coast)
    assert not any("error" in r for r in last.values())


PUCK_SCRIPT = """format = "split"
logical_max = 350
[[segment]]
seconds = 1.0
[[segment]]
seconds = 0.2
buttons = ["left"]
""" + "".join(f"[[segment]]\nseconds = 0.15\ntz = {0.5 if i % 2 else -0.5}\n" for i in range(12))


def test_trace_times_each_command_from_its_report_to_its_frame(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    """``--trace``: what the end-to-end benchmark reads, with the simulation's CPU kept out."""
    trace, script = tmp_path / "trace.json", tmp_path / "puck.toml"
    script.write_text(PUCK_SCRIPT)
    # real-time as deployed: its periods are what is judged (beside two hogs and the judge
    # an ordinary slave's median period was 8.6 ms)
    slave = procs(
        flexbridge("slave", "--trace", str(trace), "--listen", loopback_endpoint, *AS_DEPLOYED)
    )
    slave.expect("INIT -> IDLE")
    # awaited by what the processes say, not a fixed sleep from the master's spawn: beside
    # three hogs and the judge that sleep ended before the script had run (a starved
    # master took 2.5 s to start, and the slave entered TELEOP after it). The master runs
    # real-time as deployed: starved, its late probe answers scaled the speed to 25 %.
    master = procs(
        flexbridge(
            "master", "--input", f"sim:{script}", "--connect", loopback_endpoint, *AS_DEPLOYED
        )
    )
    slave.expect("IDLE -> TELEOP", timeout=30)
    master.expect("script ended", timeout=30)
    time.sleep(0.5)  # the puck at rest after the script
    master.kill(signal.SIGTERM)
    master.p.wait(timeout=10)
    slave.kill(signal.SIGTERM)
    assert slave.p.wait(timeout=10) == 0
    doc = json.loads(trace.read_text())
    commands = doc["commands"]
    framed = [c for c in commands if c[3]]
    said = f"slave:\n{slave.output()}\nmaster:\n{master.output()}"
    # the puck reversed 12 times: each reversal changed the gripper's speed
    assert len(framed) >= 10, f"{len(framed)} of {len(commands)} commands framed\n{said}"
    assert len(framed) < len(commands)  # and commands at rest changed nothing
    seqs = [c[4] for c in commands]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # each applied once, in order
    for stamp, arrival, applied, _, _ in commands:
        assert stamp <= arrival <= applied < stamp + 1.0  # one clock across the processes
    # the window starts at the loop, so its periods fill it (less the shutdown after the
    # last tick); counting them against 200 Hz failed on a busy machine, where the
    # schedule skips the slots a late tick missed instead of bursting to catch up
    periods = doc["periods_s"]
    assert abs(sum(periods) - doc["wall_s"]) < 0.1 * doc["wall_s"]
    assert sorted(periods)[len(periods) // 2] == pytest.approx(0.005, abs=0.0015)
    assert doc["wall_s"] > 2.0
    assert doc["simulation_cpu_s"] > 0.0  # the bench stepped, and was counted apart
    assert 0.0 < doc["cpu_s"] < doc["wall_s"] * 2
    measured = doc["published"][KEYS.measured_js]
    assert measured == len(doc["measured_stamps"]) > 0
