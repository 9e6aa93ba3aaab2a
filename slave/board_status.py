"""A Motoron board's status flags, in one table, and what the slave does about each.

:data:`FLAG_FAULTS` and :data:`LATCHED_ERRORS` are the one table of the flags that mean
the board stopped by itself or saw garbage; :func:`fault_from_status` names the fault a
status word and VIN report, most specific first, and :func:`board_timeout_action` judges
the one flag the slave itself can cause: the board's own command timeout, latched because
the slave did not feed it (a FAULT ``board_timeout`` in TELEOP; cleared and counted in
IDLE, where every speed is zero already). Pure functions.
"""

from __future__ import annotations

from typing import Literal

from flexbridge.common.states import FaultCause, FsmState
from flexbridge.slave.motoron import protocol as p
from flexbridge.slave.verdict import Verdict

_S = p.Status

FLAG_FAULTS: tuple[tuple[int, FaultCause, str], ...] = (
    (int(_S.RESET), FaultCause.BOARD_RESET, "the board reset (its reset flag is set)"),
    (
        int(_S.MOTOR_FAULTING | _S.MOTOR_FAULT_LATCHED),
        FaultCause.MOTOR_FAULT,
        "a motor driver reports a fault",
    ),
    (int(_S.NO_POWER | _S.NO_POWER_LATCHED), FaultCause.NO_POWER, "no motor power"),
)
"""(flags, cause, text): the board's own conditions, most specific first (VIN comes next)."""
LATCHED_ERRORS = int(
    _S.PROTOCOL_ERROR
    | _S.CRC_ERROR
    | _S.COMMAND_TIMEOUT_LATCHED
    | _S.MOTOR_FAULT_LATCHED
    | _S.NO_POWER_LATCHED
)
"""Latched bits: the board stopped by itself or saw garbage (``latched_error`` when no
more specific cause above applies)."""
_NOT_TIMEOUT = (LATCHED_ERRORS | sum(bits for bits, _, _ in FLAG_FAULTS)) & ~int(
    _S.COMMAND_TIMEOUT_LATCHED
)
"""Every error flag but the command timeout's own."""


def fault_from_status(
    flags: int, vin: float | None, min_vin_v: float
) -> tuple[FaultCause, str] | None:
    """The fault a board's status word and VIN report, most specific first, or None."""
    for bits, cause, text in FLAG_FAULTS:
        if flags & bits:
            return cause, text
    if vin is not None and vin < min_vin_v:
        return FaultCause.LOW_VIN, f"VIN {vin:.1f} V is under the minimum {min_vin_v:g} V"
    if flags & LATCHED_ERRORS:
        names = [f.name or "" for f in p.Status if f & LATCHED_ERRORS and flags & f]
        return FaultCause.LATCHED_ERROR, "latched " + ", ".join(n.lower() for n in names)
    return None


def only_timed_out(flags: int) -> bool:
    """The board's only error is its own command timeout."""
    return bool(flags & p.Status.COMMAND_TIMEOUT_LATCHED) and not flags & _NOT_TIMEOUT


def board_timeout_action(
    state: FsmState,
    flags: int,
    address: int,
    *,
    unfed_s: float,
    board_timeout_s: float,
    last_stall: tuple[float, float] | None,
    simulated: bool,
) -> Verdict | Literal["clear"] | None:
    """What to do about a board that reports ``flags``: None, ``"clear"`` or a FAULT.

    Only a latched command timeout with no other error is judged here (every other flag
    is :func:`fault_from_status`'s). ``unfed_s`` is the longest
    gap the slave left between two frames to that board recently; ``last_stall`` is
    ``(seconds ago, seconds late)`` of the slave's worst recent late tick.
    """
    if not only_timed_out(flags):
        return None
    if state is FsmState.IDLE:
        return "clear"
    if unfed_s >= board_timeout_s * 0.9:
        why = f"the slave sent it nothing for {unfed_s * 1000:.0f} ms: the slave stalled"
        if last_stall is not None:
            why += f" (a cycle ran {last_stall[1] * 1000:.0f} ms late {last_stall[0]:.1f} s ago)"
    else:
        why = (
            f"the slave fed it every {unfed_s * 1000:.0f} ms at most: its frames did not "
            "arrive (bus or wiring)"
        )
    if simulated:
        why += (
            "; simulated bench: its boards and plant run inside the slave's process, so a "
            "starved process starves them too"
        )
    return Verdict(
        FaultCause.BOARD_TIMEOUT,
        f"board 0x{address:02X} stopped its motors by its own "
        f"{board_timeout_s * 1000:.0f} ms command timeout; {why}",
    )
