"""Speed follows the link: latency and applied speed against added delay, in one run.

For each impairment (0, 20, 50, 100 and 200 ms added each way, and 10 ms of jitter on a
bare link) the slave and the master run as processes, the master reaching the slave only
through ``flexbridge netem``, which is started with the impairment already set (a delay
that jumps while commands flow is a silence of its own). The scripted SpaceMouse swings
the rod at the slave's full speed cap, back and forth. A session on the slave's own
endpoint (not impaired) reads:

* the slave's view of the link (``link/quality/slave``): round trip p50/p90, jitter, and
  the speed scale it applies;
* the command latency master -> slave: each ``setpoint_js`` echo's ``stamp_mono`` minus
  its command's ``cmd_stamp_mono`` (one CLOCK_MONOTONIC on one machine), p50 and p99;
* the peak applied rod speed against the commanded one;
* then the blackhole: the time from the cut to the first all-zero ``setpoint_js`` (zero
  velocity) and to FAULT.

The same figures at 0 ms are the baseline of the run.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench._procs import flex, wait_line
from bench._timing import pct, table

IMPAIRMENTS = ((0, 0), (20, 0), (50, 0), (100, 0), (200, 0), (0, 10))
"""(added delay each way, jitter) in ms."""
ROD_CAP = 3.0
"""The slave's default rod speed cap (rad/s); the master is set to ask for it."""

MASTER_TOML = f"""[mapping.q4_rod]
axis = "rx"
max_velocity = {ROD_CAP}
"""


def _script(seconds: float) -> str:
    lines = ['format = "split"', "logical_max = 350"]
    lines += ["[[segment]]", "seconds = 1.0", "[[segment]]", "seconds = 0.2", 'buttons = ["left"]']
    lines += ["[[segment]]", "seconds = 0.4"]
    for i in range(int(seconds / 0.4)):
        lines += ["[[segment]]", "seconds = 0.4", f"rx = {1.0 if i % 2 else -1.0}"]
    return "\n".join(lines) + "\n"


