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

* bare zenoh-python, one process putting command-sized payloads at the SpaceMouse's
  report rate to another;
* the least a Python slave can do with the command (``bench/programs/pipeline.py``): decode it in
  Zenoh's callback, hand it to a loop thread, write one frame through the simulated bench;
* one Set all speeds frame through the simulated bench, as the slave meets it.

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

from bench._procs import flex, free_port, wait_line
from bench._timing import pct, spread, table, verdict
from flexbridge.common.realtime import DEPLOYED_PRIORITY
from flexbridge.master.sim import SPLIT_PERIOD_S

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


def program(name: str) -> list[str]:
    """The command line of ``bench/programs/NAME.py`` with this interpreter (run, as every
    benchmark, from the checkout's root): an observer, the bare Zenoh floor, the pipeline."""
    return [sys.executable, "-m", f"bench.programs.{name}"]


RT = int(os.environ.get("FLEXBRIDGE_E2E_RT", str(DEPLOYED_PRIORITY)))
"""SCHED_FIFO priority of the slave, the master and the floor's processes, as deployed
(the unit and the demo run at 20; 0 for none). Without it the tail is the scheduler's:
the slave's period p99 was 8.7 ms at 200 Hz, and 5.3 ms with it, in the same session."""


def _chrt() -> list[str]:
    return ["chrt", "-f", str(RT)] if RT and shutil.which("chrt") else []


def command_size() -> int:
    """The bytes of one servo_jv as the master sends it."""
    from flexbridge.common.messages import ServoJv

    cmd = ServoJv(
        seq=10**6,
        stamp_mono=time.monotonic(),
        master="master1",
        velocity=(0.1, -0.2, 0.01, -0.4),
        deadman=True,
    )
    return len(cmd.encode())


def _pair(name: str, sub_mode: str, seconds: float, *pub_args: str) -> list[float]:
    """Program ``name`` as a subscriber process and a publisher process; the subscriber's list."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sub = subprocess.Popen(
        [*_chrt(), *program(name), sub_mode, ep, str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    wait_line(sub, "ready")
    pub = subprocess.Popen([*_chrt(), *program(name), "pub", ep, str(seconds), *pub_args])
    out, _ = sub.communicate(timeout=seconds + 30)
    pub.wait(timeout=30)
    values: list[float] = json.loads(out.strip().splitlines()[-1])
    return values


def zenoh_floor(seconds: float = 6.0) -> list[float]:
    """Bare zenoh-python between two processes, put -> callback: payloads of a command's
    size at the SpaceMouse's report rate (one report every 8 ms), as the master sends."""
    return _pair("floor", "sub", seconds, str(command_size()), str(SPLIT_PERIOD_S))


def pipeline_floor(mode: str, seconds: float = 6.0) -> list[float]:
    """``bench/programs/pipeline.py`` between two processes (``handoff`` or ``inline``)."""
    return _pair("pipeline", mode, seconds, str(SPLIT_PERIOD_S))


