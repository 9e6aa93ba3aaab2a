"""flexbridge's state as ROS 2 messages: names, types and CDR, through ``rosbags``.

Pure conversions, no I/O: the ROS 2 republisher (``flexbridge ros2``) and the ros2-profile
recorder (``flexbridge record --profile ros2``) both use them. The CDR is ``rosbags``'s
(``serialize_cdr``), never written by hand.

* ``measured_js``, ``setpoint_js`` and ``jaw/measured_js`` become
  ``sensor_msgs/msg/JointState`` (header stamp from ``stamp_epoch``; ``setpoint_js``
  carries the applied velocities and no position).
* ``operating_state`` becomes CRTK's ``crtk_msgs/msg/OperatingState`` (header, state,
  is_homed, is_busy), defined here from CRTK's message text since rosbags does not ship it.
* ``teleop`` becomes three topics, as the dVRK's console and teleop components have them:
  ``teleop/following`` and ``teleop/operator_present`` (``std_msgs/msg/Bool``) and
  ``teleop/scale`` (``std_msgs/msg/Float64``).

The other way (``flexbridge ros2 --inbound``, :mod:`flexbridge.bridges.ros2inbound`):
``servo_jv`` (``sensor_msgs/msg/JointState``), ``state_command`` (CRTK's
``crtk_msgs/msg/StringStamped``), ``teleop/set_scale`` (``std_msgs/msg/Float64``) and
``console/operator_present`` (``std_msgs/msg/Bool``), decoded by :func:`from_cdr`.

ROS names allow only letters, digits and ``_`` in each token, and a token may not start
with a digit; flexbridge ids also allow ``.`` and ``-`` and a leading digit.
:func:`ros_token` maps each other character to ``_`` and puts ``n`` before a leading
digit (``lap-1`` -> ``lap_1``, ``3rd.arm`` -> ``n3rd_arm``). Two ids that map to the same
token are refused together (:func:`ros_topics`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from flexbridge.common.errors import MissingExtraError
from flexbridge.common.keys import Keys
from flexbridge.common.messages import (
    JawMeasuredJs,
    MeasuredJs,
    Message,
    OperatingState,
    SetpointJs,
    Teleop,
)

JOINT_STATE = "sensor_msgs/msg/JointState"
OPERATING_STATE = "crtk_msgs/msg/OperatingState"
CRTK_OPERATING_STATE_MSG = """std_msgs/Header header
string state
bool is_homed
bool is_busy
"""
"""CRTK's ``operating_state.msg`` (crtk_msgs), as CRTK defines it."""

STRING_STAMPED = "crtk_msgs/msg/StringStamped"
CRTK_STRING_STAMPED_MSG = """std_msgs/Header header
string string
"""
"""CRTK's ``StringStamped.msg`` (crtk_msgs): the type of ``state_command``."""
BOOL = "std_msgs/msg/Bool"
FLOAT64 = "std_msgs/msg/Float64"

ROS_TOPICS: dict[str, str] = {
    "measured_js": JOINT_STATE,
    "setpoint_js": JOINT_STATE,
    "jaw/measured_js": JOINT_STATE,
    "operating_state": OPERATING_STATE,
    "teleop/following": BOOL,
    "teleop/scale": FLOAT64,
    "teleop/operator_present": BOOL,
}
"""ROS topic (after ``/<prefix>/<id>/``) -> its ROS 2 type, for what goes to ROS."""
ROS_SOURCES: dict[str, str] = {t: "teleop" if t.startswith("teleop/") else t for t in ROS_TOPICS}
"""ROS topic -> the flexbridge topic it is made from (``teleop`` makes three)."""

INBOUND_TOPICS: dict[str, str] = {
    "servo_jv": JOINT_STATE,
    "state_command": STRING_STAMPED,
    "teleop/set_scale": FLOAT64,
    "console/operator_present": BOOL,
}
"""ROS topic (after ``/<prefix>/<id>/``) -> its ROS 2 type, for what comes from ROS."""

DEFAULT_NAMESPACE = "ros2"
"""The Zenoh key prefix of the CDR copies: run zenoh-bridge-ros2dds with this namespace
(``namespace: "/ros2"``) and ROS 2 sees ``/flexbridge/<id>/...`` without it."""

_TOKEN_BAD = re.compile(r"[^A-Za-z0-9_]")


def ros_token(name: str) -> str:
    """One ROS name token for a flexbridge id or prefix chunk."""
    token = _TOKEN_BAD.sub("_", name)
    return f"n{token}" if token[:1].isdigit() else token


@dataclass(frozen=True, slots=True)
class RosTopic:
    """Where one flexbridge topic of one instrument appears in ROS 2."""

    topic: str
    """The ROS 2 topic name, ``/flexbridge/lap1/measured_js``."""
    ros_type: str
    key: str
    """The Zenoh key zenoh-bridge-ros2dds (with the namespace) maps to that topic."""


