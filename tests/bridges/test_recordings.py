"""Recordings that Foxglove, the official MCAP reader, ros2 bag and rosbags all open."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from flexbridge.bridges.model3d import SCHEMAS
from flexbridge.bridges.recording import recorder
from flexbridge.common.messages import MeasuredJs, Message, SetpointJs
from flexbridge.common.states import JOINT_NAMES
from flexbridge.console.record import ALIVE_SCHEMA, CLOCKS
from flexbridge.console.topics import STATE_TOPICS, TOPICS, as_json, from_json, json_schema
from tests.bridges.foxglove_schema import problems
from tests.messages import EXAMPLES


def test_the_checker_refuses_what_foxglove_refuses() -> None:
    assert problems({"type": "object", "properties": {"a": {"type": ["integer", "null"]}}})
    assert problems({"type": "object", "properties": {"c": {"type": "object"}}})
    assert problems({"type": "object", "properties": {"a": {"anyOf": [{"type": "number"}]}}})
    assert problems({"type": "object", "properties": {"a": {"type": "array"}}})
    assert problems({"type": "array", "items": {"type": "number"}})
    assert not problems({"type": "object", "properties": {"a": {"type": "number"}}})


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_every_schema_flexbridge_writes_is_one_foxglove_parses(topic: str) -> None:
    schema = json_schema(TOPICS[topic])
    assert problems(schema) == []
    for name, prop in schema["properties"].items():
        assert prop.get("description"), f"{topic}.{name} has no description"
    assert problems(ALIVE_SCHEMA) == []


@pytest.mark.parametrize("cls", [TOPICS[t] for t in sorted(TOPICS)], ids=lambda c: c.__name__)
def test_every_message_validates_against_its_schema_and_comes_back(cls: type[Message]) -> None:
    msg = EXAMPLES[cls]
    data = as_json(msg)
    jsonschema.validate(data, json_schema(cls))
    assert from_json(cls, data) == msg


def test_a_nil_is_absent_so_the_record_still_validates() -> None:
    msg = SetpointJs(
        stamp_mono=1.0,
        stamp_epoch=2.0,
        name=JOINT_NAMES,
        velocity=(0.0,) * 4,
        limited=(False,) * 4,
        seq=None,
        cmd_stamp_mono=None,
        master=None,
    )
    data = as_json(msg)
    assert "seq" not in data and "master" not in data
    jsonschema.validate(data, json_schema(SetpointJs))
    assert from_json(SetpointJs, data) == msg


def _record(path: Path, profile: str) -> None:
    rec = recorder(path, profile=profile)
    for topic, cls in TOPICS.items():
        rec.message("flexbridge", "lap1", topic, EXAMPLES[cls])
    rec.message(
        "flexbridge", "lap1", "alive", {"key": "flexbridge/lap1/alive/slave/x", "alive": True}
    )
    rec.finish()


def test_the_official_reader_reads_every_message_with_its_seq_and_epoch(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _record(path, "json")
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
            assert problems(json.loads(schema.data)) == [], schema.name
        seen = {}
        for found, channel, message in reader.iter_messages():
            assert found is not None
            data = json.loads(message.data)
            jsonschema.validate(data, json.loads(found.data))
            seen[channel.topic] = (message, data)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(seen) == len(TOPICS) + 1 + len(SCHEMAS)  # and the 3D model's three
    assert all(topic.startswith("/flexbridge/lap1/") for topic in seen)
    found_schemas = {s.name for s in summary.schemas.values()}
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate"} <= found_schemas
    transforms, data = seen["/flexbridge/lap1/3d/transforms"]
    js = EXAMPLES[MeasuredJs]
    assert isinstance(js, MeasuredJs)
    assert transforms.publish_time == round(js.stamp_epoch * 1e9)  # on the slave's stamp
    tips = {t["child_frame_id"] for t in data["transforms"]}
    assert {"lap1/jaw_1_tip", "lap1/jaw_2_tip"} <= tips
    assert "<robot" in seen["/flexbridge/lap1/3d/robot_description"][1]["data"]
    state, data = seen["/flexbridge/lap1/operating_state"]
    assert state.sequence == data["seq"] == 4
    assert state.publish_time == round(data["stamp_epoch"] * 1e9)
    servo, data = seen["/flexbridge/lap1/servo_jv/master1"]
    assert servo.sequence == data["seq"] == 7
    assert metadata["flexbridge.clocks"]["publish_time"] == CLOCKS["publish_time"]
    assert metadata["flexbridge.clocks"]["wire_version"] == "2"


def test_a_recording_without_the_model_has_none_of_its_channels(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    rec = recorder(path, model_rate_hz=None)
    rec.message("flexbridge", "lap1", "measured_js", EXAMPLES[MeasuredJs])
    rec.finish()
    with path.open("rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}  # type: ignore[union-attr]
    assert topics == {"/flexbridge/lap1/measured_js"}


def test_a_ros2_recording_is_read_by_rosbags_as_joint_states(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    path = tmp_path / "ros2.mcap"
    _record(path, "ros2")
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {
            "/flexbridge/lap1/measured_js": "sensor_msgs/msg/JointState",
            "/flexbridge/lap1/setpoint_js": "sensor_msgs/msg/JointState",
            "/flexbridge/lap1/jaw/measured_js": "sensor_msgs/msg/JointState",
            "/flexbridge/lap1/operating_state": "crtk_msgs/msg/OperatingState",
            "/flexbridge/lap1/teleop/following": "std_msgs/msg/Bool",
            "/flexbridge/lap1/teleop/scale": "std_msgs/msg/Float64",
            "/flexbridge/lap1/teleop/operator_present": "std_msgs/msg/Bool",
        }
        got: dict[str, Any] = {}
        for connection, _, raw in reader.messages():
            got[connection.topic] = reader.deserialize(raw, connection.msgtype)
    measured = got["/flexbridge/lap1/measured_js"]
    assert list(measured.name) == list(JOINT_NAMES)
    assert list(measured.position) == pytest.approx([0.5, 1.0, 0.002, -0.3])
    assert measured.header.stamp.sec == 1765650000
    jaw = got["/flexbridge/lap1/jaw/measured_js"]
    assert list(jaw.name) == ["jaw"] and list(jaw.position) == pytest.approx([0.66])
    state = got["/flexbridge/lap1/operating_state"]
    assert (state.state, state.is_homed, state.is_busy) == ("ENABLED", True, False)
    assert got["/flexbridge/lap1/teleop/scale"].data == 0.5  # the example's
    assert got["/flexbridge/lap1/teleop/following"].data is True
    # and the other official reader, mcap-ros2-support's decoder, agrees
    from mcap_ros2.decoder import DecoderFactory

    with path.open("rb") as f:
        decoded = {
            c.topic: m
            for _, c, _, m in make_reader(
                f, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages()
        }
    assert list(decoded["/flexbridge/lap1/setpoint_js"].velocity) == pytest.approx(
        [0.1, 0.0, 0.0, 0.0]
    )


def test_state_topics_are_the_slaves() -> None:
    assert "servo_jv" not in STATE_TOPICS


def test_foxglove_from_adds_the_3d_model_to_a_recording_made_without_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import dataclasses

    from flexbridge.bridges.foxglove import main as foxglove_main
    from flexbridge.common.messages import JawMeasuredJs

    old = tmp_path / "old.mcap"
    rec = recorder(old, model_rate_hz=None)  # as before the 3D model, or --no-3d
    js, jaw = EXAMPLES[MeasuredJs], EXAMPLES[JawMeasuredJs]
    assert isinstance(js, MeasuredJs) and isinstance(jaw, JawMeasuredJs)
    for i in range(100):  # 1 s at 100 Hz
        t = 10.0 + i * 0.01
        rec.message("flexbridge", "lap1", "jaw/measured_js", dataclasses.replace(jaw, stamp_mono=t))
        rec.message(
            "flexbridge",
            "lap1",
            "measured_js",
            dataclasses.replace(js, stamp_mono=t, stamp_epoch=1.7e9 + t),
        )
    rec.finish()
    assert foxglove_main(["--from", str(old)]) == 0
    new = tmp_path / "old.3d.mcap"
    assert f"wrote {new}" in capsys.readouterr().out
    counts: dict[str, int] = {}
    with new.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            assert problems(json.loads(schema.data)) == [], schema.name
        for found, channel, message in reader.iter_messages():
            assert found is not None
            jsonschema.validate(json.loads(message.data), json.loads(found.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert (
        counts["/flexbridge/lap1/measured_js"] == counts["/flexbridge/lap1/jaw/measured_js"] == 100
    )
    assert counts["/flexbridge/lap1/3d/transforms"] == 30  # 1 s at 30 Hz
    assert (
        counts["/flexbridge/lap1/3d/scene"] == counts["/flexbridge/lap1/3d/robot_description"] == 1
    )
    assert foxglove_main(["--from", str(new), "--out", str(tmp_path / "twice.mcap")]) == 2
    assert "holds the 3D model already" in capsys.readouterr().err
    assert not (tmp_path / "twice.mcap").exists()
    assert foxglove_main(["--from", str(old)]) == 2  # never overwrites
    assert "exists already" in capsys.readouterr().err
    (tmp_path / "x.mcap").write_text("not mcap")
    assert foxglove_main(["--from", str(tmp_path / "x.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
