"""``flexbridge demo``: the whole system on one machine, end to end, checked.

Separate processes over real Zenoh on loopback: a slave on the simulated bench, a master
driven by a scripted SpaceMouse session, a recorder and a monitor in JSON mode. The
session: enable, bend to about 45 deg, turn the head, open the jaws to about 60 deg and
close them, release, disable; then enable again and, mid-motion, the master is killed
with SIGKILL. The slave must be in FAULT within the watchdog time with every motor
stopped; the demo resets it and ends. It prints a report, writes the recording and its
plot to ``--out``, and exits 0 only if every step behaved (1 otherwise, with the step).

The demo imports neither master nor slave code: it runs them as ``flexbridge`` processes
and reads what they publish, as any user would.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flexbridge.bridges.model3d import CHANNELS as MODEL_CHANNELS
from flexbridge.common.args import error, number, whole_number
from flexbridge.common.keys import DEFAULT_INSTRUMENT
from flexbridge.common.kinematics.gripper import delta_l_for_theta_total
from flexbridge.common.realtime import DEPLOYED_PRIORITY
from flexbridge.console.plot import PlotError, load_series, plot
from flexbridge.console.record import read_messages
from flexbridge.console.topics import TOPICS, parse_channel
from flexbridge.console.watch import percentile
from flexbridge.demos.bimanual import run_bimanual
from flexbridge.demos.children import Child, flexbridge_command, free_port
from flexbridge.demos.procs import (
    DemoError,
    Observed,
    Report,
    bench_speeds,
    follow,
    judge_kill,
    wait_until,
)

DEMO_PRIORITY = DEPLOYED_PRIORITY
"""SCHED_FIFO priority of the demo's slave and master, where the machine allows it."""
BEND_DEG = 45.0
OPEN_DEG = 60.0
# the master's defaults: 0.5 rad/s bending and 1 mm/s slider at full deflection, dead zone 0.08
_DZ = 0.08


def _rate(deflection: float, full: float) -> float:
    return full * (abs(deflection) - _DZ) / (1 - _DZ)


def session_script() -> str:
    """The scripted SpaceMouse session (TOML), timed for the targets with the defaults."""
    bend_s = math.radians(BEND_DEG) / _rate(0.6, 0.5) + 0.2  # + the ramps: filter, board accel
    open_mm = delta_l_for_theta_total(math.radians(OPEN_DEG))
    open_s = open_mm / _rate(0.9, 1.0) + 0.06
    segments: list[tuple[str, float, dict[str, Any]]] = [
        ("rest: the master streams zeros", 1.0, {}),
        ("left button: enable", 0.2, {"buttons": ["left"]}),
        ("", 0.4, {}),
        (f"tilt right: bend to about {BEND_DEG:g} deg", bend_s, {"ry": 0.6}),
        ("twist: turn the head", 1.5, {"rz": 0.5}),
        (f"pull up: open the jaws to about {OPEN_DEG:g} deg", open_s, {"tz": -0.9}),
        ("push down: close them", open_s + 0.5, {"tz": 0.9}),
        ("release", 0.5, {}),
        ("right button: disable", 0.2, {"buttons": ["right"]}),
        ("", 0.6, {}),
        ("left button: enable again", 0.2, {"buttons": ["left"]}),
        ("", 0.4, {}),
        ("twist back: the master is killed during this", 6.0, {"rz": -0.5}),
    ]
    lines = ['format = "split"', "logical_max = 350", ""]
    for comment, seconds, axes in segments:
        lines.append("[[segment]]" + (f"  # {comment}" if comment else ""))
        lines.append(f"seconds = {seconds:.3f}")
        for key, value in axes.items():
            lines.append(f"{key} = {json.dumps(value)}")
        lines.append("")
    return "\n".join(lines)


