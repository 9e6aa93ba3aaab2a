"""Speed follows the link over a real impaired link: flexbridge netem between real processes.

The slave listens on loopback; the master reaches it only through ``flexbridge netem``; a
recorder connects to the slave directly. The delay rises in steps (each smaller than the
command timeout, as a queue builds, so that the rise itself is not a silence): the
recorded speed scale steps down, the applied rod speed follows, nothing faults while the
commands arrive; then the blackhole, and the slave faults on silence within its timeout.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from flexbridge.console.record import read_messages
from flexbridge.demos.children import free_port
from tests.processes import AS_DEPLOYED, Proc, flexbridge, master_command

TIMEOUT_S = 0.100  # the slave's default watchdog.command_timeout_ms


def _set(ctl: Path, *changes: str) -> float:
    """Change the proxy; the time it returned (the change took effect before that)."""
    return _set_between(ctl, *changes)[1]


def _set_between(ctl: Path, *changes: str) -> tuple[float, float]:
    """Change the proxy: (before, after), the times between which the change took effect.

    The change is made while ``flexbridge netem set`` runs, which takes its start-up and
    its exit (a second or more on a busy machine): a fault that follows the change can
    come before the command returns.
    """
    before = time.time()
    subprocess.run(
        flexbridge("netem", "set", "--control", str(ctl), *changes),
        check=True,
        capture_output=True,
    )
    return before, time.time()


def test_speed_steps_down_with_the_delay_and_faults_only_when_commands_stop(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    # the slave and the master as deployed (SCHED_FIFO): on a busy machine a slave at a
    # console's priority overruns its loop, a true fault that is not this test's subject
    procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED)).expect("INIT -> IDLE")
    port, ctl, out = free_port(), tmp_path / "netem.sock", tmp_path / "link.mcap"
    slave_port = loopback_endpoint.rsplit(":", 1)[1]
    procs(
        flexbridge(
            "netem",
            "--listen",
            f"127.0.0.1:{port}",
            "--upstream",
            f"127.0.0.1:{slave_port}",
            "--control",
            str(ctl),
        )
    ).expect("netem: 127.0.0.1")
    recorder = procs(flexbridge("record", str(out), "--connect", loopback_endpoint))
    recorder.expect("recording")
    master = procs(
        master_command(
            f"tcp/127.0.0.1:{port}", 0, 0, 0, 3.0, extra=("--reverse-every", "0.4", *AS_DEPLOYED)
        )
    )
    master.expect("ENABLED")
    time.sleep(2.5)  # full speed
    steps = {}
    for delay in (20, 40, 60, 80, 100, 120, 140, 160, 180, 200):  # ms each way
        steps[delay] = _set(ctl, f"delay_ms={delay}")
        time.sleep(0.6 if delay not in (40, 100, 200) else 3.0)  # settle at 40, 100, 200
    cut_from, cut = _set_between(ctl, "blackhole=true")
    time.sleep(1.5)
    recorder.kill(signal.SIGINT)
    assert recorder.p.wait(timeout=20) == 0

    msgs = list(read_messages(out))
    link = [
        (m.publish_time_ns / 1e9, m.data)
        for m in msgs
        if m.topic.endswith("/link/quality") and m.data["observer"] == "slave"
    ]
    states = [
        (m.publish_time_ns / 1e9, m.data) for m in msgs if m.topic.endswith("/operating_state")
    ]
    setpoints = [
        (m.publish_time_ns / 1e9, m.data) for m in msgs if m.topic.endswith("/setpoint_js")
    ]

    # no FAULT while the commands arrived, however slow the link (its cause named if one came)
    enabled = next(t for t, d in states if d["fsm_state"] == "TELEOP")
    early = [d for t, d in states if enabled <= t < cut_from and d["fsm_state"] != "TELEOP"]
    assert not early, (early[0]["fault"], early[0]["fault_detail"])

    def scale_at(t0: float, t1: float) -> list[float]:
        return [d["speed_scale"] for t, d in link if t0 <= t <= t1]

    def rod_peak(t0: float, t1: float) -> float:
        return max(abs(float(d["velocity"][3])) for t, d in setpoints if t0 <= t <= t1)

    # full speed on the bare link; then it steps down as the round trip grows
    before = steps[20] - 1.0
    assert min(scale_at(before - 1.0, before)) == 1.0
    assert rod_peak(before - 1.0, before) > 2.9
    at_40 = scale_at(steps[60] - 1.0, steps[60])  # rtt ~80 ms: 1 - 0.75 * 50 / 120 = 0.69
    assert 0.5 < max(at_40) < 0.85
    assert rod_peak(steps[60] - 1.0, steps[60]) < 3.0 * max(at_40) + 0.05
    at_100 = scale_at(steps[120] - 1.0, steps[120])  # rtt ~200 ms: the floor, 25 %
    assert max(at_100) == 0.25
    at_200 = scale_at(cut_from - 1.5, cut_from)  # rtt ~400 ms > 300 ms: held
    assert max(at_200) == 0.0
    assert rod_peak(cut_from - 1.0, cut_from) == 0.0
    held = [d for t, d in link if cut_from - 1.5 <= t <= cut_from]
    assert all(d["reason"].startswith("hold: rtt") for d in held)
    # the blackhole: the commands stop, and the slave faults on silence within its timeout
    # (after the last command in flight, 200 ms behind, has arrived)
    fault = next((t, d) for t, d in states if d["fsm_state"] == "FAULT")
    assert fault[1]["fault"] in ("command_timeout", "master_lost")
    assert fault[0] - cut < 0.200 + TIMEOUT_S + 0.25
    print(json.dumps({"fault_after_cut_s": fault[0] - cut}))
