"""End to end: a HID report at the master to the frame the slave writes, as observers grow.

The master (``flexbridge master --input sim:...``) and the slave (``flexbridge slave
--trace``) run as processes on loopback. The scripted SpaceMouse moves the puck back and
forth, so nearly every report changes a speed. The slave's trace gives each command's
master stamp (the master's monotonic time when it read the report), its arrival, and the
moment its frame went to the emulated bus. Processes on one machine share
CLOCK_MONOTONIC, so report -> frame is one subtraction. It runs with 0, 8 and 32
observers (processes subscribed to everything), peer to peer and through a router. Each
observer counts what it received, so the sequence gaps are counted too.

The floors are measured in the same run:

* bare zenoh-python, one process putting 64-byte payloads at 100 Hz to another;
* the emulated I2C write of one Set all speeds frame.

Then the slave's CPU per loop cycle and its period p99, from the same traces.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench._timing import per_call_s, table

SCRIPT = """format = "split"
logical_max = 350
[[segment]]
seconds = 1.0
[[segment]]
seconds = 0.2
buttons = ["left"]
[[segment]]
seconds = 0.4
"""
SEG = """[[segment]]
seconds = 0.15
tz = {tz}
"""
OBSERVER = r"""
import json, signal, sys, threading, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", json.dumps(sys.argv[1]))
conf.insert_json5("connect/endpoints", json.dumps([sys.argv[2]]))
conf.insert_json5("listen/endpoints", "[]")
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("scouting/gossip/enabled", "false")
counts, seqs, stamps, lock, done = {}, [], [], threading.Lock(), threading.Event()
import msgpack
def on(sample):
    key = str(sample.key_expr)
    with lock:
        counts[key] = counts.get(key, 0) + 1
    if key.endswith("/operating_state"):
        seqs.append(msgpack.unpackb(sample.payload.to_bytes())["seq"])
    elif key.endswith("/measured_js"):
        stamps.append(msgpack.unpackb(sample.payload.to_bytes())["stamp_mono"])
signal.signal(signal.SIGTERM, lambda *_: done.set())
with zenoh.open(conf) as s:
    sub = s.declare_subscriber("flexbridge/lap1/**", on)
    print("ready", flush=True)
    done.wait()
gaps = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]) if b > a + 1)
window = [min(stamps), max(stamps)] if stamps else [0, 0]
print(json.dumps({"counts": counts, "gaps": gaps, "window": window, "measured": len(set(stamps))}), flush=True)
"""
FLOOR = r"""
import json, sys, time, zenoh
conf = zenoh.Config()
conf.insert_json5("scouting/multicast/enabled", "false")
if sys.argv[1] == "sub":
    conf.insert_json5("listen/endpoints", json.dumps([sys.argv[2]]))
    got = []
    with zenoh.open(conf) as s:
        s.declare_subscriber("floor/x", lambda x: got.append(time.monotonic() - float(bytes(x.payload.to_bytes())[:20])))
        print("ready", flush=True)
        time.sleep(float(sys.argv[3]))
    print(json.dumps(got), flush=True)
else:
    conf.insert_json5("connect/endpoints", json.dumps([sys.argv[2]]))
    with zenoh.open(conf) as s:
        pub = s.declare_publisher("floor/x", express=True, priority=zenoh.Priority.REAL_TIME)
        time.sleep(1.0)
        deadline = time.monotonic() + float(sys.argv[3]) - 2.0
        while time.monotonic() < deadline:
            pub.put(f"{time.monotonic():<20.9f}".encode() + b" " * 44)
            time.sleep(0.01)
