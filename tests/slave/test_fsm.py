"""Every transition of the slave's state machine, and every fault cause."""

from __future__ import annotations

import pytest

from flexbridge.common.states import Command, FaultCause, FsmState
from flexbridge.slave.fsm import CommandEvent, FaultEvent, InitDone, Machine, step

INIT = Machine(FsmState.INIT)
IDLE = Machine(FsmState.IDLE)
TELEOP = Machine(FsmState.TELEOP, owner="m1")
PAUSED = Machine(FsmState.TELEOP, owner="m1", paused=True)
FAULT = Machine(FsmState.FAULT, fault=FaultCause.COMMAND_TIMEOUT, fault_detail="no servo_jv")


def cmd(
    command: Command,
    sender: str = "m1",
    *,
    neutral: bool = True,
    alive: bool = True,
    streaming: bool = True,
) -> CommandEvent:
    return CommandEvent(command, sender, neutral, alive, streaming)


E, D, R, X = Command.ENABLE, Command.DISABLE, Command.RESET, Command.ESTOP
P, U = Command.PAUSE, Command.RESUME

# (start, event, state after, accepted, owner after, refusal contains, stop motors, reinit)
TABLE = [
    (INIT, InitDone(), FsmState.IDLE, True, None, "", True, False),
    (INIT, InitDone(FaultCause.BOARD_MISSING, "0x11"), FsmState.FAULT, True, None, "", True, False),
    (INIT, cmd(E), FsmState.INIT, False, None, "initializing", False, False),
    (INIT, cmd(D), FsmState.INIT, False, None, "initializing", False, False),
    (INIT, cmd(R), FsmState.INIT, False, None, "initializing", False, False),
    (INIT, cmd(X), FsmState.FAULT, True, None, "", True, False),
    (INIT, cmd(P), FsmState.INIT, False, None, "initializing", False, False),
    (INIT, cmd(U), FsmState.INIT, False, None, "initializing", False, False),
    (IDLE, cmd(P), FsmState.IDLE, False, None, "enable first", False, False),
    (IDLE, cmd(U), FsmState.IDLE, False, None, "enable first", False, False),
    (IDLE, cmd(E, streaming=False), FsmState.IDLE, False, None, "stream commands", False, False),
    (TELEOP, cmd(P), FsmState.TELEOP, True, "m1", "", False, False),
    (TELEOP, cmd(P, "m2"), FsmState.TELEOP, False, "m1", "owned by master m1", False, False),
    (TELEOP, cmd(U), FsmState.TELEOP, True, "m1", "", False, False),
    (PAUSED, cmd(U), FsmState.TELEOP, True, "m1", "", False, False),
    (PAUSED, cmd(U, neutral=False), FsmState.TELEOP, False, "m1", "then resume", False, False),
    (PAUSED, cmd(U, "m2"), FsmState.TELEOP, False, "m1", "owned by master m1", False, False),
    (PAUSED, cmd(D), FsmState.IDLE, True, None, "", True, False),
    (PAUSED, cmd(X), FsmState.FAULT, True, None, "", True, False),
    (FAULT, cmd(P), FsmState.FAULT, False, None, "reset first", False, False),
    (FAULT, cmd(U), FsmState.FAULT, False, None, "reset first", False, False),
    (IDLE, cmd(E), FsmState.TELEOP, True, "m1", "", False, False),
    (IDLE, cmd(E, neutral=False), FsmState.IDLE, False, None, "not at neutral", False, False),
    (IDLE, cmd(E, alive=False), FsmState.IDLE, False, None, "no liveliness token", False, False),
    (IDLE, cmd(D), FsmState.IDLE, True, None, "", False, False),
    (IDLE, cmd(R), FsmState.IDLE, False, None, "nothing to reset", False, False),
    (IDLE, cmd(X), FsmState.FAULT, True, None, "", True, False),
    (IDLE, InitDone(), FsmState.IDLE, True, None, "", False, False),
    (TELEOP, cmd(D), FsmState.IDLE, True, None, "", True, False),
    (TELEOP, cmd(D, "m2"), FsmState.TELEOP, False, "m1", "owned by master m1", False, False),
    (TELEOP, cmd(E), FsmState.TELEOP, True, "m1", "", False, False),
    (TELEOP, cmd(E, "m2"), FsmState.TELEOP, False, "m1", "owned by master m1", False, False),
    (TELEOP, cmd(R), FsmState.TELEOP, False, "m1", "nothing to reset", False, False),
    (TELEOP, cmd(X, "monitor7"), FsmState.FAULT, True, None, "", True, False),
    (FAULT, cmd(R), FsmState.INIT, True, None, "", True, True),
    (FAULT, cmd(R, neutral=False), FsmState.FAULT, False, None, "not at neutral", False, False),
    (FAULT, cmd(E), FsmState.FAULT, False, None, "reset first", False, False),
    (FAULT, cmd(D), FsmState.FAULT, False, None, "reset first", False, False),
    (FAULT, cmd(X), FsmState.FAULT, True, None, "", True, False),
    (FAULT, InitDone(), FsmState.FAULT, True, None, "", False, False),
]


