"""The instrument in 3D for Foxglove and ROS: a URDF, a scene of solids, and live transforms.

From the body of :mod:`flexbridge.common.kinematics.body` (the chain and its solids) and
the slave's own geometry (``info``'s ``model``):

* :func:`urdf`: the URDF. Its moving joints are named as the slave reports them:
  ``q1_bend``, ``q2_head``, ``q3_slider``, ``q4_rod`` (measured_js) and ``jaw``
  (jaw/measured_js), so a ROS ``robot_state_publisher`` fed those JointStates places the
  links. ``q1_bend`` and ``jaw`` are input joints on empty links: the flexure's hinges
  ``q1_bend_1..n`` mimic ``q1_bend`` by ``1/n`` and the jaws ``jaw_1``/``jaw_2`` mimic
  ``jaw`` by +-1/2. Linkage B turns nonlinearly with the jaw, which a mimic cannot say:
  it is in the scene and the transforms, not in the URDF.
* :meth:`Model3d.transforms`: ``foxglove.FrameTransforms`` of every link, from
  measured_js and jaw/measured_js, on frames ``<instrument>/<link>``.
* :meth:`Model3d.scene`: a ``foxglove.SceneUpdate`` of the solids, each entity locked to
  its link's frame, so the transforms move them.

Everything is JSON with a JSON schema (Foxglove's well-known schema names), the same on
the live WebSocket (``flexbridge foxglove``) and in a recording (``flexbridge record``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from collections.abc import Callable
from dataclasses import fields
from typing import Any
from xml.sax.saxutils import quoteattr

from flexbridge.common.client import NoReplyError, request_info
from flexbridge.common.errors import ModelRangeError, ProtocolError
from flexbridge.common.keys import Keys
from flexbridge.common.kinematics.bending import BendingGeometry
from flexbridge.common.kinematics.body import (
    HINGE_AXIS,
    PAPER_BODY,
    PAPER_GEOMETRY,
    ROLL_AXIS,
    InstrumentBody,
    InstrumentGeometry,
    LinkPose,
    Quat,
    Shape,
    axis_angle,
    link_poses,
    quat_mul,
    shapes,
)
from flexbridge.common.kinematics.gripper import GripperGeometry, forward
from flexbridge.common.messages import Info, JawMeasuredJs, MeasuredJs, Message
from flexbridge.common.states import JOINT_NAMES
from flexbridge.console.recover import Derive, Derived, RecoverError
from flexbridge.console.topics import TOPICS, from_json, parse_channel

TRANSFORMS = "3d/transforms"
SCENE = "3d/scene"
ROBOT_DESCRIPTION = "3d/robot_description"
CHANNELS = (TRANSFORMS, SCENE, ROBOT_DESCRIPTION)
"""The 3D topics, after ``<prefix>/<instrument>/`` like the slave's (Foxglove channels
only: they are never Zenoh keys)."""
DEFAULT_RATE_HZ = 30.0
"""Transforms per second at most: Foxglove's 3D panel interpolates between transforms, so
30 a second move smoothly, for under a third of measured_js's messages."""
SCENE_EVERY_S = 1.0
"""The scene and the URDF again every second, for a client or a seek that comes later."""
CYLINDER_TO_X: Quat = axis_angle((0.0, 1.0, 0.0), math.pi / 2)
"""Foxglove's and URDF's cylinders stand on z; the body's lie along x."""


