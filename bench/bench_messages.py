"""Decode and encode cost per message, against msgpack's own unpack of the same bytes."""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import cast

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
from tests.messages import EXAMPLES

CONTROL_PERIOD_US = 5000.0  # the slave's default 200 Hz loop


def samples() -> list[Message]:
    """One realistic message of each type the control loop handles (the tests' examples,
    filled in as the slave sends them: efforts, a grasp force, every counter and board)."""
    e = EXAMPLES
    measured = cast(MeasuredJs, e[MeasuredJs])
    diagnostics = cast(Diagnostics, e[Diagnostics])
    return [
        e[ServoJv],
        e[StateCommand],
        e[OperatingState],
        dataclasses.replace(measured, velocity=(0.1, 0.0, 0.0, 0.0), effort=(0.01, 0.0, 1.5, 0.0)),
        dataclasses.replace(cast(JawMeasuredJs, e[JawMeasuredJs]), effort=(2.0,)),
        dataclasses.replace(cast(JawScissor, e[JawScissor]), grasp_force=2.0),
        e[SetpointJs],
        dataclasses.replace(
            diagnostics,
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
