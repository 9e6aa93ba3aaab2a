"""The instrument in 3D: the URDF, the transforms and the scene, against the kinematic model.

Poses are composed here with 4x4 matrices from the URDF's own joints and from the
published transforms, independently of the body module's quaternion chain, and compared
with its closed form (the flexure's arc, then the head) to 0.1 mm.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from typing import Any

import jsonschema
import numpy as np
import pytest

from flexbridge.bridges.model3d import (
    ROBOT_DESCRIPTION,
    SCENE,
    SCHEMAS,
    TRANSFORMS,
    Model3d,
    geometry_from_info,
    urdf,
)
from flexbridge.common.kinematics.body import PAPER_BODY, InstrumentBody, jaw_tips
from flexbridge.common.kinematics.gripper import TABLE_I, forward
from flexbridge.common.messages import Info, JawMeasuredJs, MeasuredJs
from flexbridge.common.states import JAW_NAME, JOINT_NAMES
from tests.bridges.foxglove_schema import problems

TOLERANCE_M = 1e-4  # 0.1 mm
POSES = [  # (q1, q2, q3, q4), theta_total
    ((0.0, 0.0, 0.0, 0.0), 0.0),
    ((math.radians(30), 0.0, 0.0, 0.0), math.radians(20)),
    ((math.radians(60), math.radians(45), 0.0, math.radians(-30)), math.radians(60)),
    ((math.radians(90), math.radians(-170), 0.0, math.radians(170)), math.radians(120)),
    ((math.radians(5), math.radians(90), 0.0, math.radians(90)), math.radians(179)),
]


def _rot(axis: np.ndarray, angle: float) -> Any:
    """A rotation matrix (Rodrigues), for the URDF's joints."""
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def _get(element: ET.Element, tag: str, attr: str) -> str:
    """``element``'s child ``tag``'s attribute ``attr``, which must be there."""
    child = element.find(tag)
    assert child is not None, f"{element.get('name')}: no <{tag}>"
    value = child.get(attr)
    assert value is not None, f"{element.get('name')}: <{tag}> has no {attr}"
    return value


def _xyz(element: ET.Element, tag: str) -> np.ndarray:
    return np.array([float(c) for c in _get(element, tag, "xyz").split()])


def _quat_matrix(q: dict[str, float]) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _urdf_world(text: str, values: dict[str, float]) -> dict[str, np.ndarray]:
    """Every link's 4x4 pose in the root, from the URDF's joints at ``values`` (mimic too)."""
    root = ET.fromstring(text)
    joints = list(root.iter("joint"))

    def value(j: ET.Element) -> float:
        mimic = j.find("mimic")
        if mimic is not None:
            return float(mimic.get("multiplier", "1")) * values[mimic.get("joint", "")]
        return values.get(j.get("name", ""), 0.0)

    world = {"base": np.eye(4)}
    pending = list(joints)
    while pending:
        for j in list(pending):
            parent, child = _get(j, "parent", "link"), _get(j, "child", "link")
            if parent not in world:
                continue
            t = np.eye(4)
            t[:3, 3] = _xyz(j, "origin")
            motion = np.eye(4)
            kind = j.get("type")
            if kind in ("revolute", "continuous"):
                motion[:3, :3] = _rot(_xyz(j, "axis"), value(j))
            elif kind == "prismatic":
                motion[:3, 3] = _xyz(j, "axis") * value(j)
            world[child] = world[parent] @ t @ motion
            pending.remove(j)
    return world


def _transforms_world(data: dict[str, Any], instrument: str) -> dict[str, np.ndarray]:
    """Every frame's 4x4 pose in ``<instrument>/base``, composed from FrameTransforms."""
    world = {f"{instrument}/base": np.eye(4)}
    pending = list(data["transforms"])
    while pending:
        for tf in list(pending):
            if tf["parent_frame_id"] not in world:
                continue
            m = np.eye(4)
            m[:3, :3] = _quat_matrix(tf["rotation"])
            m[:3, 3] = [tf["translation"][k] for k in "xyz"]
            world[tf["child_frame_id"]] = world[tf["parent_frame_id"]] @ m
            pending.remove(tf)
    return world


def _feed(model: Model3d, q: tuple[float, ...], theta: float, mono: float) -> list[Any]:
    jaw = JawMeasuredJs(
        stamp_mono=mono, stamp_epoch=1.7e9 + mono, name=(JAW_NAME,), position=(theta,),
        velocity=(), effort=(),
    )  # fmt: skip
    js = MeasuredJs(
        stamp_mono=mono, stamp_epoch=1.7e9 + mono, name=JOINT_NAMES, position=tuple(q),
        velocity=(0.0,) * 4, effort=(),
    )  # fmt: skip
    assert model.see(jaw) == []
    return model.see(js)


