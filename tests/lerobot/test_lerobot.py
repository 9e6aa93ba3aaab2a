"""LeRobot judges the integration: its own commands, its own dataset reader, its own ACT.

Runs in LeRobot's environment (``make lerobot``: lerobot 0.4.4, flexbridge and the plugin
``lerobot_robot_flexbridge`` installed as wheels). One session on the simulated bench,
driven by the scripted SpaceMouse, is recorded twice at once: by ``lerobot-record`` (the
robot ``flexbridge`` observing, the teleoperator ``flexbridge_master``) and by
``flexbridge record --dataset``. LeRobot opens both, trains ACT on flexbridge's for two
steps on the CPU, and ``lerobot-replay`` drives a fresh slave through the robot in drive
mode along the recorded path; a replay killed mid-motion leaves the instrument stopped
and the slave in FAULT. The figures are printed (``-s``) and measured again by
``bench/bench_policy.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flexbridge.common.keys import Keys
from flexbridge.common.messages import MeasuredJs, OperatingState, SetpointJs
from flexbridge.common.session import open_session
from flexbridge.demos.children import free_port
from flexbridge.learning.dataset import ACTION_NAMES, CAMERA, STATE_NAMES
from tests.conftest import connector
from tests.processes import AS_DEPLOYED

BIN = Path(sys.executable).parent
FPS = 30
EPISODE_S = 6
SCRIPT = """
format = "split"
[[segment]]
seconds = 0.6
[[segment]]
seconds = 0.2
buttons = ["left"]     # enable
[[segment]]
seconds = 0.8
ry = 0.6               # bend
[[segment]]
seconds = 0.8
rz = 0.5               # turn the head
[[segment]]
seconds = 0.8
tz = -0.7              # open the jaws
[[segment]]
seconds = 1.2
rx = -0.5              # turn the rod
[[segment]]
seconds = 0.4
"""
pytestmark = [
    pytest.mark.timeout(900),  # a first import of torch compiles it: minutes when busy
    pytest.mark.process,  # every test here runs flexbridge or LeRobot as processes
]
STARTUP_S = 400.0
"""How long a LeRobot command may take to start (torch's first import compiles it)."""


class Child:
    """A child process with its output gathered (stdout and stderr together)."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.args = args
        self.p = subprocess.Popen(
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )
        self.out: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.out.append(line.rstrip("\n"))

    def wait_for(self, fragment: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(fragment in line for line in list(self.out)):
                return
            if self.p.poll() is not None:
                time.sleep(0.2)
                break
            time.sleep(0.05)
        raise AssertionError(f"no {fragment!r} from {self.args[:3]}:\n" + self.text())

    def text(self) -> str:
        return "\n".join(self.out[-60:])

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        return self.p.wait(timeout=timeout)


def flexbridge(*args: str) -> list[str]:
    return [sys.executable, "-m", "flexbridge.tools", *args]


@dataclass
class Watched:
    """The slave's states and setpoints as this test sees them."""

    states: list[tuple[float, OperatingState]] = field(default_factory=list)
    setpoints: list[tuple[float, SetpointJs]] = field(default_factory=list)
    joints: list[tuple[float, MeasuredJs]] = field(default_factory=list)

    def on_state(self, sample: Any) -> None:
        self.states.append((time.monotonic(), OperatingState.decode(sample.payload.to_bytes())))

    def on_setpoint(self, sample: Any) -> None:
        self.setpoints.append((time.monotonic(), SetpointJs.decode(sample.payload.to_bytes())))

    def on_joints(self, sample: Any) -> None:
        js = MeasuredJs.decode(sample.payload.to_bytes())
        self.joints.append((js.stamp_mono, js))

    def state_list(self) -> list[OperatingState]:
        return [s for _, s in list(self.states)]


@dataclass
class Session:
    """What the recorded session left: both datasets and the TELEOP span it saw."""

    lerobot_root: Path
    flexbridge_root: Path
    teleop: tuple[float, float]
    """The TELEOP session on the slave's clock (s)."""
    lerobot_log: str


def _teleop_span(states: list[tuple[float, OperatingState]]) -> tuple[float, float]:
    start = next(s.stamp_mono for _, s in states if s.fsm_state == "TELEOP")
    end = next(s.stamp_mono for _, s in states if s.stamp_mono > start and s.fsm_state != "TELEOP")
    return start, end


@pytest.fixture(scope="module")
def hf_home(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    home = tmp_path_factory.mktemp("hf")
    yield {"HF_HOME": str(home), "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(home / "lerobot")}


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory, hf_home: dict[str, str]) -> Iterator[Session]:
    """One teleoperation session, recorded by lerobot-record and by flexbridge at once."""
    tmp = tmp_path_factory.mktemp("session")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    script = tmp / "session.toml"
    script.write_text(SCRIPT)
    children: list[Child] = []
    watched = Watched()
    try:
        slave = Child(flexbridge("slave", "--listen", endpoint, *AS_DEPLOYED))
        children.append(slave)
        slave.wait_for("INIT -> IDLE", 30)
        with open_session(connector(endpoint)) as zs:
            zs.declare_subscriber(Keys().operating_state, watched.on_state)
            record = Child(
                flexbridge(
                    "record",
                    str(tmp / "session.mcap"),
                    "--connect",
                    endpoint,
                    "--dataset",
                    str(tmp / "flexbridge"),
                    "--dataset-fps",
                    str(FPS),
                    "--dataset-camera",
                    "--dataset-task",
                    "bend, turn, open",
                )
            )
            children.append(record)
            record.wait_for("recording flexbridge/lap1", 30)
            lerobot = Child(
                [
                    str(BIN / "lerobot-record"),
                    "--robot.type=flexbridge",
                    f"--robot.connect={endpoint}",
                    "--teleop.type=flexbridge_master",
                    f"--teleop.connect={endpoint}",
                    "--dataset.repo_id=local/session",
                    f"--dataset.root={tmp / 'lerobot'}",
                    "--dataset.single_task=bend, turn, open",
                    "--dataset.num_episodes=1",
                    f"--dataset.episode_time_s={EPISODE_S}",
                    "--dataset.reset_time_s=0",
                    f"--dataset.fps={FPS}",
                    "--dataset.video=false",
                    "--dataset.push_to_hub=false",
                    "--play_sounds=false",
                ],
                env=hf_home,
            )
            children.append(lerobot)
            lerobot.wait_for("Recording episode 0", STARTUP_S)
            master = Child(
                flexbridge(
                    "master",
                    "--input",
                    f"sim:{script}",
                    "--connect",
                    endpoint,
                    "--quiet",
                    *AS_DEPLOYED,
                )
            )
            children.append(master)
            assert lerobot.p.wait(timeout=STARTUP_S) == 0, lerobot.text()
            assert master.stop() == 0, master.text()  # zero, disable: the session ends
            deadline = time.monotonic() + 10
            while not any(s.fsm_state == "IDLE" for _, s in watched.states[-3:]):
                assert time.monotonic() < deadline, "no disable"
                time.sleep(0.05)
            assert record.stop(signal.SIGINT, timeout=60) == 0, record.text()
        yield Session(
            tmp / "lerobot", tmp / "flexbridge", _teleop_span(watched.states), lerobot.text()
        )
    finally:
        for child in reversed(children):
            if child.p.poll() is None:
                child.p.kill()
                child.p.wait(timeout=10)


def test_lerobot_opens_both_datasets_with_the_right_names_shapes_and_fps(session: Session) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    recorded = LeRobotDataset("local/session", root=session.lerobot_root)
    made = LeRobotDataset("local/flexbridge", root=session.flexbridge_root)
    state_names = [*STATE_NAMES, "jaw.force"]
    image = f"observation.images.{CAMERA}"
    for ds in (recorded, made):
        assert ds.fps == FPS and ds.meta.total_episodes == 1
        assert ds.features["observation.state"]["names"] == state_names
        assert ds.features["action"]["names"] == list(ACTION_NAMES)
        item = ds[len(ds) // 2]
        assert tuple(item["observation.state"].shape) == (len(state_names),)
        assert tuple(item["action"].shape) == (4,)
    # lerobot-record keeps a camera only as video (--dataset.video=false drops it), and
    # this environment cannot decode video (no torchcodec; torchvision 0.29 has no
    # VideoReader): its dataset is the state; flexbridge's holds the camera as PNG frames
    assert image not in recorded.features
    assert tuple(made.features[image]["shape"]) == (96, 96, 3)
    assert tuple(made[5][image].shape) == (3, 96, 96)
    # flexbridge's: the frames the TELEOP session holds at 30 fps
    start, end = session.teleop
    assert abs(made.num_frames - int((end - start) * FPS)) <= 1, (made.num_frames, end - start)
    # LeRobot's: its loop's frames over the episode (it may fall a few behind)
    print(
        f"\nframes: lerobot-record {recorded.num_frames} in {EPISODE_S} s; "
        f"flexbridge dataset {made.num_frames} over {end - start:.2f} s of TELEOP"
    )
    # LeRobot's own loop runs at most at the fps; how far it falls behind is the machine's
    # load (beside the suite it kept 14.5 to 26 of 30 a second), not flexbridge's to
    # assert. What must hold: frames, each stamped at its index over the fps
    assert 0 < recorded.num_frames <= EPISODE_S * FPS
    index = np.asarray(recorded.hf_dataset.with_format("numpy")["frame_index"])
    stamps = np.asarray(recorded.hf_dataset.with_format("numpy")["timestamp"])
    assert (index == np.arange(len(index))).all()
    assert np.allclose(stamps.ravel(), index / FPS, atol=1e-4)
    # both saw the surgeon's motion: every joint moved, in the actions and in the state
    for ds in (recorded, made):
        columns = ds.hf_dataset.with_format("numpy")
        actions = np.stack(columns["action"])
        states = np.stack(columns["observation.state"])
        assert (np.abs(actions).max(axis=0) > 0).all(), np.abs(actions).max(axis=0)
        travelled = states[:, :4].max(axis=0) - states[:, :4].min(axis=0)
        assert (travelled[[0, 1, 3]] > 0.1).all() and travelled[2] > 1e-4, travelled


def test_two_act_training_steps_run_on_the_cpu_offline(
    session: Session, hf_home: dict[str, str], tmp_path: Path
) -> None:
    train = Child(
        [
            sys.executable,
            "-m",
            "lerobot.scripts.lerobot_train",
            "--dataset.repo_id=local/flexbridge",
            f"--dataset.root={session.flexbridge_root}",
            "--policy.type=act",
            "--policy.pretrained_backbone_weights=null",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--steps=2",
            "--batch_size=2",
            "--num_workers=0",
            "--save_checkpoint=false",
            f"--output_dir={tmp_path / 'train'}",
            "--wandb.enable=false",
        ],
        env=hf_home,
    )
    assert train.p.wait(timeout=2 * STARTUP_S) == 0, train.text()
    assert "End of training" in train.text()


def _replay(endpoint: str, root: Path, hf_home: dict[str, str]) -> Child:
    return Child(
        [
            str(BIN / "lerobot-replay"),
            "--robot.type=flexbridge",
            "--robot.mode=drive",
            f"--robot.connect={endpoint}",
            "--dataset.repo_id=local/flexbridge",
            f"--dataset.root={root}",
            "--dataset.episode=0",
            "--play_sounds=false",
        ],
        env=hf_home,
    )


def _onset(t: np.ndarray, q: np.ndarray) -> float:
    """When the path first leaves its start by 0.01 (rad or 10 mm) in any joint."""
    scale = np.array([1.0, 1.0, 100.0, 1.0])
    moved = (np.abs(q - q[0]) * scale > 0.01).any(axis=1)
    return float(t[np.argmax(moved)])


def test_a_replayed_episode_follows_the_recorded_path_and_a_killed_one_faults(
    session: Session, hf_home: dict[str, str], tmp_path: Path
) -> None:
    """lerobot-replay drives a fresh slave; killed while the rod turns, it stops and faults.

    The times are the slave's own stamps (CLOCK_MONOTONIC, the clock of this test's
    ``time.monotonic()``), not when this busy process got the messages.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    slave = Child(flexbridge("slave", "--listen", endpoint, *AS_DEPLOYED))
    watched = Watched()
    try:
        slave.wait_for("INIT -> IDLE", 30)
        with open_session(connector(endpoint)) as zs:
            zs.declare_subscriber(Keys().operating_state, watched.on_state)
            zs.declare_subscriber(Keys().setpoint_js, watched.on_setpoint)
            zs.declare_subscriber(Keys().measured_js, watched.on_joints)
            replay = _replay(endpoint, session.flexbridge_root, hf_home)
            replay.wait_for("Replaying episode", STARTUP_S)
            deadline = time.monotonic() + 30
            while not [sp for _, sp in watched.setpoints[-3:] if abs(sp.velocity[3]) > 0.05]:
                assert time.monotonic() < deadline, "the replay never turned the rod"
                assert replay.p.poll() is None, replay.text()
                time.sleep(0.005)
            time.sleep(0.3)
            killed = time.monotonic()
            replay.p.kill()
            replay.p.wait(timeout=10)
            deadline = time.monotonic() + 5
            while not [
                s for s in watched.state_list() if s.stamp_mono > killed and s.fsm_state == "FAULT"
            ]:
                assert time.monotonic() < deadline, "no FAULT after the kill"
                time.sleep(0.01)
            time.sleep(0.3)
    finally:
        if slave.p.poll() is None:
            slave.p.kill()
            slave.p.wait(timeout=10)
    fault = next(
        s for s in watched.state_list() if s.stamp_mono > killed and s.fsm_state == "FAULT"
    )
    stopped = max(sp.stamp_mono for _, sp in watched.setpoints if any(sp.velocity)) - killed
    faulted = fault.stamp_mono - killed
    print(
        f"\nkilled policy: last moving setpoint {stopped * 1000:.1f} ms after the kill, FAULT "
        f"({fault.fault}: {fault.fault_detail}) after {faulted * 1000:.1f} ms"
    )
    assert fault.fault in ("master_lost", "command_timeout")
    assert "policy1" in fault.fault_detail
    assert stopped < 0.5 and faulted < 1.0  # measured beside no load: bench/bench_policy.py

    # the path, up to the kill: the replay's joints against the recording's, from the onset
    import pyarrow.parquet as pq

    data = pq.read_table(session.flexbridge_root / "data/chunk-000/file-000.parquet")
    rec_q = np.array(data.column("observation.state").to_pylist())[:, :4]
    rec_t = np.arange(len(rec_q)) / FPS
    rep = [(t, js.position) for t, js in watched.joints if len(js.position) == 4 and t < killed]
    rep_t = np.array([t for t, _ in rep])
    rep_q = np.array([q for _, q in rep])
    shift = _onset(rep_t, rep_q) - _onset(rec_t, rec_q)
    inside = (rec_t + shift >= rep_t[0]) & (rec_t + shift <= rep_t[-1])
    along = (
        np.column_stack([np.interp(rec_t[inside] + shift, rep_t, rep_q[:, j]) for j in range(4)])
        - rep_q[0]
    )
    wanted = rec_q[inside] - rec_q[0]
    error = np.abs(along - wanted)
    span = wanted.max(axis=0) - wanted.min(axis=0)
    print(
        f"replay path error over {inside.sum() / FPS:.2f} s, max (rms) per joint against its "
        "travel: "
        + "; ".join(
            f"{name} {error[:, j].max():.4f} ({np.sqrt((error[:, j] ** 2).mean()):.4f}) "
            f"of {span[j]:.4f}"
            for j, name in enumerate(("q1 rad", "q2 rad", "q3 m", "q4 rad"))
        )
    )
    assert (span[[0, 1, 3]] > 0.1).all() and span[2] > 1e-4  # it moved every joint
    assert inside.sum() > 2 * FPS  # seconds of motion compared
    # what moved the instrument was the recorded actions and nothing else: every moving
    # setpoint the slave applied (within its limits) is one of the episode's actions, and
    # most of the episode's actions up to the kill were applied
    actions = np.array(data.column("action").to_pylist())
    moving = [
        (sp.stamp_mono, np.array(sp.velocity))
        for _, sp in watched.setpoints
        if any(sp.velocity) and not any(sp.limited) and sp.stamp_mono < killed
    ]
    applied = [v for _, v in moving]
    scale4 = np.abs(actions).max(axis=0) + 1e-12

    def recorded(v: np.ndarray) -> int | None:
        close = np.abs((actions - v) / scale4).max(axis=1) < 1e-5
        return int(np.argmax(close)) if close.any() else None

    matched = [recorded(v) for v in applied]
    assert applied and all(m is not None for m in matched), "a setpoint no action explains"
    last = max(m for m in matched if m is not None)
    # each distinct action by its first frame (a steady motion repeats one action)
    wanted_frames = {recorded(actions[i]) for i in range(last + 1) if np.abs(actions[i]).max()}
    got = {m for m in matched if m is not None}
    print(f"actions applied: {len(got & wanted_frames)} of the {len(wanted_frames)} moving ones")
    assert len(got & wanted_frames) >= 0.8 * len(wanted_frames)
    # the path: how close depends on lerobot-replay's own frame timing, since a late frame
    # holds the last action longer. Where its loop kept its rate (the frames it sent per
    # second of the slave's clock), the path must be the recorded one (measured: 12 % of
    # the rod's travel at worst quiet, 26 % beside the whole suite); where it fell behind
    # (an overloaded machine: half its rate beside the suite and two CPU hogs), the path
    # is LeRobot's timing, not the drive's, and is only reported (quiet: 29.4-29.7 fps)
    first: dict[int, float] = {}
    for (at, _), m in zip(moving, matched, strict=True):
        if m is not None:
            first.setdefault(m, at)
    f0 = min(first)
    rate = (last - f0) / (first[last] - first[f0]) if first[last] > first[f0] else 0.0
    print(f"lerobot-replay sent {rate:.1f} frames a second (the dataset's fps: {FPS})")
    if rate >= 0.97 * FPS:  # 28.2 of 30 beside two hogs: 47 % of the rod's travel
        assert (error.max(axis=0) <= 0.4 * span + np.array([0.005, 0.005, 2e-5, 0.005])).all()


def test_the_plugin_refuses_a_bad_configuration_before_it_connects() -> None:
    from lerobot_robot_flexbridge import FlexbridgeConfig, FlexbridgeMasterConfig

    with pytest.raises(ValueError, match="mode"):
        FlexbridgeConfig(mode="fly")
    with pytest.raises(ValueError, match="max_action_age_ms"):
        FlexbridgeConfig(max_action_age_ms=float("nan"))
    with pytest.raises(ValueError, match="source"):
        FlexbridgeMasterConfig(source="dream")
    with pytest.raises(ValueError, match="endpoint"):
        FlexbridgeConfig(connect=" , ")


def test_lerobot_finds_the_plugin_by_its_name() -> None:
    from lerobot.robots.config import RobotConfig
    from lerobot.teleoperators.config import TeleoperatorConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    assert "flexbridge" in RobotConfig.get_known_choices()
    assert "flexbridge_master" in TeleoperatorConfig.get_known_choices()