@pytest.mark.parametrize(
    ("start", "event", "state", "accepted", "owner", "refusal", "stop", "reinit"),
    TABLE,
    ids=[
        f"{t[0].state}-{getattr(t[1], 'command', type(t[1]).__name__)}-{i}"
        for i, t in enumerate(TABLE)
    ],
)
def test_transition(
    start: Machine,
    event: CommandEvent | InitDone,
    state: FsmState,
    accepted: bool,
    owner: str | None,
    refusal: str,
    stop: bool,
    reinit: bool,
) -> None:
    after, outcome = step(start, event)
    assert after.state is state
    assert outcome.accepted is accepted
    assert after.owner == owner
    assert refusal in outcome.reason and (outcome.reason == "") == accepted
    assert outcome.stop_motors is stop
    assert outcome.reinitialize is reinit
    assert (after.fault is None) == (after.state is not FsmState.FAULT)
    assert not after.paused or after.state is FsmState.TELEOP


def test_pause_holds_until_resume_and_resume_needs_neutral_input() -> None:
    paused, outcome = step(TELEOP, cmd(P))
    assert paused.paused and outcome.accepted
    still, outcome = step(paused, cmd(U, neutral=False))
    assert still.paused and not outcome.accepted
    resumed, outcome = step(paused, cmd(U))
    assert not resumed.paused and outcome.accepted
    # a disable or a fault forgets the pause: the next enable starts unpaused
    assert not step(paused, cmd(D))[0].paused
    assert not step(paused, FaultEvent(FaultCause.ESTOP))[0].paused


def test_every_state_and_command_is_in_the_table() -> None:
    covered = {(t[0].state, t[1].command) for t in TABLE if isinstance(t[1], CommandEvent)}
    assert covered == {(s, c) for s in FsmState for c in Command}


@pytest.mark.parametrize("cause", list(FaultCause))
@pytest.mark.parametrize("start", [INIT, IDLE, TELEOP])
def test_every_fault_cause_ends_in_fault_with_the_motors_stopped(
    start: Machine, cause: FaultCause
) -> None:
    after, outcome = step(start, FaultEvent(cause, "detail"))
    assert after == Machine(FsmState.FAULT, None, cause, "detail")
    assert outcome.stop_motors


@pytest.mark.parametrize("cause", list(FaultCause))
def test_a_second_fault_keeps_the_first_cause(cause: FaultCause) -> None:
    after, outcome = step(FAULT, FaultEvent(cause, "later"))
    assert after == FAULT
    assert outcome.stop_motors


def test_estop_is_a_fault_named_estop() -> None:
    after, _ = step(TELEOP, cmd(X, "monitor7"))
    assert after.fault is FaultCause.ESTOP and "monitor7" in after.fault_detail


def test_fault_is_left_only_through_init() -> None:
    m, _ = step(TELEOP, FaultEvent(FaultCause.MASTER_LOST))
    m, out = step(m, cmd(R))
    assert m.state is FsmState.INIT and out.reinitialize
    m, _ = step(m, cmd(E))
    assert m.state is FsmState.INIT  # no shortcut to TELEOP
    m, _ = step(m, InitDone(FaultCause.LOW_VIN, "VIN 7.0 V"))
    assert m.state is FsmState.FAULT and m.fault is FaultCause.LOW_VIN  # the cause is still there
    m, _ = step(m, cmd(R))
    m, _ = step(m, InitDone())
    assert m == IDLE