def test_the_urdf_parses_and_its_moving_joints_are_the_slaves() -> None:
    root = ET.fromstring(urdf("lap1"))
    joints = {j.get("name", ""): j for j in root.iter("joint")}
    links = {link.get("name") for link in root.iter("link")}
    leaders = {n for n, j in joints.items() if j.get("type") != "fixed" and j.find("mimic") is None}
    assert leaders == {*JOINT_NAMES, JAW_NAME}
    mimics = {n: j.find("mimic") for n, j in joints.items() if j.find("mimic") is not None}
    assert {m.get("joint") for m in mimics.values() if m is not None} == {"q1_bend", "jaw"}
    n = 6  # the paper's notches
    assert sorted(k for k in mimics if k.startswith("q1_bend_")) == [
        f"q1_bend_{i}" for i in range(1, n + 1)
    ]
    children = [_get(j, "child", "link") for j in joints.values()]
    assert len(children) == len(set(children)) == len(links) - 1  # a tree rooted at base
    assert set(children) | {"base"} == links


@pytest.mark.parametrize(("q", "theta"), POSES)
def test_the_urdf_at_the_slaves_joints_puts_the_jaw_tips_where_the_model_says(
    q: tuple[float, float, float, float], theta: float
) -> None:
    values = dict(zip(JOINT_NAMES, q, strict=True)) | {JAW_NAME: theta}
    world = _urdf_world(urdf("lap1"), values)
    for k, tip in enumerate(jaw_tips(q, theta), start=1):
        assert np.linalg.norm(world[f"jaw_{k}_tip"][:3, 3] - tip) < TOLERANCE_M


@pytest.mark.parametrize(("q", "theta"), POSES)
def test_the_transforms_put_the_jaw_tips_where_the_model_says(
    q: tuple[float, float, float, float], theta: float
) -> None:
    out = _feed(Model3d("lap1"), q, theta, 5.0)
    topics = [t for t, _, _ in out]
    assert topics == [SCENE, ROBOT_DESCRIPTION, TRANSFORMS]  # the scene first, once
    world = _transforms_world(out[-1][1], "lap1")
    tips = jaw_tips(q, theta)
    for k, tip in enumerate(tips, start=1):
        assert np.linalg.norm(world[f"lap1/jaw_{k}_tip"][:3, 3] - tip) < TOLERANCE_M
    # eq. 17: the tips are W apart; linkage B runs from its Q to the slider
    width = 2 * TABLE_I.jaw_length_mm * math.sin(theta / 2) * 1e-3
    assert abs(np.linalg.norm(np.subtract(*tips)) - width) < 1e-9
    for k in (1, 2):
        b = world[f"lap1/link_b_{k}"]
        end = b[:3, 3] + b[:3, :3] @ np.array([TABLE_I.b_mm * 1e-3, 0, 0])
        assert np.linalg.norm(end - world["lap1/slider"][:3, 3]) < 1e-9


def test_the_slider_sits_at_the_dl_the_scissor_model_gives() -> None:
    theta = math.radians(60)
    out = _feed(Model3d("lap1"), (0.0, 0.0, 0.0, 0.0), theta, 1.0)
    world = _transforms_world(out[-1][1], "lap1")
    dl = 3.544664e-3  # docs/model.md's table: 60 deg at dL = 3.544664 mm
    assert abs(forward(dl * 1e3).theta_total_rad - theta) < 1e-5
    pivot_x = world["lap1/jaw_1"][0, 3]
    assert abs((pivot_x - world["lap1/slider"][0, 3]) - (TABLE_I.l0_mm * 1e-3 - dl)) < 1e-8


def test_transforms_follow_the_slaves_clock_at_the_rate_asked() -> None:
    model = Model3d("lap1", rate_hz=50.0)  # half of measured_js's rate
    sent = 0
    for i in range(400):  # 4 s of measured_js at 100 Hz, jittered
        mono = 10.0 + i * 0.01 + (0.0004 if i % 3 else -0.0004)
        out = _feed(model, (0.1, 0.0, 0.0, 0.0), 0.2, mono)
        sent += sum(1 for t, _, _ in out if t == TRANSFORMS)
    assert 198 <= sent <= 201  # 50 Hz, not fewer for the jitter
    # a slave whose machine rebooted starts its clock again: the model follows at once
    again = _feed(model, (0.1, 0.0, 0.0, 0.0), 0.2, 5.0)
    assert [t for t, _, _ in again] == [SCENE, ROBOT_DESCRIPTION, TRANSFORMS]
    invalid = MeasuredJs(
        stamp_mono=0.0, stamp_epoch=1.7e9, name=JOINT_NAMES, position=(), velocity=(), effort=()
    )
    assert model.see(invalid) == [] and model.skipped_invalid == 1