def i2c_floor(frames: int = 400) -> float:
    """One Set all speeds frame through the simulated bench, as the slave meets it (s).

    The bench runs its stepping thread and each write comes 2-4 ms after the last, as a
    command does between the slave's ticks, so the write steps the plant as it does in
    the slave; the median of ``frames`` writes. None of this exists on the Pi, where the
    frame is the bus's own time instead (7 bytes with the address: about 0.65 ms at
    100 kHz, 0.16 ms at 400 kHz, with the GIL released).
    """
    import random

    from smbus2 import i2c_msg

    from flexbridge.slave.config import SlaveConfig
    from flexbridge.slave.motoron import protocol as p
    from flexbridge.slave.sim.bench import SimBench

    bench = SimBench(SlaveConfig())
    bench.start()
    frame = p.set_all_speeds([100, -100], crc=True)
    rng = random.Random(13)
    took = []
    try:
        for _ in range(frames):
            time.sleep(rng.uniform(0.002, 0.004))
            t = time.perf_counter()
            bench.i2c_rdwr(i2c_msg.write(0x12, frame))
            took.append(time.perf_counter() - t)
    finally:
        bench.stop()
    return pct(took, 0.5)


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
    motion: str = "",
    slave_args: tuple[str, ...] = (),
) -> dict[str, Any]:
    """One configuration: returns the slave's trace and the observers' reports.

    ``motion``: the scripted puck after the enable (:func:`motion_script`); by default
    the gripper's axis back and forth. ``slave_args``: more of the slave's options.
    """
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen[str]] = []
    config = tmp / f"slave-{rate_hz:g}.toml"
    config.write_text(f"[loop]\nrate_hz = {rate_hz}\nrealtime_priority = {RT}\n{extra_toml}")
    trace = tmp / f"trace-{observers}-{routed}-{rate_hz:g}.json"
    script = tmp / "e2e.toml"
    script.write_text(
        SCRIPT
        + (
            motion
            or "".join(SEG.format(tz=(0.5 if i % 2 else -0.5)) for i in range(int(seconds / 0.15)))
        )
    )
    try:
        if routed:
            router = subprocess.Popen(
                flex("router", "--listen", ep, "--realtime-priority", str(RT)),
                stdout=subprocess.PIPE,
                text=True,
            )
            procs.append(router)
            wait_line(router, "listening on")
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
                [*_chrt(), *flex("sim", "serve", "--socket", sock)],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            procs.append(served)
            wait_line(served, "serving")
            hardware = ["--hardware", "sim-remote", "--sim-socket", sock]
        slave = subprocess.Popen(
            [
                *taskset,
                *flex("slave", "--config", str(config), "--trace", str(trace), *hardware),
                *slave_net,
                *slave_args,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.append(slave)
        wait_line(slave, "INIT -> IDLE")
        watchers = []
        for _ in range(observers):
            w = subprocess.Popen(
                [*program("observer"), *obs_args], stdout=subprocess.PIPE, text=True
            )
            watchers.append(w)
        for w in watchers:
            wait_line(w, "ready")
        recorder = None
        if record:
            rec_net = ["--mode", "client", "--connect", ep] if routed else ["--connect", ep]
            recorder = subprocess.Popen(
                flex("record", str(tmp / f"soak-{time.monotonic_ns()}.mcap"), *rec_net),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            procs.append(recorder)
            wait_line(recorder, "recording")
        time.sleep(0.5)
        master = subprocess.Popen(
            flex(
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
    return [f"{pct(values, q) * 1e3:.3f}" for q in (0.5, 0.9, 0.99)] + [
        f"{max(values) * 1e3:.3f}" if values else "-"
    ]


def run() -> str:
    """Every configuration, then the tables."""
    seconds = float(os.environ.get("FLEXBRIDGE_E2E_SECONDS", "5"))
    floor = zenoh_floor()
    i2c = i2c_floor()
    floor_p99 = pct(floor, 0.99) + i2c
    handoff = pipeline_floor("handoff")
    inline = pipeline_floor("inline")
    pipe_p99 = pct(handoff, 0.99)
    rows, scale = [], []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for rate, routed in ((200.0, False), (200.0, True), (1000.0, False), (1000.0, True)):
            base_cpu = None
            for n in (0, 8, 32):
                doc = run_one(tmp, n, routed, rate, seconds)
                lat = [f - s for s, _, f, frames, _ in doc["commands"] if frames]
                where = ("router" if routed else "peer") + f" {rate:g} Hz"
                p99 = pct(lat, 0.99)
                if rate == 200.0:
                    rows.append(
                        [
                            where,
                            str(n),
                            str(len(lat)),
                            *_ms(lat),
                            f"{p99 / floor_p99:.2f}x",
                            f"{p99 / pipe_p99:.2f}x",
                        ]
                    )
                if rate == 200.0 and n == 0:
                    verdict(
                        f"report -> frame p99 <= 1.5x (zenoh floor + frame), {where}",
                        p99 <= 1.5 * floor_p99,
                        f"{p99 * 1e3:.2f} ms = {p99 / floor_p99:.2f}x",
                    )
                periods = doc["periods_s"]
                cpu_cycle = doc["cpu_s"] / max(1, len(periods))  # from the loop's start
                base_cpu = base_cpu or cpu_cycle
                sent = doc["measured_stamps"]
                gaps = sum(o["gaps"] for o in doc["observers"])
                missing = 0
                for o in doc["observers"]:  # within each observer's own window
                    lo, hi = o["window"]
                    expected = sum(1 for t in sent if lo <= t <= hi)
                    missing += max(0, expected - o["measured"])
                if n == 32 and routed:
                    verdict(
                        f"slave CPU with 32 observers through a router <= 1.2x none, {where}",
                        cpu_cycle <= 1.2 * base_cpu,
                        f"{cpu_cycle / base_cpu:.2f}x",
                    )
                if n:
                    verdict(
                        f"0 missed samples, {n} observers, {where}",
                        missing == 0,
                        f"{missing} measured_js missed, {gaps} operating_state gaps",
                    )
                scale.append(
                    [
                        where,
                        str(n),
                        f"{cpu_cycle * 1e6:.0f}",
                        f"{cpu_cycle / base_cpu:.2f}x",
                        f"{pct(periods, 0.99) * 1e3:.2f}",
                        str(gaps),
                        f"{missing}" if n else "-",
                    ]
                )
    head = [
        f"### End to end: report -> frame, with observers (200 Hz, loopback, processes, "
        f"SCHED_FIFO {RT})",
        "",
        f"Floors, same run: zenoh put -> callback p50 {pct(floor, 0.5) * 1e3:.3f} ms, "
        f"p99 {pct(floor, 0.99) * 1e3:.3f} ms ({len(floor)} puts of {command_size()} B every "
        f"{SPLIT_PERIOD_S * 1e3:g} ms); one frame through the simulated bench as the slave "
        f"meets it (plant step and emulator) {i2c * 1e3:.3f} ms; floor p99 = "
        f"{floor_p99 * 1e3:.3f} ms (the target is 1.5x this).",
        "",
        "The least a Python slave can do, same run (put -> frame: decode in Zenoh's callback, "
        "hand to a loop thread, one frame through the simulated bench): p50 "
        f"{pct(handoff, 0.5) * 1e3:.3f} ms, p99 {pipe_p99 * 1e3:.3f} ms "
        f"({pipe_p99 / floor_p99:.2f}x the floor); with the frame written in the callback "
        f"(no hand-off) p50 {pct(inline, 0.5) * 1e3:.3f} ms, p99 "
        f"{pct(inline, 0.99) * 1e3:.3f} ms.",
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
                "p99 / least Python",
            ],
            rows,
        ),
        "",
        "### Slave cost as observers grow (same runs)",
        "",
        "CPU/cycle: the slave process's CPU (every thread: the loop, Zenoh's callbacks and "
        "runtime) from the loop's start to its end, less the simulated bench's, per cycle.",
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
    head += ["", axis_table(seconds), "", pinned_table(seconds)]
    return "\n".join(head)


AXES = {"q1 bend": "ry", "q2 head": "rz", "q3 gripper": "tz", "q4 rod": "rx"}
"""Each joint and the SpaceMouse axis the default mapping drives it from."""


def motion_script(axis: str, moving: bool, seconds: float) -> str:
    """The puck after the enable: ``axis`` back and forth every 0.15 s, or held at half."""
    if not moving:
        return f"[[segment]]\nseconds = {seconds:g}\n{axis} = 0.5\n"
    return "".join(
        f"[[segment]]\nseconds = 0.15\n{axis} = {0.5 if i % 2 else -0.5}\n"
        for i in range(int(seconds / 0.15))
    )


def counted(doc: dict[str, Any], moving: bool) -> tuple[list[tuple[float, float]], dict[str, int]]:
    """The latencies a surgeon feels, and which commands they count.

    Moving: report -> the frame that carries its speeds, for each command that changed a
    speed. Held: report -> applied, for every command (the board has its speeds already:
    no frame is needed). The stamp is the master's, taken as it publishes the report it
    has just read and filtered. Each latency in two parts: stamp -> arrival (the transport,
    and the slave's Zenoh callback waiting for its turn at the GIL) and arrival -> applied
    (the hand-off to the loop, the control law and the frame).
    """
    rows = doc["commands"]
    seqs = [r[4] for r in rows]
    framed = [r for r in rows if r[3]]
    use = framed if moving else rows
    counts = {
        "sent": (max(seqs) - min(seqs) + 1) if seqs else 0,
        "applied": len(rows),
        "changed a speed": len(framed),
    }
    return [(arrival - stamp, applied - arrival) for stamp, arrival, applied, *_ in use], counts


def axis_table(seconds: float, rounds: int = 3) -> str:
    """Every joint, moving and held, peer to peer at 200 Hz, against the floor of each round.

    The configurations are interleaved round by round; each round measures its own zenoh
    floor and frame first. Figures: the median of the rounds' p50 and p99 with their
    min-max; the ratio is each round's p99 over that round's floor + one frame.
    """
    results: dict[tuple[str, bool], list[tuple[list[float], dict[str, int]]]] = {}
    floors: list[tuple[float, float, float]] = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for _ in range(rounds):
            zenoh, frame = pct(zenoh_floor(4.0), 0.99), i2c_floor(200)
            floor = zenoh + frame
            floors.append((zenoh, frame, pct(pipeline_floor("handoff", 4.0), 0.99)))
            for joint, axis in AXES.items():
                for moving in (True, False):
                    doc = run_one(
                        tmp, 0, False, 200.0, seconds, motion=motion_script(axis, moving, seconds)
                    )
                    parts, counts = counted(doc, moving)
                    lat = [a + b for a, b in parts]
                    p99 = pct(lat, 0.99)
                    figures = [
                        pct(lat, 0.5),
                        p99,
                        p99 / floor,
                        pct([a for a, _ in parts], 0.99),
                        pct([b for _, b in parts], 0.99),
                    ]
                    results.setdefault((joint, moving), []).append((figures, counts))

    rows = []
    for (joint, moving), runs in results.items():
        ratio = sorted(f[2] for f, _ in runs)[len(runs) // 2]
        verdict(
            f"p99 <= 1.5x (zenoh floor + frame), {joint} {'moving' if moving else 'held'}",
            ratio <= 1.5,
            f"{ratio:.2f}x (median of {len(runs)} rounds)",
        )
        c = runs[0][1]
        rows.append(
            [
                joint,
                "moving" if moving else "held",
                "report -> frame" if moving else "report -> applied",
                f"{c['sent']} / {c['applied']} / {c['changed a speed']}",
                spread([f[0] for f, _ in runs], ".2f", 1e3),
                spread([f[1] for f, _ in runs], ".2f", 1e3),
                spread([f[2] for f, _ in runs], ".2f"),
                spread([f[3] for f, _ in runs], ".2f", 1e3),
                spread([f[4] for f, _ in runs], ".2f", 1e3),
            ]
        )
    zenoh_s = spread([f[0] for f in floors], ".2f", 1e3)
    frame_s = spread([f[1] for f in floors], ".3f", 1e3)
    least_s = spread([f[2] for f in floors], ".2f", 1e3)
    return "\n".join(
        [
            f"### Report -> frame by joint, moving and held (peer to peer, 200 Hz, SCHED_FIFO "
            f"{RT}, {rounds} interleaved rounds)",
            "",
            "Moving: the axis back and forth every 0.15 s; counted, each command that changed a "
            "speed, from the master's stamp to its frame. Held: the axis held at half; counted, "
            "every command, from its stamp to its application (no frame is needed: the board "
            "has its speed). Commands: sent by the master (its seq range) / applied by the "
            "slave / changed a speed, in the first round. Ratio: each round's p99 over that "
            "round's zenoh floor p99 + one frame through the simulated bench. The last two "
            "columns split the p99: stamp -> arrival (the transport, and the slave's Zenoh "
            "callback waiting for the GIL) and arrival -> applied (hand-off, control law, "
            "frame).",
            "",
            f"Floors of the rounds (median, min-max): zenoh put -> callback p99 {zenoh_s} ms; "
            f"one frame through the simulated bench {frame_s} ms; the least a Python slave can "
            f"do (decode in the callback, hand to a loop thread, one frame) p99 {least_s} ms.",
            "",
            table(
                [
                    "joint",
                    "puck",
                    "counted",
                    "commands",
                    "p50 [ms]",
                    "p99 [ms]",
                    "p99 / (floor + frame)",
                    "p99 stamp -> arrival [ms]",
                    "p99 arrival -> applied [ms]",
                ],
                rows,
            ),
        ]
    )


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
                    f"{pct(periods, 0.99) * 1e3:.2f}",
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
            "the Pi). CPU/cycle is the whole process's (every thread) from the loop's start, "
            "less the simulated bench's own CPU (which the Pi does not run).",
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
    elif len(sys.argv) >= 2 and sys.argv[1] == "--axes":
        print(axis_table(float(sys.argv[2]) if len(sys.argv) > 2 else 5.0))
    else:
        print(run())
