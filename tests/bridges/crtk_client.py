"""A CRTK-style ROS 2 client without ROS: the CDR a ROS node would publish, on the keys
zenoh-bridge-ros2dds routes it to.

The messages are built by rosbags from its own ROS 2 Humble types, with crtk_msgs'
``StringStamped`` and ``OperatingState`` registered from their .msg text, independent of
flexbridge's own conversions. The calls follow crtk_python_client's: ``enable(timeout)``
publishes ``enable`` and waits for an operating_state whose state is ENABLED.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

STRING_STAMPED = "crtk_msgs/msg/StringStamped"
OPERATING_STATE = "crtk_msgs/msg/OperatingState"
JOINT_STATE = "sensor_msgs/msg/JointState"
NAMES = ["q1_bend", "q2_head", "q3_slider", "q4_rod"]


def store() -> Any:
    s = get_typestore(Stores.ROS2_HUMBLE)
    s.register(get_types_from_msg("std_msgs/Header header\nstring string\n", STRING_STAMPED))
    s.register(
        get_types_from_msg(
            "std_msgs/Header header\nstring state\nbool is_homed\nbool is_busy\n", OPERATING_STATE
        )
    )
    return s


STORE = store()
T = STORE.types


def header(stamp: float | None) -> Any:
    """A header stamped ``stamp`` (seconds since the epoch); None: unstamped, as crtk's."""
    sec = 0 if stamp is None else int(stamp)
    nanosec = 0 if stamp is None else int((stamp - sec) * 1e9)
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""
    )


def joint_state_cdr(
    velocity: list[float], names: list[str] | None = None, stamp: float | None = -1.0
) -> bytes:
    """A servo_jv JointState (stamp -1: now)."""
    js = T[JOINT_STATE](
        header=header(time.time() if stamp == -1.0 else stamp),
        name=NAMES if names is None else names,
        position=np.array([], dtype=np.float64),
        velocity=np.array(velocity, dtype=np.float64),
        effort=np.array([], dtype=np.float64),
    )
    return bytes(STORE.serialize_cdr(js, JOINT_STATE))


def command_cdr(text: str, stamp: float | None = None) -> bytes:
    """A state_command StringStamped (unstamped by default, as crtk_python_client sends)."""
    msg = T[STRING_STAMPED](header=header(stamp), string=text)
    return bytes(STORE.serialize_cdr(msg, STRING_STAMPED))


def float64_cdr(value: float) -> bytes:
    return bytes(STORE.serialize_cdr(T["std_msgs/msg/Float64"](data=value), "std_msgs/msg/Float64"))


def bool_cdr(value: bool) -> bytes:
    return bytes(STORE.serialize_cdr(T["std_msgs/msg/Bool"](data=value), "std_msgs/msg/Bool"))


class CrtkClient:
    """``<ns>`` = ``ros2/flexbridge/<id>``: what a CRTK client under that namespace does."""

    def __init__(self, session: Any, ns: str = "ros2/flexbridge/lap1") -> None:
        self.session = session
        self.ns = ns
        self.state: Any = None
        self.states: list[tuple[float, Any]] = []
        self.teleop: dict[str, list[Any]] = {}
        self.event = threading.Event()
        self._subs = [
            session.declare_subscriber(f"{ns}/operating_state", self._on_state),
            session.declare_subscriber(f"{ns}/teleop/*", self._on_teleop),
        ]
        self._pubs = {
            name: session.declare_publisher(f"{ns}/{name}")
            for name in (
                "servo_jv",
                "state_command",
                "teleop/set_scale",
                "console/operator_present",
            )
        }

    def _on_state(self, sample: Any) -> None:
        self.state = STORE.deserialize_cdr(bytes(sample.payload.to_bytes()), OPERATING_STATE)
        self.states.append((time.monotonic(), self.state))
        self.event.set()

    def _on_teleop(self, sample: Any) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[1]
        ty = "std_msgs/msg/Float64" if name == "scale" else "std_msgs/msg/Bool"
        value = STORE.deserialize_cdr(bytes(sample.payload.to_bytes()), ty).data
        self.teleop.setdefault(name, []).append(value)

    def put(self, name: str, cdr: bytes) -> None:
        self._pubs[name].put(cdr)

    def wait_for_operating_state(self, expected: str, timeout: float) -> bool:
        """crtk_python_client's wait: each new operating_state until one says ``expected``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.event.wait(max(0.0, deadline - time.monotonic())):
                self.event.clear()
                if self.state is not None and self.state.state == expected:
                    return True
        return False

    def state_command(self, text: str, stamp: float | None = None) -> None:
        self.event.clear()
        self.put("state_command", command_cdr(text, stamp))

    def enable(self, timeout: float) -> bool:
        self.state_command("enable")
        return self.wait_for_operating_state("ENABLED", timeout)

    def disable(self, timeout: float) -> bool:
        self.state_command("disable")
        return self.wait_for_operating_state("DISABLED", timeout)

    def servo_jv(self, velocity: list[float], **kwargs: Any) -> None:
        self.put("servo_jv", joint_state_cdr(velocity, **kwargs))