def run(  # noqa: PLR0915 - the demo's steps, in order
    out: Path, report: Report, motion_s: float = 1.5, realtime_priority: int = 0
) -> None:
    """The demo's steps; raises DemoError at the first that misbehaves."""
    out.mkdir(parents=True, exist_ok=True)
    recording, image = out / "demo.mcap", out / "demo.png"
    for old in (recording, image):
        old.unlink(missing_ok=True)
    script = out / "demo_session.toml"
    script.write_text(session_script(), encoding="utf-8")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # the master opens no listener and the slave relays for no one, so the recorder
    # listens on a loopback port of its own and the master is told to reach it too: the
    # recording then holds the commands as well as the slave's state
    record_endpoint = f"tcp/127.0.0.1:{free_port()}"
    sock = out / "bench.sock"
    connect = ["--connect", endpoint]
    rt = ["--realtime-priority", str(realtime_priority)]
    children: list[Child] = []
    observed = Observed()

    def start(name: str, args: list[str]) -> Child:
        child = Child(flexbridge_command(*args), name=name, log=out / f"{name}.log")
        children.append(child)
        return child

    try:
        report.doing = "starting the slave on the simulated bench (its boards' checks)"
        slave = start("slave", ["slave", "--listen", endpoint, "--sim-socket", str(sock), *rt])
        if not slave.wait_line("INIT -> IDLE", 20):
            raise DemoError("the slave did not reach IDLE (see slave.log)")
        report.append(f"slave on the simulated bench, listening on {endpoint}: IDLE")
        report.append("slave's " + _realtime_line(out / "slave.log"))
        report.doing = "starting the recorder and the monitor"
        recorder = start(
            "record", ["record", str(recording), *connect, "--listen", record_endpoint]
        )
        monitor = start("monitor", ["monitor", "--json", *connect])
        threading.Thread(target=follow, args=(monitor, observed.take), daemon=True).start()
        if not recorder.wait_line("recording", 20):
            raise DemoError("the recorder did not start (see record.log)")
        wait_until(lambda: observed.states, 20, "the monitor's first state")
        time.sleep(0.3)
        report.doing = "starting the master and its scripted SpaceMouse"
        master = start(
            "master",
            [
                "master",
                "--input",
                f"sim:{script}",
                "--quiet",
                *rt,
                *connect,
                "--connect",
                record_endpoint,
            ],
        )
        report.doing = "waiting for the scripted enable (the master's first commands)"
        wait_until(
            lambda: observed.state() == "TELEOP", 20, "TELEOP after the enable button", observed
        )
        report.append("master (scripted SpaceMouse): enable accepted, TELEOP")
        report.append("master's " + _realtime_line(out / "master.log"))
        report.doing = "the scripted session: bend, turn the head, open and close the jaws"
        wait_until(
            lambda: "IDLE" in observed.path()[2:], 60, "the disable button (back to IDLE)", observed
        )
        report.append("first session done: the disable button, IDLE (judged at the end)")
        report.doing = "the second enable"
        wait_until(
            lambda: observed.path()[-1] == "TELEOP" and observed.path().count("TELEOP") >= 2,
            20,
            "the second enable",
            observed,
        )
        report.doing = "the second session, moving: the master is killed mid-motion"
        until = time.monotonic() + motion_s  # mid-motion; a FAULT before the kill is named
        wait_until(
            lambda: time.monotonic() >= until, motion_s + 1, "the kill, mid-motion", observed
        )
        kill = master.kill_now()
        killed = kill[0]
        master.stop(signal.SIGKILL)
        wait_until(lambda: observed.state() == "FAULT", 5, "FAULT after the master was killed")
        cause = observed.states[-1][1]["fault"]
        report.append(f"master killed with SIGKILL mid-motion: FAULT {cause} (timed at the end)")
        report.doing = "the motors' speeds, then the reset"
        speeds = bench_speeds(sock)
        report.append(f"every motor stopped: board speeds {speeds}")
        if any(speeds):
            raise DemoError(f"motors still turning in FAULT: {speeds}")
        ctl = subprocess.run(
            flexbridge_command("ctl", "reset", *connect),
            capture_output=True,
            text=True,
            timeout=20,
            check=False,
        )
        report.append(f"flexbridge ctl reset: {ctl.stdout.strip() or ctl.stderr.strip()}")
        if ctl.returncode != 0:
            raise DemoError("reset was refused")
        wait_until(lambda: observed.state() == "IDLE", 5, "IDLE after reset")
    finally:
        for child in reversed(children):
            if child.p.poll() is None:
                child.stop(signal.SIGINT if child.name == "record" else signal.SIGTERM)
    # judged after the fact, from what the slave published and the recorder kept whole: the
    # live monitor only paces the steps, since at a console's priority it can lag seconds
    report.doing = "judging the recording and drawing its plot"
    judge_kill(
        recording, DEFAULT_INSTRUMENT, kill, "the master killed mid-motion", report, slack_s=0.010
    )
    _judge_recording(recording, killed, report)
    _summarize_recording(recording, image, report)


