"""The slave's state machine (paper Sec. IV-C) as a pure transition function.

States INIT, IDLE, TELEOP, FAULT. :func:`step` takes the current :class:`Machine` and one
event and returns the next machine and an :class:`Outcome`: whether a command was
accepted and why not, and whether the motors must be stopped now. It does no I/O; the
control loop carries out what it says.

The rules:

* INIT -> IDLE when every check passes; -> FAULT (with the check's cause) otherwise.
* IDLE -> TELEOP on ``enable`` from a live master that is streaming commands (one
  arrived within the command timeout) and whose input is at neutral; that master owns
  the instrument until ``disable`` or a fault.
* TELEOP -> IDLE on ``disable`` from the owner; commands from any other master are
  refused.
* In TELEOP, ``pause`` from the owner holds every joint still (CRTK PAUSED) until its
  ``resume``, which has the same conditions as ``enable`` (live, streaming, at neutral):
  a resume never starts with a velocity already commanded. Releasing the deadman is not a
  pause: the instrument stays ENABLED, holding still while the deadman is up.
* Any state -> FAULT on ``estop`` (from anyone) or a detected fault; every motor stops.
  A second fault keeps the first cause: it is the one that explains what happened.
* FAULT -> INIT on ``reset`` with the input at neutral, so the checks run again before
  IDLE. Never straight to TELEOP.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from flexbridge.common.states import Command, FaultCause, FsmState


@dataclass(frozen=True, slots=True)
class Machine:
    """The state machine's whole state."""

    state: FsmState = FsmState.INIT
    owner: str | None = None
    fault: FaultCause | None = None
    fault_detail: str = ""
    paused: bool = False
    """TELEOP held still by the owner's ``pause`` (CRTK PAUSED); False in every other state."""


@dataclass(frozen=True, slots=True)
class CommandEvent:
    """A state command from ``sender``.

    Attributes:
        command: enable, disable, pause, resume, reset or estop.
        sender: the requester's id.
        neutral: the sender's latest input is at neutral (every velocity zero).
        alive: the sender's liveliness token is present.
        streaming: a valid servo_jv from the sender arrived within the command timeout.
    """

    command: Command
    sender: str
    neutral: bool
    alive: bool
    streaming: bool = True


@dataclass(frozen=True, slots=True)
class InitDone:
    """INIT's checks finished; ``cause`` is None when all passed."""

    cause: FaultCause | None = None
    detail: str = ""


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A fault detected by the loop, the watchdog or the hardware."""

    cause: FaultCause
    detail: str = ""


Event = CommandEvent | InitDone | FaultEvent


@dataclass(frozen=True, slots=True)
class Outcome:
    """What an event did.

    Attributes:
        accepted: for a command, whether it was carried out (other events: True).
        reason: why a command was refused; empty when accepted.
        stop_motors: every motor must be stopped now (entering IDLE or FAULT).
        reinitialize: INIT's checks must run (entering INIT).
    """

    accepted: bool = True
    reason: str = ""
    stop_motors: bool = False
    reinitialize: bool = False


def _fault(m: Machine, cause: FaultCause, detail: str) -> tuple[Machine, Outcome]:
    if m.state is FsmState.FAULT:
        return m, Outcome(stop_motors=True)  # keep the first cause
    return Machine(FsmState.FAULT, None, cause, detail), Outcome(stop_motors=True)


def _refuse(m: Machine, reason: str) -> tuple[Machine, Outcome]:
    return m, Outcome(accepted=False, reason=reason)


def step(m: Machine, event: Event) -> tuple[Machine, Outcome]:
    """The next machine and what the event did."""
    if isinstance(event, FaultEvent):
        return _fault(m, event.cause, event.detail)
    if isinstance(event, InitDone):
        if m.state is not FsmState.INIT:
            return m, Outcome()  # a stale report from an earlier INIT: nothing changes
        if event.cause is not None:
            return _fault(m, event.cause, event.detail)
        return Machine(FsmState.IDLE), Outcome(stop_motors=True)
    return _command(m, event)


def _command(m: Machine, e: CommandEvent) -> tuple[Machine, Outcome]:  # noqa: PLR0911, PLR0912 - one return per rule
    if e.command is Command.ESTOP:
        return _fault(m, FaultCause.ESTOP, f"estop from {e.sender}")
    if m.state is FsmState.INIT:
        return _refuse(m, "initializing: wait for IDLE")
    if m.state is FsmState.FAULT:
        if e.command is not Command.RESET:
            return _refuse(m, f"in FAULT ({m.fault}): reset first")
        if not e.neutral:
            return _refuse(m, "input not at neutral: release the SpaceMouse, then reset")
        return Machine(FsmState.INIT), Outcome(stop_motors=True, reinitialize=True)
    if e.command is Command.RESET:
        return _refuse(m, f"nothing to reset: the slave is in {m.state}")
    if m.state is FsmState.IDLE:
        if e.command is Command.DISABLE:
            return m, Outcome()
        if e.command in (Command.PAUSE, Command.RESUME):
            return _refuse(m, f"{e.command}: not enabled (the slave is in IDLE): enable first")
        why = _not_ready(e)
        if why:
            return _refuse(m, f"{why}, then enable")
        return dataclasses.replace(m, state=FsmState.TELEOP, owner=e.sender), Outcome()
    # TELEOP
    if e.sender != m.owner:
        return _refuse(m, f"the instrument is owned by master {m.owner}")
    if e.command is Command.DISABLE:
        return Machine(FsmState.IDLE), Outcome(stop_motors=True)
    if e.command is Command.PAUSE:
        return dataclasses.replace(m, paused=True), Outcome()
    if e.command is Command.RESUME and m.paused:
        why = _not_ready(e)
        if why:
            return _refuse(m, f"{why}, then resume")
        return dataclasses.replace(m, paused=False), Outcome()
    return m, Outcome()  # enable while enabled, resume while not paused: nothing to do


def _not_ready(e: CommandEvent) -> str:
    """Why ``e.sender`` may not take the instrument into motion now; empty when it may."""
    if not e.streaming:
        return (
            f"no servo_jv from {e.sender} within the command timeout: stream commands "
            "(zeros at rest)"
        )
    if not e.alive:
        return f"master {e.sender} has no liveliness token"
    if not e.neutral:
        return "input not at neutral: release the SpaceMouse"
    return ""
