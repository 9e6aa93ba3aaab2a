"""Recordings become LeRobot datasets: episodes, resampling, and the files on disk.

The files are read back here with pyarrow and zlib alone, an independent reader of the
format (``tests/lerobot`` has LeRobot itself open them).
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from flexbridge.bridges.recording import recorder
from flexbridge.learning.camera import render
from flexbridge.learning.dataset import (
    ACTION_NAMES,
    STATE_NAMES,
    DatasetError,
    Streams,
    add,
    episodes_of,
    main,
    teleop_spans,
)
from flexbridge.learning.lerobot_format import DatasetWriter, Feature, png


def _session(s: Streams, t0: float, t1: float, velocity: list[float], rate: float = 200.0) -> None:
    """The slave's reports while it applies ``velocity`` from t0 to t1 (positions integrate)."""
    pos = list(s.position[-1]) if s.position else [0.0] * 4
    for i in range(round((t1 - t0) * rate)):
        t = t0 + i / rate
        add(s, "setpoint_js", {"stamp_mono": t, "velocity": velocity, "seq": None})
        add(
            s,
            "measured_js",
            {"stamp_mono": t, "position": list(pos), "velocity": velocity},
        )
        add(s, "jaw/measured_js", {"stamp_mono": t, "position": [pos[2] * 100], "effort": [1.5]})
        pos = [p + v / rate for p, v in zip(pos, velocity, strict=True)]


def _state(s: Streams, t: float, state: str, owner: str | None = "m1") -> None:
    add(s, "operating_state", {"stamp_mono": t, "fsm_state": state, "owner": owner})


def two_sessions() -> Streams:
    s = Streams()
    _state(s, 1.0, "IDLE", None)
    _session(s, 1.0, 2.0, [0.0] * 4)
    _state(s, 2.0, "TELEOP")
    _session(s, 2.0, 4.0, [0.3, -0.2, 0.001, 0.5])
    _state(s, 4.0, "IDLE", None)
    _session(s, 4.0, 5.0, [0.0] * 4)
    _state(s, 5.0, "TELEOP")
    _session(s, 5.0, 6.5, [-0.4, 0.0, 0.0, 0.0])
    return s


def test_one_episode_per_teleop_session_with_the_frames_its_length_holds() -> None:
    s = two_sessions()
    spans = teleop_spans(s)
    assert [(round(x.start, 3), round(x.end, 3)) for x in spans] == [(2.0, 4.0), (5.0, 6.495)]
    episodes = episodes_of(s, 30)
    assert [e.frames for e in episodes] == [60, 44]  # 2 s and 1.495 s at 30 fps
    assert np.allclose(np.diff(episodes[0].times), 1 / 30)


def test_the_actions_integrate_to_the_recorded_path() -> None:
    s = two_sessions()
    e = episodes_of(s, 30)[0]
    assert e.state.shape == (60, len(STATE_NAMES) + 1)  # with the force
    assert e.action.shape == (60, len(ACTION_NAMES))
    travelled = e.state[-1, :4] - e.state[0, :4]
    integrated = e.action[:-1].sum(0) / 30
    assert np.allclose(travelled, integrated, atol=1e-6)
    assert np.allclose(e.action[10], [0.3, -0.2, 0.001, 0.5])
    assert np.allclose(e.state[10, 4:8], [0.3, -0.2, 0.001, 0.5])  # the velocities
    assert np.allclose(e.state[:, 9], 1.5)  # the grasp force


def test_the_action_mean_spans_a_change_of_velocity() -> None:
    s = Streams()
    _state(s, 0.5, "TELEOP")
    _session(s, 0.5, 1.0, [1.0, 0, 0, 0], rate=1000)
    _session(s, 1.0, 2.0, [0.0, 0, 0, 0], rate=1000)
    e = episodes_of(s, 10, segments=[(0.45, 1.0)])[0]  # from the first stamp: 0.95..1.05
    assert e.action[0, 0] == pytest.approx(0.5, abs=2e-3)
    assert e.action[1, 0] == pytest.approx(0.0, abs=1e-9)


def test_the_command_source_needs_the_masters_commands() -> None:
    s = two_sessions()
    with pytest.raises(DatasetError, match="no servo_jv"):
        episodes_of(s, 30, action="command")
    echoed = Streams()
    _state(echoed, 0.01, "TELEOP")
    for i in range(1, 101):
        t = i / 100
        deadman = i < 50
        add(
            echoed,
            "servo_jv",
            {"seq": i, "master": "m1", "velocity": [0.2, 0, 0, 0], "deadman": deadman},
        )
        add(
            echoed,
            "setpoint_js",
            {"stamp_mono": t, "velocity": [0.1, 0, 0, 0], "seq": i, "master": "m1"},
        )
        add(echoed, "measured_js", {"stamp_mono": t, "position": [0] * 4, "velocity": [0] * 4})
    e = episodes_of(echoed, 10, action="command")[0]
    assert e.action[0, 0] == pytest.approx(0.2)  # the command, not the applied 0.1
    assert e.action[-1, 0] == pytest.approx(0.0)  # the deadman released: zero