def _sdk(data: Any, cls: Any) -> Any:
    """The JSON built into foxglove-sdk's own message types: each field must exist there."""
    import foxglove.messages as fm

    nested = {
        "transforms": fm.FrameTransform, "timestamp": fm.Timestamp, "translation": fm.Vector3,
        "rotation": fm.Quaternion, "entities": fm.SceneEntity, "lifetime": fm.Duration,
        "metadata": fm.KeyValuePair, "cubes": fm.CubePrimitive, "cylinders": fm.CylinderPrimitive,
        "pose": fm.Pose, "position": fm.Vector3, "orientation": fm.Quaternion, "size": fm.Vector3,
        "color": fm.Color, "deletions": fm.SceneEntityDeletion,
    }  # fmt: skip
    kwargs = {}
    for name, value in data.items():
        if isinstance(value, list):
            kwargs[name] = [_sdk(v, nested[name]) for v in value]
        elif isinstance(value, dict):
            kwargs[name] = _sdk(value, nested[name])
        else:
            kwargs[name] = value
    return cls(**kwargs)


def test_the_3d_messages_are_foxgloves_own_schemas_and_pass_its_checks() -> None:
    import foxglove.messages as fm

    out = _feed(Model3d("lap1"), (0.7, 0.3, 0.0, -0.4), 0.8, 3.0)
    for topic, data, _ in out:
        name, schema = SCHEMAS[topic]
        assert schema["title"] == name
        assert problems(schema) == [], topic
        jsonschema.validate(data, schema)
    by_topic = {t: d for t, d, _ in out}
    for topic, cls in ((TRANSFORMS, fm.FrameTransforms), (SCENE, fm.SceneUpdate)):
        assert SCHEMAS[topic][0] == f"foxglove.{cls.__name__}"
        built = _sdk(by_topic[topic], cls)  # a wrong field or type is refused here
        assert len(built.encode()) > 100
    entities = by_topic[SCENE]["entities"]
    assert {e["frame_id"] for e in entities} >= {"lap1/rod", "lap1/head", "lap1/jaw_1"}
    assert all(e["frame_locked"] for e in entities)
    assert ET.fromstring(by_topic[ROBOT_DESCRIPTION]["data"]).get("name") == "flexbridge_lap1"


def test_the_slaves_own_geometry_is_drawn_and_a_strange_one_refused() -> None:
    from flexbridge.common.config import to_dict
    from flexbridge.common.kinematics.bending import PAPER_FLEXURE

    paper = {"gripper": to_dict(TABLE_I), "bending": to_dict(PAPER_FLEXURE)}
    info = Info(instrument="lap1", software={}, config={}, model=paper)
    model = {**paper, "gripper": {**paper["gripper"], "jaw_length_mm": 30.0}}
    geometry = geometry_from_info(
        Info(instrument="lap1", software={}, config={}, model=model), PAPER_BODY
    )
    assert geometry.gripper.jaw_length_mm == 30.0
    m = Model3d("lap1")
    m.set_geometry(geometry)
    out = _feed(m, (0.0, 0.0, 0.0, 0.0), math.pi / 2, 1.0)
    world = _transforms_world(out[-1][1], "lap1")
    assert np.linalg.norm(world["lap1/jaw_1_tip"][:3, 3] - world["lap1/jaw_1"][:3, 3]) == (
        pytest.approx(0.030)
    )
    from flexbridge.common.errors import ProtocolError

    with pytest.raises(ProtocolError, match="not a geometry"):
        geometry_from_info(Info(instrument="lap1", software={}, config={}, model={"x": 1}))
    short = InstrumentBody(head_length_mm=10.0)
    with pytest.raises(ProtocolError, match="must exceed A \\+ B"):
        geometry_from_info(info, short)
    # the slave's own [body] wins over the stand-in
    longer = {**paper, "body": to_dict(InstrumentBody(rod_length_mm=400.0))}
    drawn = geometry_from_info(Info(instrument="lap1", software={}, config={}, model=longer))
    assert drawn.body.rod_length_mm == 400.0
