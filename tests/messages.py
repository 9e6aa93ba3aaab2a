"""The one home of the tests' example messages: one valid message per payload type.

Tests take an example and change what they exercise (``dataclasses.replace``) or build one
with :func:`operating_state`, so that a field added to the contract is added here once.
"""

from __future__ import annotations

import dataclasses
from typing import Any, cast

from flexbridge.common.messages import (
    AuditEntry,
    BoardStatus,
    Diagnostics,
    Info,
    JawMeasuredJs,
    JawScissor,
    LinkPing,
    LinkPong,
    LinkQuality,
    MeasuredJs,
    Message,
    OperatingState,
    ServoJv,
    SetpointJs,
    SetScale,
    SetScaleReply,
    StateCommand,
    StateCommandReply,
    Teleop,
)
from flexbridge.common.states import JOINT_NAMES, Command, CrtkState, FsmState

EXAMPLES: dict[type[Message], Message] = {
    ServoJv: ServoJv(
        seq=7, stamp_mono=12.5, master="master1", velocity=(0.1, -0.2, 0.002, 0.0), deadman=True
    ),
    StateCommand: StateCommand(command=Command.ENABLE, sender="master1", stamp_epoch=1.0),
    StateCommandReply: StateCommandReply(
        command=Command.ENABLE,
        accepted=False,
        state=CrtkState.DISABLED,
        fsm_state=FsmState.IDLE,
        reason="input not at neutral",
    ),
    SetScale: SetScale(scale=0.5, sender="master1", stamp_epoch=1.0),
    SetScaleReply: SetScaleReply(accepted=False, scale=1.0, reason="scale 5 is outside [0.1, 1]"),
    Teleop: Teleop(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        seq=4,
        master="master1",
        operator_present=True,
        following=True,
        scale=0.5,
        scale_min=0.1,
        scale_max=1.0,
    ),
    OperatingState: OperatingState(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        seq=4,
        state=CrtkState.ENABLED,
        is_homed=True,
        is_busy=False,
        fsm_state=FsmState.TELEOP,
        fault=None,
        fault_detail="",
        owner="master1",
        masters=("master1", "master2"),
    ),
    MeasuredJs: MeasuredJs(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        name=JOINT_NAMES,
        position=(0.5, 1.0, 0.002, -0.3),
        velocity=(0.0,) * 4,
        effort=(),
    ),
    JawMeasuredJs: JawMeasuredJs(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        name=("jaw",),
        position=(0.66,),
        velocity=(0.1,),
        effort=(),
    ),
    JawScissor: JawScissor(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        delta_l=0.002,
        theta_total=0.66,
        theta_jaw=0.33,
        width=0.0145,
        grasp_force=None,
    ),
    SetpointJs: SetpointJs(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        name=JOINT_NAMES,
        velocity=(0.1, 0.0, 0.0, 0.0),
        limited=(False, True, False, False),
        seq=7,
        cmd_stamp_mono=12.5,
        master="master1",
    ),
    Diagnostics: Diagnostics(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        loop_rate_hz=200.0,
        loop_period_mean_ms=5.0,
        loop_period_max_ms=5.9,
        loop_overruns=0,
        counters={"rejected_malformed": 2, "watchdog_timeouts": 0},
        boards=(BoardStatus(address=0x10, status_flags=0, vin=12.1, errors=0),),
    ),
    AuditEntry: AuditEntry(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        seq=1,
        command=Command.RESET,
        sender="or1",
        identity="operator.or1",
        accepted=False,
        fsm_state=FsmState.IDLE,
        reason="nothing to reset: the slave is in IDLE",
    ),
    Info: Info(
        instrument="lap1",
        software={"flexbridge": "0.1.0"},
        config={
            "watchdog": {"command_timeout_ms": 100},
            "zenoh": {"listen": ["tcp/127.0.0.1:7447"]},
        },
        model={"gripper": {"a_mm": 6.5}},
    ),
    LinkPing: LinkPing(stamp_mono=3.0, seq=12, nonce=2**63 + 5),
    LinkPong: LinkPong(master="master1", seq=12, nonce=2**63 + 5, stamp_mono=12.5),
    LinkQuality: LinkQuality(
        stamp_mono=3.0,
        stamp_epoch=1765650000.25,
        seq=9,
        observer="slave",
        peer="master1",
        window_s=2.0,
        samples=40,
        rtt_p50_s=0.0012,
        rtt_p90_s=0.0018,
        jitter_s=0.0002,
        loss=0.0,
        speed_scale=1.0,
        reason="good",
    ),
}


IDLE = {
    "stamp_mono": 1.0,
    "stamp_epoch": 1.0,
    "seq": 1,
    "state": CrtkState.DISABLED,
    "fsm_state": FsmState.IDLE,
    "owner": None,
    "masters": (),
}
"""What turns the operating_state example (TELEOP) into a homed slave in IDLE at t = 1 s."""


def operating_state(**changes: Any) -> OperatingState:
    """An operating_state of a homed slave in IDLE at t = 1 s, with ``changes`` applied."""
    example = cast(OperatingState, EXAMPLES[OperatingState])
    return dataclasses.replace(example, **{**IDLE, **changes})


def link_quality(**changes: Any) -> LinkQuality:
    """The link_quality example with ``changes`` applied."""
    return dataclasses.replace(cast(LinkQuality, EXAMPLES[LinkQuality]), **changes)