def _obj(title: str, **props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _str(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _array(items: dict[str, Any], description: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


_TIME = _obj(
    "foxglove.Time",
    sec={"type": "integer", "minimum": 0, "description": "whole seconds"},
    nsec={"type": "integer", "minimum": 0, "maximum": 999_999_999, "description": "nanoseconds"},
)
_VEC3 = _obj("foxglove.Vector3", x=_num("x (m)"), y=_num("y (m)"), z=_num("z (m)"))
_QUAT = _obj("foxglove.Quaternion", x=_num("x"), y=_num("y"), z=_num("z"), w=_num("w"))
_POSE = _obj("foxglove.Pose", position=_VEC3, orientation=_QUAT)
_COLOR = _obj(
    "foxglove.Color",
    r=_num("red 0..1"),
    g=_num("green 0..1"),
    b=_num("blue 0..1"),
    a=_num("alpha 0..1"),
)
_UNUSED = _obj("foxglove.Primitive", pose=_POSE)
"""The primitives the scene does not use (their arrays stay empty)."""

FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = {
    **_obj(
        "foxglove.FrameTransforms",
        transforms=_array(
            _obj(
                "foxglove.FrameTransform",
                timestamp=_TIME,
                parent_frame_id=_str("the parent frame"),
                child_frame_id=_str("the link's frame"),
                translation=_VEC3,
                rotation=_QUAT,
            ),
            "every link's transform from its parent",
        ),
    ),
    "description": "The instrument's links, from measured_js and jaw/measured_js.",
}
SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    **_obj(
        "foxglove.SceneUpdate",
        deletions=_array(
            _obj(
                "foxglove.SceneEntityDeletion",
                timestamp=_TIME,
                type={"type": "integer", "description": "0 one id, 1 all"},
                id=_str("the entity"),
            ),
            "entities to delete (none)",
        ),
        entities=_array(
            _obj(
                "foxglove.SceneEntity",
                timestamp=_TIME,
                frame_id=_str("the link the solids are on"),
                id=_str("the link"),
                lifetime=_obj(
                    "foxglove.Duration",
                    sec={"type": "integer", "description": "s (0: forever)"},
                    nsec={"type": "integer", "description": "ns"},
                ),
                frame_locked={"type": "boolean", "description": "moves with its frame"},
                metadata=_array(
                    _obj("foxglove.KeyValuePair", key=_str("key"), value=_str("value")),
                    "what the link is",
                ),
                arrows=_array(_UNUSED, "unused"),
                cubes=_array(
                    _obj("foxglove.CubePrimitive", pose=_POSE, size=_VEC3, color=_COLOR), "boxes"
                ),
                spheres=_array(_UNUSED, "unused"),
                cylinders=_array(
                    _obj(
                        "foxglove.CylinderPrimitive",
                        pose=_POSE,
                        size=_VEC3,
                        bottom_scale=_num("bottom radius scale"),
                        top_scale=_num("top radius scale"),
                        color=_COLOR,
                    ),
                    "cylinders (axis along z)",
                ),
                lines=_array(_UNUSED, "unused"),
                triangles=_array(_UNUSED, "unused"),
                texts=_array(_UNUSED, "unused"),
                models=_array(_UNUSED, "unused"),
            ),
            "one entity per link",
        ),
    ),
    "description": "The instrument's solids, each locked to its link's frame.",
}
ROBOT_DESCRIPTION_SCHEMA: dict[str, Any] = {
    **_obj("flexbridge.RobotDescription", data=_str("the URDF (XML)")),
    "description": "The instrument's URDF, as ROS's robot_description carries it.",
}
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    TRANSFORMS: ("foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA),
    SCENE: ("foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    ROBOT_DESCRIPTION: ("flexbridge.RobotDescription", ROBOT_DESCRIPTION_SCHEMA),
}
"""Each 3D topic's schema name and JSON schema."""


def add_rate_argument(parser: argparse.ArgumentParser | Any) -> None:
    """``--3d-rate HZ`` (``rate_3d``), for every command that makes the model."""
    parser.add_argument(
        "--3d-rate",
        dest="rate_3d",
        type=float,
        default=DEFAULT_RATE_HZ,
        metavar="HZ",
        help=f"the 3D model's transforms per second at most (default {DEFAULT_RATE_HZ:g})",
    )


def stamp(epoch: float) -> dict[str, int]:
    """A Foxglove time from seconds since the epoch."""
    ns = max(0, round(epoch * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(v: tuple[float, float, float]) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _quat(q: Quat) -> dict[str, float]:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def rpy(q: Quat) -> tuple[float, float, float]:
    """URDF's fixed-axis roll, pitch, yaw of a rotation."""
    x, y, z, w = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def _solid_rotation(s: Shape) -> Quat:
    return quat_mul(s.rotation, CYLINDER_TO_X) if s.kind == "cylinder" else s.rotation


def geometry_from_info(info: Info, body: InstrumentBody = PAPER_BODY) -> InstrumentGeometry:
    """The geometry the slave uses (``info.model``: its gripper, flexure and ``[body]``).

    ``body`` stands in for a slave that reports no ``[body]``.

    Raises:
        ProtocolError: the slave's model is not a geometry this version knows.
    """
    try:
        bending = _dataclass_of(BendingGeometry, info.model["bending"])
        gripper = _dataclass_of(GripperGeometry, info.model["gripper"])
        if "body" in info.model:  # a slave before the 3D model has no [body]
            body = _dataclass_of(InstrumentBody, info.model["body"])
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError(f"info.model: not a geometry this version knows: {e}") from None
    problem = body.problem(gripper)
    if problem:
        raise ProtocolError(f"info.model: the slave's linkage does not fit the body: {problem}")
    return InstrumentGeometry(body, bending, gripper)


def _dataclass_of(cls: Any, values: Any) -> Any:
    names = {f.name for f in fields(cls) if f.init}
    if not isinstance(values, dict) or set(values) - names:
        raise ValueError(f"{cls.__name__}: unexpected {values!r}")
    return cls(**values)


def _link_xml(name: str, visuals: list[Shape], colors: list[Any]) -> list[str]:
    """A URDF link with its visuals (materials by index into ``colors``)."""
    if not visuals:
        return [f'  <link name="{name}"/>']
    out = [f'  <link name="{name}">']
    for s in visuals:
        r, p, y = rpy(_solid_rotation(s))
        if s.kind == "cylinder":
            geom = f'<cylinder radius="{s.size[1] / 2:.6g}" length="{s.size[0]:.6g}"/>'
        else:
            geom = f'<box size="{s.size[0]:.6g} {s.size[1]:.6g} {s.size[2]:.6g}"/>'
        out.append(
            f'    <visual name={quoteattr(s.name)}><origin xyz="{_xyz(s.center)}" '
            f'rpy="{r:.9g} {p:.9g} {y:.9g}"/><geometry>{geom}</geometry>'
            f'<material name="c{colors.index(s.color)}"/></visual>'
        )
    out.append("  </link>")
    return out


def urdf(instrument: str, geometry: InstrumentGeometry = PAPER_GEOMETRY) -> str:
    """The instrument's URDF (links in metres, joints named as measured_js and the jaw)."""
    g = geometry
    n = g.bending.notches_per_side
    lines = [
        '<?xml version="1.0"?>',
        f"<!-- flexbridge: the 4-DOF flexible instrument {instrument}, generated from its "
        "geometry (docs/model.md) -->",
        f"<robot name={quoteattr('flexbridge_' + instrument)}>",
    ]
    by_link: dict[str, list[Shape]] = {}
    for s in shapes(g):
        by_link.setdefault(s.link, []).append(s)
    colors = sorted({s.color for s in shapes(g)})
    for i, c in enumerate(colors):
        lines.append(
            f'  <material name="c{i}"><color rgba="{" ".join(f"{v:g}" for v in c)}"/></material>'
        )

    def link(name: str) -> None:
        lines.extend(_link_xml(name, by_link.get(name, []), colors))

    def joint(name: str, kind: str, parent: str, child: str, **at: Any) -> None:
        """A joint; ``at``: ``xyz`` (its origin), ``axis``, ``limit`` (lo, hi, v), ``mimic``."""
        inner = f'<parent link="{parent}"/><child link="{child}"/>'
        inner += f'<origin xyz="{_xyz(at.get("xyz", (0.0, 0.0, 0.0)))}"/>'
        if "axis" in at:
            inner += f'<axis xyz="{_xyz(at["axis"])}"/>'
        if "limit" in at:
            lo, hi, velocity = at["limit"]
            inner += (
                f'<limit lower="{lo:.9g}" upper="{hi:.9g}" velocity="{velocity:.9g}" effort="100"/>'
            )
        if "mimic" in at:
            leader, multiplier = at["mimic"]
            inner += f'<mimic joint="{leader}" multiplier="{multiplier:.12g}" offset="0"/>'
        lines.append(f'  <joint name="{name}" type="{kind}">{inner}</joint>')

    mm = 1e-3
    zero = link_poses((0.0, 0.0, 0.0, 0.0), 0.0, g)
    pose = {p.link: p.translation for p in zero}
    theta_max = g.bending.max_angle_rad
    for name in ("base", "rod", "q1_bend_input", *(f"flexure_{i}" for i in range(n + 1))):
        link(name)
    joint("q4_rod", "continuous", "base", "rod", axis=ROLL_AXIS)
    joint("flexure_0", "fixed", "rod", "flexure_0", xyz=pose["flexure_0"])
    hinge = {"axis": HINGE_AXIS}
    joint("q1_bend", "revolute", "rod", "q1_bend_input", xyz=pose["flexure_0"],
          limit=(0.0, theta_max, 2 * math.pi), **hinge)  # fmt: skip
    for i in range(1, n + 1):
        joint(f"q1_bend_{i}", "revolute", f"flexure_{i - 1}", f"flexure_{i}",
              xyz=pose[f"flexure_{i}"], limit=(0.0, theta_max / n, 2 * math.pi / n),
              mimic=("q1_bend", 1.0 / n), **hinge)  # fmt: skip
    for name in ("head", "jaw_input", "jaw_1", "jaw_2", "jaw_1_tip", "jaw_2_tip", "slider"):
        link(name)
    joint("q2_head", "continuous", f"flexure_{n}", "head", xyz=pose["head"], axis=ROLL_AXIS)
    pivot = (g.body.head_length_mm * mm, 0.0, 0.0)
    joint("jaw", "revolute", "head", "jaw_input", xyz=pivot, limit=(0.0, math.pi, 4 * math.pi),
          **hinge)  # fmt: skip
    for k, sign in ((1, 0.5), (2, -0.5)):
        lo, hi = sorted((0.0, sign * math.pi))
        joint(f"jaw_{k}", "revolute", "head", f"jaw_{k}", xyz=pivot,
              limit=(lo, hi, 2 * math.pi), mimic=("jaw", sign), **hinge)  # fmt: skip
        joint(f"jaw_{k}_tip", "fixed", f"jaw_{k}", f"jaw_{k}_tip",
              xyz=(g.gripper.jaw_length_mm * mm, 0.0, 0.0))  # fmt: skip
    lo_mm, hi_mm = g.gripper.reach_mm
    joint("q3_slider", "prismatic", "head", "slider",
          xyz=(pivot[0] - g.gripper.l0_mm * mm, 0.0, 0.0), axis=ROLL_AXIS,
          limit=(lo_mm * mm, hi_mm * mm, 0.05))  # fmt: skip
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _xyz(v: tuple[float, float, float]) -> str:
    return " ".join(f"{c:.9g}" for c in v)


Out = list[tuple[str, dict[str, Any], float]]
"""The model's messages: (topic after ``<prefix>/<instrument>/``, JSON, stamp_epoch)."""


class Model3d:
    """One instrument's 3D channels, fed the slave's messages (thread-safe).

    Transforms go out on a measured_js at most ``rate_hz`` times a second of the slave's
    own clock (``stamp_mono``), so a recording's rate is the slave's, not the arrival's;
    the scene and the URDF go out first and every :data:`SCENE_EVERY_S` after.
    """

    def __init__(
        self,
        instrument: str,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        geometry: InstrumentGeometry = PAPER_GEOMETRY,
    ) -> None:
        """``rate_hz`` > 0 bounds the transforms."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz = {rate_hz!r}: must be > 0")
        self.instrument = instrument
        self.period_s = 1.0 / rate_hz
        self._lock = threading.Lock()
        self._geometry = geometry
        self._urdf = urdf(instrument, geometry)
        self._jaw: float | None = None
        self._next_due = -math.inf
        self._last_mono = -math.inf
        self._last_scene = -math.inf
        self.skipped_invalid = 0
        """measured_js without a valid estimate (stamp 0 or no positions): nothing drawn."""

    @property
    def geometry(self) -> InstrumentGeometry:
        """The geometry in use."""
        return self._geometry

    @property
    def description(self) -> str:
        """The URDF in use."""
        return self._urdf

    def set_geometry(self, geometry: InstrumentGeometry) -> None:
        """Use the slave's geometry from now on (the scene and URDF go out again)."""
        with self._lock:
            self._geometry = geometry
            self._urdf = urdf(self.instrument, geometry)
            self._last_scene = -math.inf

    def frame(self, link: str) -> str:
        """A link's Foxglove frame id."""
        return f"{self.instrument}/{link}"

    def see(self, msg: Message) -> Out:
        """One message from the slave: the 3D messages it makes due (often none)."""
        if isinstance(msg, JawMeasuredJs):
            if msg.stamp_mono > 0 and msg.position:
                with self._lock:
                    self._jaw = msg.position[0]
            return []
        if not isinstance(msg, MeasuredJs):
            return []
        with self._lock:
            if msg.stamp_mono <= 0 or len(msg.position) != len(JOINT_NAMES):
                self.skipped_invalid += 1
                return []
            if msg.stamp_mono < self._last_mono:  # a new clock (the slave's machine rebooted)
                self._next_due = self._last_scene = -math.inf
            self._last_mono = msg.stamp_mono
            if msg.stamp_mono < self._next_due:
                return []
            # on a grid of the period (so a jittery 100 Hz measured_js gives 50 Hz, not
            # fewer); after a gap of a period or more the grid starts again from this one
            late = msg.stamp_mono - self._next_due
            self._next_due = (
                self._next_due + self.period_s
                if late < self.period_s
                else msg.stamp_mono + self.period_s
            )
            scene_due = msg.stamp_mono - self._last_scene >= SCENE_EVERY_S
            if scene_due:
                self._last_scene = msg.stamp_mono
            geometry, jaw, description = self._geometry, self._jaw, self._urdf
        q = (msg.position[0], msg.position[1], msg.position[2], msg.position[3])
        if jaw is None:
            jaw = self._jaw_from_slider(q[2], geometry)
        out: Out = []
        epoch = msg.stamp_epoch
        if scene_due:
            out.append((SCENE, self.scene(epoch, geometry), epoch))
            out.append((ROBOT_DESCRIPTION, {"data": description}, epoch))
        poses = link_poses(q, jaw, geometry)
        out.append((TRANSFORMS, self.transforms(poses, epoch), epoch))
        return out

    @staticmethod
    def _jaw_from_slider(slider_m: float, geometry: InstrumentGeometry) -> float:
        """Before the first jaw/measured_js: the jaw angle the slider's dL gives (0 outside)."""
        try:
            return forward(slider_m * 1000.0, geometry.gripper).theta_total_rad
        except ModelRangeError:
            return 0.0

    def transforms(self, poses: list[LinkPose], epoch: float) -> dict[str, Any]:
        """``foxglove.FrameTransforms`` of every link."""
        t = stamp(epoch)
        return {
            "transforms": [
                {
                    "timestamp": t,
                    "parent_frame_id": self.frame(p.parent),
                    "child_frame_id": self.frame(p.link),
                    "translation": _vec(p.translation),
                    "rotation": _quat(p.rotation),
                }
                for p in poses
            ]
        }

    def scene(self, epoch: float, geometry: InstrumentGeometry | None = None) -> dict[str, Any]:
        """``foxglove.SceneUpdate``: one entity per link, its solids locked to its frame."""
        g = geometry or self._geometry
        t = stamp(epoch)
        by_link: dict[str, list[Shape]] = {}
        for s in shapes(g):
            by_link.setdefault(s.link, []).append(s)
        entities = []
        for link, solids in by_link.items():
            cubes, cylinders = [], []
            for s in solids:
                pose = {"position": _vec(s.center), "orientation": _quat(_solid_rotation(s))}
                color = dict(zip("rgba", s.color, strict=True))
                if s.kind == "cylinder":
                    size = {"x": s.size[1], "y": s.size[2], "z": s.size[0]}
                    cylinders.append(
                        {
                            "pose": pose,
                            "size": size,
                            "bottom_scale": 1.0,
                            "top_scale": 1.0,
                            "color": color,
                        }
                    )
                else:
                    cubes.append({"pose": pose, "size": _vec(s.size), "color": color})
            entities.append(
                {
                    "timestamp": t,
                    "frame_id": self.frame(link),
                    "id": f"{self.instrument}/{link}",
                    "lifetime": {"sec": 0, "nsec": 0},
                    "frame_locked": True,
                    "metadata": [{"key": "solids", "value": ", ".join(s.name for s in solids)}],
                    "arrows": [],
                    "cubes": cubes,
                    "spheres": [],
                    "cylinders": cylinders,
                    "lines": [],
                    "triangles": [],
                    "texts": [],
                    "models": [],
                }
            )
        return {"deletions": [], "entities": entities}


def fetch_geometry(
    session: Any,
    keys: Keys,
    model: Model3d,
    *,
    on_info: Callable[[Info], None] | None = None,
    attempts: int = 5,
    timeout_s: float = 2.0,
    stop: threading.Event | None = None,
) -> threading.Thread:
    """Ask the slave for its geometry in the background; the model keeps the paper's meanwhile.

    ``on_info`` also receives the reply (the limits, the access rules). A slave that does
    not answer within ``attempts`` tries leaves the paper's geometry, said on stderr.
    """

    def run() -> None:
        for _ in range(attempts):
            if stop is not None and stop.is_set():
                return
            try:
                info = request_info(session, keys, timeout_s)
            except NoReplyError:
                continue
            except ProtocolError as e:
                print(f"3d: {keys.base}: info refused: {e}", file=sys.stderr, flush=True)
                return
            try:
                model.set_geometry(geometry_from_info(info, model.geometry.body))
            except ProtocolError as e:
                print(
                    f"3d: {keys.base}: {e}; drawing the paper's geometry",
                    file=sys.stderr,
                    flush=True,
                )
            if on_info is not None:
                on_info(info)
            return
        print(
            f"3d: {keys.base}: no info from the slave; drawing the paper's geometry",
            file=sys.stderr,
            flush=True,
        )

    thread = threading.Thread(target=run, name=f"info-{keys.instrument}", daemon=True)
    thread.start()
    return thread


def deriver(
    rate_hz: float = DEFAULT_RATE_HZ, geometry: InstrumentGeometry = PAPER_GEOMETRY
) -> Derive:
    """What adds the 3D model to a recording that lacks it (``flexbridge foxglove --from``).

    Each instrument's model is fed its recorded measured_js and jaw/measured_js, in file
    order; a record that is not a valid message is left as it is and draws nothing.

    Raises (from the returned function):
        RecoverError: the recording holds the 3D model already.
    """
    models: dict[tuple[str, str], Model3d] = {}
    schemas = {t: json.dumps(schema).encode() for t, (_, schema) in SCHEMAS.items()}

    def derive(topic: str, record: Any) -> list[Derived]:
        key = topic.lstrip("/")
        if any(key.endswith("/" + c) for c in CHANNELS):
            raise RecoverError(f"{topic}: the recording holds the 3D model already")
        where = parse_channel(key)
        if where is None or where[1] not in ("measured_js", "jaw/measured_js"):
            return []
        instrument, name = where
        try:
            msg = from_json(TOPICS[name], json.loads(record.data))
        except (ProtocolError, ValueError):
            return []
        prefix = key[: -len(f"/{instrument}/{name}")]
        model = models.get((prefix, instrument))
        if model is None:
            model = models[(prefix, instrument)] = Model3d(
                instrument, rate_hz=rate_hz, geometry=geometry
            )
        return [
            Derived(
                f"/{prefix}/{instrument}/{t}",
                SCHEMAS[t][0],
                schemas[t],
                json.dumps(data).encode(),
                round(epoch * 1e9),
            )
            for t, data, epoch in model.see(msg)
        ]

    return derive