def test_a_recording_without_teleop_or_state_is_refused_with_the_way_out() -> None:
    s = Streams()
    with pytest.raises(DatasetError, match="no measured_js"):
        episodes_of(s, 30)
    _state(s, 1.0, "IDLE", None)
    _session(s, 1.0, 2.0, [0.0] * 4)
    with pytest.raises(DatasetError, match="--segment"):
        episodes_of(s, 30)
    assert episodes_of(s, 30, segments=[(0.2, 0.6)])[0].frames == 12


def test_bad_reports_are_ignored_not_taken() -> None:
    s = Streams()
    add(s, "measured_js", {"stamp_mono": 0.0, "position": [1] * 4, "velocity": [1] * 4})
    add(s, "measured_js", {"stamp_mono": 1.0, "position": [], "velocity": []})
    add(s, "measured_js", {"stamp_mono": 1.0, "position": [1, 2], "velocity": [1] * 4})
    add(s, "measured_js", {"stamp_mono": "x", "position": [1] * 4, "velocity": [1] * 4})
    add(s, "measured_js", {"stamp_mono": 2.0, "position": [0] * 4, "velocity": [0] * 4})
    add(s, "measured_js", {"stamp_mono": 1.5, "position": [9] * 4, "velocity": [9] * 4})
    assert s.js_t == [2.0]  # invalid (stamp 0), malformed, and out of order: dropped


def _png_pixels(data: bytes) -> np.ndarray:
    """Decode an 8-bit RGB PNG with no filter (what the writer makes), independently."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, size = 8, b"", (0, 0)
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert crc == zlib.crc32(kind + body)
        if kind == b"IHDR":
            size = struct.unpack(">II", body[:8])
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    w, h = size
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert not rows[:, 0].any()
    return rows[:, 1:].reshape(h, w, 3)


def test_png_round_trips() -> None:
    img = render(0.7, 0.3, 1.1, 0.6)
    assert np.array_equal(_png_pixels(png(img)), img)
    with pytest.raises(ValueError):
        png(np.zeros((4, 4), np.uint8))


def test_the_files_are_lerobots_v3_layout(tmp_path: Path) -> None:
    s = two_sessions()
    episodes = episodes_of(s, 30, camera=True)
    root = tmp_path / "ds"
    names = (*STATE_NAMES, "jaw.force")
    w = DatasetWriter(
        root,
        fps=30,
        features=[
            Feature.vector("observation.state", names),
            Feature.vector("action", ACTION_NAMES),
            Feature.image("observation.images.instrument", (96, 96)),
        ],
        robot_type="flexbridge",
    )
    for e in episodes:
        assert e.images is not None
        w.add_episode(
            {
                "observation.state": e.state,
                "action": e.action,
                "observation.images.instrument": e.images,
            },
            task="grasp",
            times=e.times - e.times[0],
        )
    w.finish()
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert (info["total_episodes"], info["total_frames"], info["fps"]) == (2, 104, 30)
    assert info["features"]["observation.state"]["names"] == list(names)
    assert info["features"]["observation.images.instrument"]["shape"] == [96, 96, 3]
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r["dataset_from_index"], r["dataset_to_index"], r["length"]) for r in eps] == [
        (0, 60, 60),
        (60, 104, 44),
    ]
    tasks = pq.read_table(root / "meta/tasks.parquet")
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["__index_level_0__"]
    assert tasks.to_pydict() == {"task_index": [0], "__index_level_0__": ["grasp"]}
    for r in eps:
        data = pq.read_table(
            root
            / info["data_path"].format(
                chunk_index=r["data/chunk_index"], file_index=r["data/file_index"]
            )
        ).to_pydict()
        e = episodes[r["episode_index"]]
        assert data["index"] == list(range(r["dataset_from_index"], r["dataset_to_index"]))
        assert data["frame_index"] == list(range(r["length"]))
        assert np.allclose(data["observation.state"], e.state, atol=1e-6)
        assert np.allclose(data["action"], e.action, atol=1e-6)
        assert np.allclose(data["timestamp"], e.times - e.times[0], atol=1e-6)
        frame = _png_pixels(data["observation.images.instrument"][7]["bytes"])
        assert np.array_equal(frame, e.images[7])
    stats = json.loads((root / "meta/stats.json").read_text())
    all_actions = np.vstack([e.action for e in episodes])
    assert np.allclose(stats["action"]["mean"], all_actions.mean(0), atol=1e-6)
    assert np.allclose(stats["action"]["std"], all_actions.std(0), atol=1e-5)
    assert stats["action"]["count"] == [104]
    assert np.array(stats["observation.images.instrument"]["mean"]).shape == (3, 1, 1)


def test_a_writer_refuses_what_would_not_read_back(tmp_path: Path) -> None:
    (tmp_path / "there").mkdir()
    features = [Feature.vector("action", ACTION_NAMES)]
    with pytest.raises(FileExistsError):
        DatasetWriter(tmp_path / "there", fps=30, features=features, robot_type="x")
    w = DatasetWriter(tmp_path / "new", fps=30, features=features, robot_type="x")
    with pytest.raises(ValueError, match="no values"):
        w.add_episode({}, task="t", times=np.arange(3) / 30)
    with pytest.raises(ValueError, match="not"):
        w.add_episode({"action": np.zeros((3, 2))}, task="t", times=np.arange(3) / 30)
    with pytest.raises(ValueError, match="at least one episode"):
        w.finish()


def _record(path: Path, messages: list[tuple[str, dict[str, Any]]]) -> None:
    """A recording through flexbridge's own recorder, of hand-made slave reports."""
    from flexbridge.common.messages import JawMeasuredJs, MeasuredJs, OperatingState, SetpointJs
    from flexbridge.console.topics import from_json

    classes = {
        "measured_js": MeasuredJs,
        "jaw/measured_js": JawMeasuredJs,
        "setpoint_js": SetpointJs,
        "operating_state": OperatingState,
    }
    rec = recorder(path)
    for i, (topic, data) in enumerate(messages):
        rec.message("flexbridge", "lap1", topic, from_json(classes[topic], data), 10**9 + i)
    rec.finish()