def _judge_recording(recording: Path, killed: float, report: Report) -> None:
    """The motion, the states and the final joints, from the slave's own messages.

    The first session (its first TELEOP to the IDLE after it) must bend about
    ``BEND_DEG`` and open the jaws about ``OPEN_DEG`` and close them again; no FAULT may come
    before ``killed``.
    """
    states: list[dict[str, Any]] = []
    measured: list[tuple[float, list[float]]] = []
    jaw: list[tuple[float, float]] = []
    for rec in read_messages(recording):
        where = parse_channel(rec.topic)
        topic, d = (where[1] if where else ""), rec.data
        if topic == "operating_state":
            states.append(d)
        elif topic == "measured_js" and d.get("position"):
            measured.append((d["stamp_mono"], d["position"]))
        elif topic == "jaw/scissor":
            jaw.append((d["stamp_mono"], d["theta_total"]))
    on = next((s["stamp_mono"] for s in states if s["fsm_state"] == "TELEOP"), math.inf)
    off = next(
        (s["stamp_mono"] for s in states if s["stamp_mono"] > on and s["fsm_state"] == "IDLE"),
        -math.inf,
    )
    first = [p for t, p in measured if on <= t <= off]
    jaws = [math.degrees(a) for t, a in jaw if on <= t <= off]
    if not first or not jaws:
        raise DemoError("the recording holds no motion of the first session (TELEOP to IDLE)")
    bend_max = max(math.degrees(p[0]) for p in first)
    head_max = max(math.degrees(p[1]) for p in first)
    jaw_max, jaw_end = max(jaws), jaws[-1]
    report.append(
        f"first session, from the recording: bend reached {bend_max:.1f} deg (asked about "
        f"{BEND_DEG:g}); head turned {head_max:.1f} deg"
    )
    report.append(
        f"jaws opened to {jaw_max:.1f} deg (asked about {OPEN_DEG:g}) "
        f"and closed to {jaw_end:.1f} deg"
    )
    if abs(bend_max - BEND_DEG) > 0.2 * BEND_DEG:
        raise DemoError(f"bending reached {bend_max:.1f} deg, not about {BEND_DEG:g}")
    if abs(jaw_max - OPEN_DEG) > 0.2 * OPEN_DEG or jaw_end > 5.0:
        raise DemoError(f"the jaws went to {jaw_max:.1f} deg and back to {jaw_end:.1f}")
    path: list[str] = []
    for s in states:
        if not path or path[-1] != s["fsm_state"]:
            path.append(s["fsm_state"])
    report.append("states passed through: " + " -> ".join(path))
    final = measured[-1][1]
    values = (
        math.degrees(final[0]),
        math.degrees(final[1]),
        final[2] * 1000,
        math.degrees(final[3]),
    )
    report.append(
        "final joints: "
        + ", ".join(
            f"{n} {v:.2f} {u}"
            for n, v, u in zip(
                ("q1", "q2", "q3", "q4"), values, ("deg", "deg", "mm", "deg"), strict=True
            )
        )
    )
    unexpected = [s for s in states if s["fsm_state"] == "FAULT" and s["stamp_mono"] < killed]
    if unexpected:
        raise DemoError(f"an unexpected FAULT before the kill: {unexpected[0]['fault']}")


