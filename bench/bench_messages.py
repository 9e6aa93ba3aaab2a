"""Decode and encode cost per message, against msgpack's own unpack of the same bytes."""

from __future__ import annotations

from functools import partial

import msgpack

from bench._timing import per_call_s, table
from flexbridge.common.messages import (
    BoardStatus,
    Diagnostics,
    JawMeasuredJs,
    JawScissor,
    MeasuredJs,
    Message,
    OperatingState,
    ServoJv,
    SetpointJs,
    StateCommand,
)
from flexbridge.common.states import JOINT_NAMES, Command, CrtkState, FsmState

CONTROL_PERIOD_US = 5000.0  # the slave's default 200 Hz loop


def samples() -> list[Message]:
    """One realistic message of each type the control loop handles."""
    return [
        ServoJv(
            seq=123456,
            stamp_mono=12345.25,
            master="master1",
            velocity=(0.3, -0.5, 0.002, 0.1),
            deadman=True,
        ),
        StateCommand(command=Command.ENABLE, sender="master1", stamp_epoch=1765650000.25),
        OperatingState(
            stamp_mono=12345.25,
            stamp_epoch=1765650000.25,
            seq=99,
            state=CrtkState.ENABLED,
            is_homed=True,
            is_busy=False,
            fsm_state=FsmState.TELEOP,
            fault=None,
            fault_detail="",
            owner="master1",
            masters=("master1",),
        ),
        MeasuredJs(
            stamp_mono=12345.25,
            stamp_epoch=1765650000.25,
            name=JOINT_NAMES,
            position=(0.5, 1.0, 0.002, -0.3),
            velocity=(0.1, 0.0, 0.0, 0.0),
            effort=(0.01, 0.0, 1.5, 0.0),
        ),
        JawMeasuredJs(
            stamp_mono=12345.25,
            stamp_epoch=1765650000.25,
            name=("jaw",),
            position=(0.66,),
            velocity=(0.1,),
            effort=(2.0,),
        ),
        JawScissor(
            stamp_mono=12345.25,
            stamp_epoch=1765650000.25,
            delta_l=0.002,
            theta_total=0.66,
            theta_jaw=0.33,
            width=0.0145,
            grasp_force=2.0,
        ),
        SetpointJs(
            stamp_mono=12345.25,
            stamp_epoch=1765650000.25,
            name=JOINT_NAMES,
            velocity=(0.3, 0.0, 0.0, 0.1),
            limited=(False, True, False, False),
            seq=123456,
            cmd_stamp_mono=12345.2,
            master="master1",
        ),
        Diagnostics(
            stamp_mono=12345.25,
            stamp_epoch=1765650000.25,
            loop_rate_hz=200.0,
            loop_period_mean_ms=5.0,
            loop_period_max_ms=5.4,
            loop_overruns=0,
            counters={f"counter_{i}": i for i in range(12)},
            boards=tuple(
                BoardStatus(address=0x10 + i, status_flags=0, vin=12.0, errors=0) for i in range(3)
            ),
        ),
    ]


def run() -> str:
    """Time every message type; return the table."""
    rows = []
    for msg in samples():
        data = msg.encode()
        cls = type(msg)
        raw = per_call_s(partial(msgpack.unpackb, data, raw=False))
        dec = per_call_s(partial(cls.decode, data))
        enc = per_call_s(msg.encode)
        rows.append(
            [
                cls.KEY,
                str(len(data)),
                f"{raw * 1e6:.2f}",
                f"{dec * 1e6:.2f}",
                f"{dec / raw:.1f}x",
                f"{enc * 1e6:.2f}",
                f"{100 * dec * 1e6 / CONTROL_PERIOD_US:.2f}%",
            ]
        )
    headers = [
        "message",
        "bytes",
        "msgpack unpack [us] (baseline)",
        "decode+validate [us]",
        "vs baseline",
        "encode [us]",
        "decode share of a 5 ms tick",
    ]
    return "### Message codec, per message\n\n" + table(headers, rows)