def _wire(t: float, topic: str, **extra: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"stamp_mono": t, "stamp_epoch": 1.7e9 + t}
    joints = ["q1_bend", "q2_head", "q3_slider", "q4_rod"]
    if topic == "operating_state":
        state = extra.pop("fsm_state")
        crtk = {"IDLE": "DISABLED", "TELEOP": "ENABLED"}[state]
        base |= {
            "seq": int(t * 100),
            "state": crtk,
            "is_homed": True,
            "is_busy": False,
            "fsm_state": state,
            "fault": None,
            "fault_detail": "",
            "owner": "m1" if state == "TELEOP" else None,
            "masters": ["m1"],
        }
    elif topic == "measured_js":
        base |= {
            "name": joints,
            "position": [t - 1, 0, 0, 0],
            "velocity": [1.0, 0, 0, 0],
            "effort": [],
        }
    elif topic == "jaw/measured_js":
        base |= {"name": ["jaw"], "position": [0.1], "velocity": [], "effort": []}
    elif topic == "setpoint_js":
        base |= {"name": joints, "velocity": [1.0, 0, 0, 0], "limited": [False] * 4}
        base |= {"seq": None, "cmd_stamp_mono": None, "master": None}
    return base | extra


def test_the_command_line_turns_a_recording_into_a_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    messages: list[tuple[str, dict[str, Any]]] = [
        ("operating_state", _wire(1.0, "operating_state", fsm_state="IDLE"))
    ]
    messages.append(("operating_state", _wire(1.5, "operating_state", fsm_state="TELEOP")))
    for i in range(300):  # 3 s at 100 Hz
        t = 1.0 + i / 100
        for topic in ("measured_js", "jaw/measured_js", "setpoint_js"):
            messages.append((topic, _wire(t, topic)))
    messages.append(("operating_state", _wire(3.5, "operating_state", fsm_state="IDLE")))
    recording = tmp_path / "run.mcap"
    _record(recording, messages)
    out = tmp_path / "ds"
    assert main([str(recording), "--out", str(out), "--fps", "20", "--task", "reach"]) == 0
    said = capsys.readouterr().out
    assert "1 episodes, 40 frames at 20 fps" in said
    info = json.loads((out / "meta/info.json").read_text())
    assert (info["total_frames"], info["fps"]) == (40, 20)
    assert info["features"]["observation.state"]["names"] == list(STATE_NAMES)  # no force
    assert info["flexbridge"]["action"] == "setpoint"
    assert main([str(recording), "--out", str(out)]) == 1  # never overwritten
    assert "never overwritten" in capsys.readouterr().err
    assert main([str(tmp_path / "none.mcap"), "--out", str(tmp_path / "x")]) == 1
    with pytest.raises(SystemExit):
        main([str(recording), "--out", str(tmp_path / "y"), "--fps", "29.97"])
    with pytest.raises(SystemExit):
        main([str(recording), "--out", str(tmp_path / "y"), "--segment", "5:2"])