def _interrupted(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def _realtime_line(log: Path) -> str:
    """What a child logged about its realtime scheduling (its own line, granted or not)."""
    for line in log.read_text(encoding="utf-8", errors="replace").splitlines():
        if "realtime scheduling:" in line:
            return line.split("realtime scheduling:", 1)[1].strip().split(";")[0]
    return "scheduling: not reported"


def _summarize_recording(recording: Path, image: Path, report: Report) -> None:
    counts: dict[str, int] = {}
    sent: dict[tuple[str, int], int] = {}
    echo: list[float] = []
    for rec in read_messages(recording):
        where = parse_channel(rec.topic)
        if where is None:  # the 3D model's channels are derived, not the slave's topics
            _, sep, model = rec.topic.rpartition("/3d/")
            if sep and f"3d/{model}" in MODEL_CHANNELS:
                counts[f"3d/{model}"] = counts.get(f"3d/{model}", 0) + 1
            continue
        topic = where[1]
        counts[topic] = counts.get(topic, 0) + 1
        d = rec.data
        if topic == "servo_jv":
            sent[(d["master"], d["seq"])] = rec.log_time_ns
        elif topic == "setpoint_js" and d.get("seq") is not None:
            t0 = sent.pop((d["master"], d["seq"]), None)
            if t0 is not None:
                echo.append((rec.log_time_ns - t0) / 1e6)
    missing = [t for t in (*TOPICS, *MODEL_CHANNELS) if t not in counts]
    report.append(
        f"recorded {recording}: "
        + ", ".join(f"{t} {n}" for t, n in counts.items())
        + (f"; missing {missing}" if missing else "")
    )
    if missing:
        raise DemoError(f"the recording has no {missing}")
    if echo:
        ordered = sorted(echo)
        report.append(
            f"command round trip (servo_jv -> its setpoint_js echo, at the recorder): "
            f"p50 {percentile(ordered, 0.5):.2f} ms, p99 {percentile(ordered, 0.99):.2f} ms"
            f" over {len(echo)} commands"
        )
    try:
        plot(load_series(recording), image, title="flexbridge demo")
        report.append(f"plot: {image}")
    except PlotError as e:
        report.append(f"plot skipped: {e}")


def main(argv: Sequence[str] | None = None, prog: str = "flexbridge demo") -> int:
    """Entry point of ``flexbridge demo``."""
    parser = argparse.ArgumentParser(
        prog=prog, description="The whole system on this machine, end to end, checked."
    )
    parser.add_argument(
        "--out", default="out/demo", help="directory for the recording, plot and logs"
    )
    parser.add_argument(
        "--realtime-priority",
        type=whole_number(0, 99),
        default=DEMO_PRIORITY,
        metavar="N",
        help="SCHED_FIFO priority for the slave and the master where the machine allows it "
        f"(0: none; default {DEMO_PRIORITY})",
    )
    parser.add_argument(
        "--bimanual",
        action="store_true",
        help="two instruments (lap1, lap2) and two scripted SpaceMice through one router: "
        "each hand moves only its instrument, and killing one master faults only its own",
    )
    parser.add_argument(
        "--duration",
        type=number(0.3, 5.0),
        default=1.5,
        help="seconds of motion before the master is killed (0.3..5)",
    )
    args = parser.parse_args(argv)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        return error(prog, f"--out {args.out}: exists and is not a directory", 2)
    out = Path(args.out)
    report = Report()
    started = time.monotonic()
    # SIGTERM and SIGHUP end the demo like Ctrl-C: through run()'s cleanup, which stops
    # every child process (without it they would outlive the demo)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _interrupted)
    report.say(
        "flexbridge demo --bimanual: two slaves, two masters, a router, a recorder and a "
        "monitor as processes over Zenoh on loopback"
        if args.bimanual
        else "flexbridge demo: slave, master, recorder and monitor as processes over Zenoh "
        "on loopback"
    )
    try:
        if args.bimanual:
            run_bimanual(out, report, args.realtime_priority)
        else:
            run(out, report, args.duration, args.realtime_priority)
    except DemoError as e:
        report.close()
        print(f"{prog}: FAILED: {e} (logs in {out}/)", file=sys.stderr, flush=True)
        hint = failure_hint(str(e))
        if hint:
            print(f"{prog}: {hint}", file=sys.stderr, flush=True)
        return 1
    finally:
        report.close()
    report.say(f"  every step behaved ({time.monotonic() - started:.1f} s)")
    report.say(next_steps(out, args.bimanual))
    return 0


PAUSED = ("the machine paused", "the hypervisor took the CPUs", "machine stopped running it")


def failure_hint(why: str) -> str:
    """What to do after a failure the demo did not cause (a machine pause, a busy machine)."""
    if any(p in why for p in PAUSED):
        return (
            "this machine (or its host) paused the demo's processes: that is the machine's "
            "doing, not flexbridge's or the instrument's. Run it again (make demo); on a VM "
            "that pauses often, give it dedicated CPUs"
        )
    if "other programs kept the CPUs busy" in why:
        return (
            "other programs kept this machine's CPUs busy. Run it again when they are done, "
            "or grant realtime priority (docs/slave.md, Realtime scheduling)"
        )
    return ""


def next_steps(out: Path, bimanual: bool) -> str:
    """The three things to try after a demo that behaved."""
    recording = out / ("bimanual.mcap" if bimanual else "demo.mcap")
    lines = [
        "next:",
        "  1. run the parts yourself, each in its own terminal:",
        f"       flexbridge slave --realtime-priority {DEPLOYED_PRIORITY}",
        "       flexbridge monitor",
        "       flexbridge master --input sim:docs/examples/spacemouse_demo.toml "
        f"--realtime-priority {DEPLOYED_PRIORITY}",
        f"  2. open the recording {recording} in Foxglove (Open local file) with the layout "
        f"that flexbridge foxglove --layout > {out}/layout.json writes: its 3D panel plays "
        "the instrument back as it moved (docs/foxglove.md); or draw it again: "
        f"flexbridge plot {recording} -o {out}/again.png",
        "  3. the real thing: docs/network.md (two machines, TLS and access rules) and "
        "deploy/README.md (the slave on a Raspberry Pi under systemd)",
    ]
    return "\n".join(lines)