"""


def _free_port() -> int:
    from tests.conftest import free_port

    return free_port()


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _flex(*args: str) -> list[str]:
    return [sys.executable, "-m", "flexbridge.common", *args]


def _wait_line(proc: subprocess.Popen[str], word: str, timeout: float = 30.0) -> None:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if word in line:
            return
        if not line and proc.poll() is not None:
            raise RuntimeError(f"{proc.args!r}: exited before {word!r}")
    raise RuntimeError(f"{proc.args!r}: no {word!r} within {timeout} s")


RT = int(os.environ.get("FLEXBRIDGE_E2E_RT", "20"))
"""SCHED_FIFO priority of the slave, the master and the floor's processes, as deployed
(the unit and the demo run at 20; 0 for none). Without it the tail is the scheduler's:
the slave's period p99 was 8.7 ms at 200 Hz, and 5.3 ms with it, in the same session."""


def _chrt() -> list[str]:
    return ["chrt", "-f", str(RT)] if RT and shutil.which("chrt") else []


def zenoh_floor(seconds: float = 6.0) -> list[float]:
    """Bare zenoh-python between two processes: 64-byte puts at 100 Hz, put -> callback."""
    ep = f"tcp/127.0.0.1:{_free_port()}"
    sub = subprocess.Popen(
        [*_chrt(), sys.executable, "-c", FLOOR, "sub", ep, str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    _wait_line(sub, "ready")
    pub = subprocess.Popen([*_chrt(), sys.executable, "-c", FLOOR, "pub", ep, str(seconds)])
    out, _ = sub.communicate(timeout=seconds + 30)
    pub.wait(timeout=30)
    values: list[float] = json.loads(out.strip().splitlines()[-1])
    return values


def i2c_floor() -> float:
    """One Set all speeds frame through the simulated bench the slave runs on (s).

    The bench advances its plant and emulators on every transfer, under the slave's GIL:
    that is part of what a frame costs here, and none of it exists on the Pi.
    """
    from smbus2 import i2c_msg

    from flexbridge.slave.config import SlaveConfig
    from flexbridge.slave.motoron import protocol as p
    from flexbridge.slave.sim.bench import SimBench

    bench = SimBench(SlaveConfig())
    frame = p.set_all_speeds([100, -100], crc=True)

    def write() -> None:
        bench.i2c_rdwr(i2c_msg.write(0x12, frame))

    return per_call_s(write)


def run_one(
    tmp: Path,
    observers: int,
    routed: bool,
    rate_hz: float,
    seconds: float,
    pin: str = "",
    record: bool = False,
    extra_toml: str = "",
    remote_bench: bool = False,
) -> dict[str, Any]:
    """One configuration: returns the slave's trace and the observers' reports."""
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen[str]] = []
    config = tmp / f"slave-{rate_hz:g}.toml"
    config.write_text(f"[loop]\nrate_hz = {rate_hz}\nrealtime_priority = {RT}\n{extra_toml}")
    trace = tmp / f"trace-{observers}-{routed}-{rate_hz:g}.json"
    script = tmp / "e2e.toml"
    script.write_text(
        SCRIPT
        + "".join(SEG.format(tz=(0.5 if i % 2 else -0.5)) for i in range(int(seconds / 0.15)))
    )
    try:
        if routed:
            router = subprocess.Popen(
                _flex("router", "--listen", ep, "--realtime-priority", str(RT)),
                stdout=subprocess.PIPE,
                text=True,
            )
            procs.append(router)
            _wait_line(router, "listening on")
            slave_net = ["--mode", "client", "--connect", ep]
            obs_args = ("client", ep)
            master_net = ["--connect", ep]
        else:
            slave_net = ["--listen", ep]
            obs_args = ("peer", ep)
            master_net = ["--connect", ep]
        taskset = ["taskset", "-c", pin] if pin else []
        hardware: list[str] = []
        if remote_bench:  # the simulated bench in a process of its own, off the slave's GIL
            sock = str(tmp / f"bench-{time.monotonic_ns()}.sock")
            served = subprocess.Popen(
                [*_chrt(), *_flex("sim", "serve", "--socket", sock)],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            procs.append(served)
            _wait_line(served, "serving")
            hardware = ["--hardware", "sim-remote", "--sim-socket", sock]
        slave = subprocess.Popen(
            [
                *taskset,
                *_flex("slave", "--config", str(config), "--trace", str(trace), *hardware),
                *slave_net,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.append(slave)
        _wait_line(slave, "INIT -> IDLE")
        watchers = []
        for _ in range(observers):
            w = subprocess.Popen(
                [sys.executable, "-c", OBSERVER, *obs_args], stdout=subprocess.PIPE, text=True
            )
            watchers.append(w)
        for w in watchers:
            _wait_line(w, "ready")
        recorder = None
        if record:
            rec_net = ["--mode", "client", "--connect", ep] if routed else ["--connect", ep]
            recorder = subprocess.Popen(
                _flex("record", str(tmp / f"soak-{time.monotonic_ns()}.mcap"), *rec_net),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            procs.append(recorder)
            _wait_line(recorder, "recording")
        time.sleep(0.5)
        master = subprocess.Popen(
            _flex(
                "master",
                "--input",
                f"sim:{script}",
                "--quiet",
                "--realtime-priority",
                str(RT),
                *master_net,
            ),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(1.6 + seconds)  # the script: rest, enable, then the back-and-forth
        master.send_signal(signal.SIGTERM)  # zeros, disable, exit
        master.wait(timeout=30)
        time.sleep(0.3)
        reports = []
        for w in watchers:
            w.send_signal(signal.SIGTERM)
        for w in watchers:
            out, _ = w.communicate(timeout=30)
            reports.append(json.loads(out.strip().splitlines()[-1]))
        if recorder is not None:
            recorder.send_signal(signal.SIGINT)
            out, _ = recorder.communicate(timeout=60)
            reports.append({"recorder": " ".join(out.strip().splitlines()[-3:])})
        slave.send_signal(signal.SIGTERM)
        slave.communicate(timeout=30)
        doc: dict[str, Any] = json.loads(trace.read_text())
        doc["observers"] = [r for r in reports if "recorder" not in r]
        doc["recorder"] = next((r["recorder"] for r in reports if "recorder" in r), "")
        return doc
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def _ms(values: list[float]) -> list[str]:
    return [f"{_pct(values, q) * 1e3:.3f}" for q in (0.5, 0.9, 0.99)] + [
        f"{max(values) * 1e3:.3f}" if values else "-"
    ]


def run() -> str:
    """Every configuration, then the tables."""
    seconds = float(os.environ.get("FLEXBRIDGE_E2E_SECONDS", "5"))
    floor = zenoh_floor()
    i2c = i2c_floor()
    floor_p99 = _pct(floor, 0.99) + i2c
    rows, scale = [], []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for rate, routed in ((200.0, False), (200.0, True), (1000.0, False), (1000.0, True)):
            base_cpu = None
            for n in (0, 8, 32):
                doc = run_one(tmp, n, routed, rate, seconds)
                lat = [f - s for s, _, f in doc["commands"]]
                where = ("router" if routed else "peer") + f" {rate:g} Hz"
                p99 = _pct(lat, 0.99)
                if rate == 200.0:
                    rows.append(
                        [where, str(n), str(len(lat)), *_ms(lat), f"{p99 / floor_p99:.2f}x"]
                    )
                periods = doc["periods_s"]
                cpu_cycle = doc["cpu_s"] / max(1, len(periods))  # every thread, from start
                base_cpu = base_cpu or cpu_cycle
                sent = doc["measured_stamps"]
                gaps = sum(o["gaps"] for o in doc["observers"])
                missing = 0
                for o in doc["observers"]:  # within each observer's own window
                    lo, hi = o["window"]
                    expected = sum(1 for t in sent if lo <= t <= hi)
                    missing += max(0, expected - o["measured"])
                scale.append(
                    [
                        where,
                        str(n),
                        f"{cpu_cycle * 1e6:.0f}",
                        f"{cpu_cycle / base_cpu:.2f}x",
                        f"{_pct(periods, 0.99) * 1e3:.2f}",
                        str(gaps),
                        f"{missing}" if n else "-",
                    ]
                )
    head = [
        f"### End to end: report -> frame, with observers (200 Hz, loopback, processes, "
        f"SCHED_FIFO {RT})",
        "",
        f"Floors, same run: zenoh put -> callback p50 {_pct(floor, 0.5) * 1e3:.3f} ms, "
        f"p99 {_pct(floor, 0.99) * 1e3:.3f} ms ({len(floor)} puts); one frame through the "
        "simulated bench (plant and emulators included) "
        f"{i2c * 1e3:.3f} ms; floor p99 = {floor_p99 * 1e3:.3f} ms.",
        "",
        table(
            [
                "topology",
                "observers",
                "commands",
                "p50 [ms]",
                "p90 [ms]",
                "p99 [ms]",
                "max [ms]",
                "p99 / floor",
            ],
            rows,
        ),
        "",
        "### Slave cost as observers grow (same runs)",
        "",
        table(
            [
                "topology",
                "observers",
                "CPU/cycle [us]",
                "vs none",
                "period p99 [ms]",
                "operating_state gaps",
                "measured_js missed",
            ],
            scale,
        ),
    ]
    head += ["", pinned_table(seconds)]
    return "\n".join(head)


PI5_SLOWDOWN = 2.5
"""How much slower a Pi 5 core runs CPython than this machine's, for the projection."""


def pinned_table(seconds: float) -> str:
    """The slave pinned to one core (taskset): CPU per cycle as a share of the period."""
    if shutil.which("taskset") is None:
        return "(taskset not found: no pinned run)"
    rows = []
    with tempfile.TemporaryDirectory() as tmpdir:
        for rate in (200.0, 1000.0):
            doc = run_one(Path(tmpdir), 0, False, rate, seconds, pin="0")
            periods = doc["periods_s"]
            cpu = doc["cpu_s"] / max(1, len(periods))
            share = cpu * rate
            rows.append(
                [
                    f"{rate:g}",
                    f"{cpu * 1e6:.0f}",
                    f"{share * 100:.1f}",
                    f"{_pct(periods, 0.99) * 1e3:.2f}",
                    f"{min(100.0, share * PI5_SLOWDOWN * 100):.0f}",
                ]
            )
    return "\n".join(
        [
            "### The slave pinned to one core (taskset -c 0), no observers; a Pi 5 projection",
            "",
            table(
                [
                    "rate [Hz]",
                    "CPU/cycle [us]",
                    "of the period [%]",
                    "period p99 [ms]",
                    f"Pi 5 at {PI5_SLOWDOWN:g}x slower [%]",
                ],
                rows,
            ),
            "",
            f"The Pi 5 column assumes a Cortex-A76 core {PI5_SLOWDOWN:g}x slower than this "
            "machine's for CPython (an assumption, not a measurement: rerun this table on "
            "the Pi). CPU/cycle is the whole process's (every thread), from start.",
        ]
    )


def soak(seconds: float, observers: int = 32) -> str:
    """``observers`` observers and a recorder for ``seconds``, through a router: the gaps."""
    with tempfile.TemporaryDirectory() as tmpdir:
        doc = run_one(Path(tmpdir), observers, True, 200.0, seconds, record=True)
    sent = doc["measured_stamps"]
    lines = [f"soak: {observers} observers and a recorder, {seconds:g} s, through a router"]
    for i, o in enumerate(doc["observers"]):
        lo, hi = o["window"]
        expected = sum(1 for t in sent if lo <= t <= hi)
        lines.append(
            f"  observer {i}: operating_state gaps {o['gaps']}, measured_js "
            f"{o['measured']}/{expected}"
        )
    lines.append(f"  recorder: {doc['recorder']}")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--soak":
        print(soak(float(sys.argv[2])))
    else:
        print(run())
