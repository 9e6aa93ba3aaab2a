"""The master as a real process, driven by the simulated SpaceMouse, over real Zenoh.

A test subscriber sees commands with strictly increasing seq at the expected rate whose
values follow the script; with a slave process on the sim bench, the left button enables
it, the puck moves the gripper, and SIGTERM publishes zero and disable.
"""

from __future__ import annotations

import itertools
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flexbridge.common.config import ZenohSettings
from flexbridge.common.keys import Keys
from flexbridge.common.messages import LinkQuality, MeasuredJs, OperatingState, ServoJv
from flexbridge.common.session import open_session
from flexbridge.demos.children import free_port
from tests.processes import AS_DEPLOYED, Proc, flexbridge, wait_for

KEYS = Keys()

SCRIPT = """
format = "split"
[[segment]]
seconds = 0.8          # rest: the master streams zeros, the slave sees a live master
[[segment]]
seconds = 0.2
buttons = ["left"]     # enable, at neutral
[[segment]]
seconds = 0.4
[[segment]]
seconds = 1.0
tz = -0.6              # pull the puck up: the jaws open
[[segment]]
seconds = 0.6
"""


def test_the_simulated_spacemouse_drives_the_master_and_the_slave(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    script = tmp_path / "demo.toml"
    script.write_text(SCRIPT)
    # both real-time as deployed: the master's periods are judged below
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    slave.expect("INIT -> IDLE")
    received: list[tuple[float, ServoJv]] = []
    states: list[OperatingState] = []
    opening: list[float] = []
    # the master opens no listener and the slave relays for no one: to see its commands,
    # this session listens and the master is told to connect here as well
    watcher = f"tcp/127.0.0.1:{free_port()}"
    with open_session(
        ZenohSettings(connect=(loopback_endpoint,), listen=(watcher,), lease_ms=1000)
    ) as session:

        def on_cmd(sample: Any) -> None:
            received.append((time.monotonic(), ServoJv.decode(sample.payload.to_bytes())))

        def on_state(sample: Any) -> None:
            states.append(OperatingState.decode(sample.payload.to_bytes()))

        session.declare_subscriber(KEYS.servo_jv_all, on_cmd)
        session.declare_subscriber(KEYS.operating_state, on_state)
        session.declare_subscriber(
            KEYS.measured_js,
            lambda s: opening.append(MeasuredJs.decode(s.payload.to_bytes()).position[2]),
        )
        links: list[LinkQuality] = []
        session.declare_subscriber(
            KEYS.link_quality_all, lambda s: links.append(LinkQuality.decode(s.payload.to_bytes()))
        )
        master = procs(
            flexbridge(
                "master",
                "--input",
                f"sim:{script}",
                "--connect",
                loopback_endpoint,
                "--connect",
                watcher,
                "--id",
                "surgeon",
                *AS_DEPLOYED,
            )
        )
        master.expect("master surgeon up")
        wait_for(lambda: any(s.fsm_state == "TELEOP" for s in states), 10, "TELEOP")
        start = time.monotonic()
        wait_for(lambda: time.monotonic() - start > 1.4, 3, "the motion segment")
        master.kill(signal.SIGTERM)
        assert master.p.wait(timeout=10) == 0
        wait_for(lambda: states and states[-1].fsm_state == "IDLE", 5, "disable on SIGTERM")
        time.sleep(0.1)

    cmds = [c for _, c in received]
    assert all(c.master == "surgeon" for c in cmds)
    seqs = [c.seq for c in cmds]
    assert seqs == sorted(set(seqs))  # strictly increasing
    # at rest: 100 Hz (one period is 10 ms)
    rest = [t for t, c in received if c.velocity == (0.0,) * 4 and c.deadman]
    gaps = [b - a for a, b in itertools.pairwise(rest) if b - a < 0.05]
    assert len(gaps) > 30
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(0.010, abs=0.003)
    # while moving: one command per report batch (the split device sends every 8 ms)
    moving = [c for c in cmds if c.velocity[2] > 0]
    assert len(moving) > 80
    # settled value: -1 * 0.001 m/s * dead_zone(-0.6, 0.08)
    expected = 0.001 * (0.6 - 0.08) / (1 - 0.08)
    settled = [c.velocity[2] for c in moving[40:]]
    assert settled == pytest.approx([expected] * len(settled), rel=0.02)
    assert all(v[0] == v[1] == v[3] == 0.0 for v in (c.velocity for c in moving))
    # the last commands: zero with the deadman released
    assert cmds[-1].velocity == (0.0,) * 4 and not cmds[-1].deadman
    assert any(s.owner == "surgeon" for s in states if s.fsm_state == "TELEOP")
    # the slave opened the jaws: about 0.55 mm/s for most of a second
    assert 0.0003 < max(opening) < 0.0007
    # the link: the master answered the slave's probes (the slave timed them, at full
    # speed on loopback) and published its own view, timed from its commands' echoes
    slave_view = [q for q in links if q.observer == "slave" and q.peer == "surgeon"]
    assert slave_view and slave_view[-1].samples > 10
    # a measured round trip (how fast is bench/link.py's to say, not a test's)
    assert slave_view[-1].rtt_p90_s is not None and 0.0 < slave_view[-1].rtt_p90_s < 1.0
    assert any(q.speed_scale and not q.reason.startswith("unmeasured") for q in slave_view)
    master_view = [q for q in links if q.observer == "surgeon"]
    assert master_view and max(q.samples for q in master_view) > 10
    assert all(q.speed_scale is None and q.peer == "lap1" for q in master_view)
    seqs = [q.seq for q in master_view]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # the status line skips none
    slave.kill(signal.SIGTERM)
    assert slave.p.wait(timeout=10) == 0