class Heard:
    """What a session on the slave's own endpoint hears (monotonic arrival times)."""

    def __init__(self, session: Any) -> None:
        from flexbridge.common.keys import Keys
        from flexbridge.common.messages import LinkQuality, OperatingState, SetpointJs

        k = Keys()
        self.lock = threading.Lock()
        self.link: list[tuple[float, Any]] = []
        self.setpoints: list[tuple[float, Any]] = []
        self.states: list[tuple[float, Any]] = []

        def keep(into: list[tuple[float, Any]], cls: Any) -> Any:
            def on(sample: Any) -> None:
                msg = cls.decode(bytes(sample.payload.to_bytes()))
                with self.lock:
                    into.append((time.monotonic(), msg))

            return on

        self.subs = [
            session.declare_subscriber(k.link_quality("slave"), keep(self.link, LinkQuality)),
            session.declare_subscriber(k.setpoint_js, keep(self.setpoints, SetpointJs)),
            session.declare_subscriber(k.operating_state, keep(self.states, OperatingState)),
        ]

    def until_teleop(self, what: str, timeout: float = 30.0) -> None:
        """Wait for the slave's TELEOP."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                if any(s.fsm_state == "TELEOP" for _, s in self.states):
                    return
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what}: never TELEOP")
            time.sleep(0.05)


def run_one(
    tmp: Path, delay_ms: float, jitter_ms: float, settle_s: float, measure_s: float
) -> dict[str, Any]:
    """One impairment: the figures of the steady state, then of the cut."""
    from flexbridge.common.config import ZenohSettings
    from flexbridge.common.session import open_session
    from flexbridge.demos.children import free_port
    from flexbridge.tools.netem import ask

    slave_port, proxy_port = free_port(), free_port()
    slave_ep = f"tcp/127.0.0.1:{slave_port}"
    ctl = str(tmp / f"netem-{time.monotonic_ns()}.sock")
    script, cfg = tmp / "link.toml", tmp / "master.toml"
    script.write_text(_script(settle_s + measure_s + 3.0))
    cfg.write_text(MASTER_TOML)
    procs: list[subprocess.Popen[str]] = []

    def start(args: list[str]) -> subprocess.Popen[str]:
        p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(p)
        return p

    try:
        wait_line(start(flex("slave", "--listen", slave_ep)), "INIT -> IDLE")
        netem = start(
            flex(
                "netem",
                "--listen",
                f"127.0.0.1:{proxy_port}",
                "--upstream",
                f"127.0.0.1:{slave_port}",
                "--delay",
                str(delay_ms),
                "--jitter",
                str(jitter_ms),
                "--control",
                ctl,
                "--seed",
                "1",
            )
        )
        wait_line(netem, "netem: 127.0.0.1")
        with open_session(ZenohSettings(connect=(slave_ep,), lease_ms=1000)) as session:
            heard = Heard(session)
            start(
                flex(
                    "master",
                    "--config",
                    str(cfg),
                    "--input",
                    f"sim:{script}",
                    "--quiet",
                    "--connect",
                    f"tcp/127.0.0.1:{proxy_port}",
                )
            )
            heard.until_teleop(f"delay {delay_ms} ms")
            time.sleep(settle_s)
            t0 = time.monotonic()
            time.sleep(measure_s)
            t1 = time.monotonic()
            ask(ctl, {"blackhole": True})
            cut = time.monotonic()
            time.sleep(1.5)
        return _figures(heard, t0, t1, cut)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def _figures(heard: Heard, t0: float, t1: float, cut: float) -> dict[str, Any]:
    """The steady state's figures between ``t0`` and ``t1``, and the cut's after ``cut``."""
    with heard.lock:
        link = [q for t, q in heard.link if t0 <= t <= t1]
        sps = [(t, s) for t, s in heard.setpoints if t0 <= t <= t1]
        after = [(t, s) for t, s in heard.setpoints if t >= cut]
        fault = next((t for t, s in heard.states if t >= cut and s.fsm_state == "FAULT"), None)
        faulted_early = any(s.fsm_state == "FAULT" for t, s in heard.states if t < cut)
    latency = [s.stamp_mono - s.cmd_stamp_mono for _, s in sps if s.cmd_stamp_mono]
    zero = next((t for t, s in after if not any(s.velocity)), None)
    last = link[-1] if link else None
    return {
        "rtt_p50": last.rtt_p50_s if last else None,
        "rtt_p90": last.rtt_p90_s if last else None,
        "jitter": last.jitter_s if last else None,
        "scale": [q.speed_scale for q in link],
        "reason": last.reason if last else "",
        "latency": latency,
        "peak": max((abs(s.velocity[3]) for _, s in sps), default=0.0),
        "to_zero": None if zero is None else zero - cut,
        "to_fault": None if fault is None else fault - cut,
        "faulted_early": faulted_early,
    }


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value * 1000:.1f}"


def run() -> str:
    """Every impairment, then the table."""
    settle = float(os.environ.get("FLEXBRIDGE_LINK_SETTLE_S", "3.0"))
    measure = float(os.environ.get("FLEXBRIDGE_LINK_SECONDS", "3.0"))
    rows = []
    with tempfile.TemporaryDirectory() as tmpdir:
        for delay, jitter in IMPAIRMENTS:
            r = run_one(Path(tmpdir), delay, jitter, settle, measure)
            scale = r["scale"]
            rows.append(
                [
                    f"{delay:g}",
                    f"{jitter:g}",
                    f"{_ms(r['rtt_p50'])} / {_ms(r['rtt_p90'])}",
                    _ms(r["jitter"]),
                    f"{pct(r['latency'], 0.5) * 1000:.1f} / {pct(r['latency'], 0.99) * 1000:.1f}",
                    f"{min(scale):.2f}-{max(scale):.2f}" if scale else "-",
                    f"{r['peak']:.2f} of {ROD_CAP:g}",
                    _ms(r["to_zero"]),
                    _ms(r["to_fault"]),
                    "FAULT" if r["faulted_early"] else "none",
                    r["reason"],
                ]
            )
    return "\n".join(
        [
            "### Speed follows the link (flexbridge netem between master and slave; processes)",
            "",
            table(
                [
                    "delay each way [ms]",
                    "jitter [ms]",
                    "rtt p50 / p90 [ms]",
                    "rtt jitter [ms]",
                    "command latency p50 / p99 [ms]",
                    "speed scale",
                    "peak rod speed [rad/s]",
                    "cut -> zero velocity [ms]",
                    "cut -> FAULT [ms]",
                    "faults before the cut",
                    "slave's reason",
                ],
                rows,
            ),
            "",
            "Round trip and jitter: the slave's own view (its pings' answers, 2 s window). "
            "Command latency: master -> slave one way (setpoint_js echo minus the command's "
            f"stamp). The master asks for the rod's full cap, {ROD_CAP:g} rad/s, back and forth; "
            "the peak applied speed shows the scaled cap. The cut is netem's blackhole: the "
            "commands stop, and the watchdog faults on silence (command_timeout 100 ms).",
        ]
    )


if __name__ == "__main__":
    print(run())
