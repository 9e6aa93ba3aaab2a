"""The inbound's own rules, as pure functions: stamps, joint names, presence, silence."""

from __future__ import annotations

import math

import pytest

from flexbridge.bridges.ros2inbound import (
    InboundSettings,
    RosFeed,
    RosMaster,
    joint_velocities,
    plain_remote,
    stamp_problem,
)
from flexbridge.bridges.ros2types import (
    INBOUND_TOPICS,
    ROS_TOPICS,
    from_cdr,
    ros_forms,
    ros_topics,
    typestore,
)
from flexbridge.common.keys import Keys
from flexbridge.common.messages import Teleop
from flexbridge.common.states import FsmState
from flexbridge.master.config import MasterConfig
from tests.bridges.crtk_client import STORE, T, header

NAMES = ["q1_bend", "q2_head", "q3_slider", "q4_rod"]


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def joint_state(names: list[str], velocity: list[float]) -> object:
    return T["sensor_msgs/msg/JointState"](
        header=header(None), name=names, position=[], velocity=velocity, effort=[]
    )


def test_a_stamp_too_old_or_too_far_ahead_is_refused_and_zero_is_left_to_the_window() -> None:
    assert stamp_problem(0.0, 1000.0, 1.0) == ""
    assert stamp_problem(999.5, 1000.0, 1.0) == ""
    assert "replayed" in stamp_problem(970.0, 1000.0, 1.0)
    assert "clock" in stamp_problem(1005.0, 1000.0, 1.0)


@pytest.mark.parametrize(
    ("names", "velocity", "counter"),
    [
        (["a", "b", "c", "d"], [0.0, 0.0, 0.0, 0.1], "servo_jv_names"),
        (NAMES[::-1], [0.0, 0.0, 0.0, 0.1], "servo_jv_names"),
        (NAMES[:3], [0.0, 0.0, 0.1], "servo_jv_names"),
        (NAMES, [0.0, 0.0, 0.1], "servo_jv_names"),
        ([], [0.0, 0.0, 0.0, 0.1], "servo_jv_names"),
        (NAMES, [0.0, 0.0, 0.0, math.nan], "servo_jv_values"),
        (NAMES, [0.0, 0.0, 0.0, math.inf], "servo_jv_values"),
        (NAMES, [0.0, 0.0, 0.0, 1e6], "servo_jv_values"),
    ],
)
def test_a_joint_state_for_other_joints_or_with_bad_values_is_refused(
    names: list[str], velocity: list[float], counter: str
) -> None:
    found, name, why = joint_velocities(joint_state(names, velocity))
    assert found is None and name == counter and why


def test_the_instruments_joints_in_order_are_taken() -> None:
    found, name, why = joint_velocities(joint_state(NAMES, [0.1, -0.2, 0.001, 0.3]))
    assert found == (0.1, -0.2, 0.001, 0.3) and name == why == ""


def test_motion_needs_the_operator_when_required() -> None:
    clock = Clock()
    feed = RosFeed(require_operator=True, clock=clock)
    feed.offer((0.0, 0.0, 0.0, 0.5))
    assert feed.action(clock.t, 0.06) == ((0.0, 0.0, 0.0, 0.0), False)
    feed.operator = True
    assert feed.action(clock.t, 0.06) == ((0.0, 0.0, 0.0, 0.5), True)
    clock.t += 0.1  # stale: zeros, released
    assert feed.action(clock.t, 0.06) == ((0.0, 0.0, 0.0, 0.0), False)


def test_silence_counts_only_while_owning_teleop_from_the_last_command() -> None:
    clock = Clock()
    settings = InboundSettings(hold_s=0.5)
    master = RosMaster(MasterConfig(), RosFeed(False, clock), settings, clock=clock)
    master.id = "ros1"
    assert not master.silent(clock.t)  # IDLE: streaming zeros is what enable needs
    master.slave.state, master.slave.owner = FsmState.TELEOP, "ros1"
    assert not master.silent(clock.t)  # TELEOP began now
    clock.t += 0.4
    master.feed.offer((0.0, 0.0, 0.0, 0.1))
    clock.t += 0.4
    assert not master.silent(clock.t)  # 0.4 s since the last command
    clock.t += 0.2
    assert master.silent(clock.t)
    master.slave.owner = "m1"  # another owner: nothing of ours to fault
    assert not master.silent(clock.t)


def test_only_loopback_or_tls_carries_commands_without_insecure() -> None:
    assert plain_remote(["tcp/127.0.0.1:7448", "tls/10.0.0.2:7447", "tcp/[::1]:7448"]) == []
    assert plain_remote(["tcp/10.0.0.5:7448"]) == ["tcp/10.0.0.5:7448"]


def test_teleop_goes_to_ros_as_three_topics() -> None:
    msg = Teleop(
        stamp_mono=1.0,
        stamp_epoch=2.0,
        seq=1,
        master="ros1",
        operator_present=True,
        following=False,
        scale=0.5,
        scale_min=0.1,
        scale_max=1.0,
    )
    forms = {name: (ty, from_cdr(cdr, ty).data) for name, ty, cdr in ros_forms(msg, "teleop")}
    assert forms == {
        "teleop/following": ("std_msgs/msg/Bool", False),
        "teleop/scale": ("std_msgs/msg/Float64", 0.5),
        "teleop/operator_present": ("std_msgs/msg/Bool", True),
    }


def test_the_inbound_and_outbound_topics_are_apart_and_typed() -> None:
    keys = Keys()
    out = ros_topics(keys)
    into = ros_topics(keys, table=INBOUND_TOPICS)
    assert set(out).isdisjoint(into)
    assert into["servo_jv"].key == "ros2/flexbridge/lap1/servo_jv"
    assert into["state_command"].ros_type == "crtk_msgs/msg/StringStamped"
    assert set(ROS_TOPICS) >= {"teleop/following", "teleop/scale", "teleop/operator_present"}
    # flexbridge's StringStamped is crtk_msgs' own: the test client's bytes decode
    cdr = bytes(
        STORE.serialize_cdr(
            T["crtk_msgs/msg/StringStamped"](header=header(5.0), string="enable"),
            "crtk_msgs/msg/StringStamped",
        )
    )
    decoded = typestore().deserialize_cdr(cdr, "crtk_msgs/msg/StringStamped")
    assert (decoded.string, decoded.header.stamp.sec) == ("enable", 5)


def test_garbage_is_a_value_error_not_a_crash() -> None:
    with pytest.raises(ValueError, match="not a valid"):
        from_cdr(b"\x00\x01\x00\x00garbage", "sensor_msgs/msg/JointState")
