"""A live session becomes a dataset: ``flexbridge record --dataset`` beside a real slave
and a master driven by the simulated SpaceMouse. The episodes are the TELEOP sessions
this test saw, each with the frames its length holds at the chosen fps.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from flexbridge.common.keys import Keys
from flexbridge.common.messages import OperatingState
from flexbridge.common.session import open_session
from tests.conftest import connector
from tests.processes import AS_DEPLOYED, Proc, flexbridge, wait_for

SCRIPT = """
format = "split"
[[segment]]
seconds = 0.8
[[segment]]
seconds = 0.2
buttons = ["left"]     # enable
[[segment]]
seconds = 1.2
ry = 0.5               # bend
[[segment]]
seconds = 0.2
buttons = ["right"]    # disable
[[segment]]
seconds = 0.6
[[segment]]
seconds = 0.2
buttons = ["left"]     # enable again
[[segment]]
seconds = 1.0
tz = -0.6              # open the jaws
[[segment]]
seconds = 0.2
buttons = ["right"]
[[segment]]
seconds = 0.5
"""


def test_a_live_session_is_recorded_as_one_episode_per_teleop_session(
    procs: Callable[[list[str]], Proc], loopback_endpoint: str, tmp_path: Path
) -> None:
    script = tmp_path / "session.toml"
    script.write_text(SCRIPT)
    # as the units deploy them (SCHED_FIFO): a busy machine must not starve the master
    # into a command_timeout mid-session, which would leave one session, not two
    slave = procs(flexbridge("slave", "--listen", loopback_endpoint, *AS_DEPLOYED))
    slave.expect("INIT -> IDLE")
    states: list[OperatingState] = []
    dataset = tmp_path / "ds"
    with open_session(connector(loopback_endpoint)) as session:
        session.declare_subscriber(
            Keys().operating_state,
            lambda s: states.append(OperatingState.decode(s.payload.to_bytes())),
        )
        record = procs(
            flexbridge(
                "record",
                str(tmp_path / "run.mcap"),
                "--connect",
                loopback_endpoint,
                "--dataset",
                str(dataset),
                "--dataset-fps",
                "25",
                "--dataset-task",
                "bend, then open",
                "--dataset-camera",
            )
        )
        record.expect("recording flexbridge/lap1")
        master = procs(
            flexbridge(
                "master", "--input", f"sim:{script}", "--connect", loopback_endpoint, *AS_DEPLOYED
            )
        )
        try:
            wait_for(lambda: len(_sessions(states)) == 2, 30, "two TELEOP sessions")
        except AssertionError:
            master.kill(signal.SIGTERM)
            master.p.wait(timeout=10)
            seen = [(round(s.stamp_mono, 2), s.fsm_state, s.fault) for s in states]
            raise AssertionError(f"states {seen}\nmaster:\n{master.output()}") from None
        time.sleep(0.3)
        master.kill(signal.SIGTERM)
        assert master.p.wait(timeout=10) == 0
        record.kill(signal.SIGINT)
        assert record.p.wait(timeout=30) == 0
    said = record.output()
    sessions = _sessions(states)
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["fps"] == 25 and info["total_episodes"] == 2, said
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for (start, end), ep in zip(sessions, episodes, strict=True):
        assert abs(ep["length"] - int((end - start) * 25)) <= 1, (start, end, ep["length"])
    assert info["total_frames"] == sum(e["length"] for e in episodes)
    data = pq.read_table(dataset / "data/chunk-000/file-000.parquet").to_pydict()
    actions = np.array(data["action"])
    assert actions[:, 0].max() > 0.1  # the bend of the first session
    assert ep["tasks"] == ["bend, then open"]
    assert "observation.images.instrument" in data


def _sessions(states: list[OperatingState]) -> list[tuple[float, float]]:
    """Each TELEOP session's (start, end) on the slave's clock."""
    out, start = [], None
    for s in states:
        if s.fsm_state == "TELEOP" and start is None:
            start = s.stamp_mono
        elif s.fsm_state != "TELEOP" and start is not None:
            out.append((start, s.stamp_mono))
            start = None
    return out