def ros_topics(
    keys: Keys, namespace: str = DEFAULT_NAMESPACE, table: dict[str, str] = ROS_TOPICS
) -> dict[str, RosTopic]:
    """ROS topic suffix -> where it is, for one instrument (``table``: the way it goes).

    Raises:
        ValueError: the namespace is empty (the copies would share the native keys) or not
            a plain key chunk.
    """
    if not namespace or _TOKEN_BAD.sub("", namespace.replace("/", "")) != namespace.replace(
        "/", ""
    ):
        raise ValueError(
            f"ROS namespace {namespace!r}: must be letters, digits, '_' and '/', not empty "
            "(the CDR copies must not share the native msgpack keys)"
        )
    base = "/" + "/".join(ros_token(c) for c in keys.prefix.split("/"))
    base += "/" + ros_token(keys.instrument)
    ns = namespace.strip("/")
    out = {}
    for name, ros_type in table.items():
        topic = f"{base}/{name}"
        out[name] = RosTopic(topic, ros_type, f"{ns}{topic}")
    return out


@cache
def typestore() -> Any:
    """The type store: rosbags' ROS 2 Humble types, with CRTK's OperatingState added.

    Raises:
        MissingExtraError: rosbags is not installed (the ``bridges`` extra).
    """
    try:
        from rosbags.typesys import (  # noqa: PLC0415 - optional: the bridges extra
            Stores,
            get_types_from_msg,
            get_typestore,
        )
    except ImportError:
        raise MissingExtraError(
            "the ROS 2 forms need rosbags: pip install 'flexbridge[bridges]'"
        ) from None
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CRTK_OPERATING_STATE_MSG, OPERATING_STATE))
    store.register(get_types_from_msg(CRTK_STRING_STAMPED_MSG, STRING_STAMPED))
    return store


@cache
def msgdef(ros_type: str) -> str:
    """The message definition text (with its dependencies) that a ros2 MCAP schema holds."""
    text, _ = typestore().generate_msgdef(ros_type, ros_version=2)
    return str(text)


def _header(stamp_epoch: float, frame_id: str) -> Any:
    t = typestore().types
    sec = int(stamp_epoch)
    nanosec = min(999_999_999, round((stamp_epoch - sec) * 1e9))
    stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _floats(values: tuple[float, ...]) -> Any:
    return np.array(values, dtype=np.float64)


def to_ros(msg: Message, frame_id: str = "") -> tuple[str, Any] | None:
    """(ROS type, ROS message) of a flexbridge message, or None for one without a ROS form."""
    t = typestore().types
    if isinstance(msg, MeasuredJs | JawMeasuredJs):
        js = t[JOINT_STATE](
            header=_header(msg.stamp_epoch, frame_id),
            name=list(msg.name),
            position=_floats(msg.position),
            velocity=_floats(msg.velocity),
            effort=_floats(msg.effort),
        )
        return JOINT_STATE, js
    if isinstance(msg, SetpointJs):
        js = t[JOINT_STATE](
            header=_header(msg.stamp_epoch, frame_id),
            name=list(msg.name),
            position=_floats(()),
            velocity=_floats(msg.velocity),
            effort=_floats(()),
        )
        return JOINT_STATE, js
    if isinstance(msg, OperatingState):
        state = t[OPERATING_STATE](
            header=_header(msg.stamp_epoch, frame_id),
            state=str(msg.state),
            is_homed=msg.is_homed,
            is_busy=msg.is_busy,
        )
        return OPERATING_STATE, state
    return None


def ros_forms(msg: Message, topic: str, frame_id: str = "") -> list[tuple[str, str, bytes]]:
    """Each (ROS topic suffix, ROS type, CDR bytes) of a flexbridge message on ``topic``.

    One for the joint states and operating_state, three for teleop, none for the rest.
    """
    store = typestore()
    if isinstance(msg, Teleop):
        t = store.types
        parts = (
            ("teleop/following", BOOL, t[BOOL](data=msg.following)),
            ("teleop/scale", FLOAT64, t[FLOAT64](data=float(msg.scale))),
            ("teleop/operator_present", BOOL, t[BOOL](data=msg.operator_present)),
        )
        return [(name, ty, bytes(store.serialize_cdr(m, ty))) for name, ty, m in parts]
    found = to_ros(msg, frame_id)
    if found is None or topic not in ROS_TOPICS:
        return []
    ros_type, ros_msg = found
    return [(topic, ros_type, bytes(store.serialize_cdr(ros_msg, ros_type)))]


def from_cdr(cdr: bytes, ros_type: str) -> Any:
    """The ROS message a CDR payload of ``ros_type`` holds.

    Raises:
        ValueError: the bytes are not a valid message of that type.
    """
    try:
        return typestore().deserialize_cdr(cdr, ros_type)
    except Exception as e:  # rosbags raises several kinds for garbage; all mean the same
        raise ValueError(f"not a valid {ros_type} ({type(e).__name__}: {e})"[:300]) from None
