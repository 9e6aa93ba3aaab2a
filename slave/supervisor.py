"""The supervisor: the state machine carried out, and every fault named in one place.

It applies the pure state machine (:mod:`.fsm`) and stops the motors first when an
outcome asks for it; everything else an outcome means for the other parts (the owner told
to the inbox, the drive's new state, a state request's audit record and reply, the info
reply encoded again) it returns as :data:`Effect` values, in order, for the node to carry
out (:meth:`Supervisor.take_effects`). It runs INIT's checks, answers state requests,
and turns every judgment into a FAULT with its true cause: the safety judgments'
verdicts (command silence, the owner's token, stalls, a board's own timeout), what
sensing found, and any exception, in :meth:`Supervisor.faults_named`, the one place an
exception becomes a named FAULT.
"""

from __future__ import annotations

import contextlib
import logging
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from flexbridge.common.counters import Counter
from flexbridge.common.messages import StateCommandReply
from flexbridge.common.states import Command, FaultCause, FsmState, crtk_view
from flexbridge.common.systemd import Notifier
from flexbridge.slave import board_status, fsm, silence, stall
from flexbridge.slave.counters import Counters
from flexbridge.slave.encoders import EncoderError
from flexbridge.slave.inbox import Arrival, Inbox, OwnerLost, StateRequest, TwinSeen
from flexbridge.slave.motoron.errors import BoardCheckError, MotorBusError
from flexbridge.slave.motors import MotorBank, is_nack
from flexbridge.slave.sensing import Finding, Implausible, Sensing
from flexbridge.slave.verdict import Verdict

log = logging.getLogger("flexbridge.slave")

SILENCE_MEMORY_S = 10.0
"""How long after a command_timeout the slave waits for the master, to say who was silent."""


@dataclass(frozen=True, slots=True)
class Transition:
    """The machine changed: the owner, the drive and the reports follow.

    ``stopped``: the motors were stopped for it (the control law's state is gone).
    """

    before: fsm.Machine
    after: fsm.Machine
    stopped: bool


@dataclass(frozen=True, slots=True)
class AuditRecord:
    """One state command and what became of it (diagnostics/audit)."""

    stamp_mono: float
    command: Command
    sender: str
    identity: str | None
    accepted: bool
    fsm_state: FsmState
    reason: str


@dataclass(frozen=True, slots=True)
class Answer:
    """A state request's reply, sent once its audit record is out."""

    request: StateRequest
    outcome: fsm.Outcome
    machine: fsm.Machine

    def send(self) -> None:
        """Reply to the request."""
        m, o = self.machine, self.outcome
        crtk, _ = crtk_view(m.state, paused=m.paused)
        self.request.answer(
            StateCommandReply(
                command=self.request.command.command,
                accepted=o.accepted,
                state=crtk,
                fsm_state=m.state,
                reason=o.reason,
            )
        )


@dataclass(frozen=True, slots=True)
class InfoChanged:
    """INIT ran: the info reply must be encoded again (the boards' firmware, the limits)."""


Effect = Transition | AuditRecord | Answer | InfoChanged
"""What a decision of the supervisor asks of the other parts, in the order it was taken."""


@dataclass(frozen=True, slots=True)
class Limits:
    """The supervisor's bounds, from the configuration."""

    command_timeout_s: float
    board_timeout_s: float
    period_s: float
    simulated: bool
    instrument: str


class Supervisor:
    """The slave's state machine and its judgments; its effects are returned, not applied."""

    def __init__(
        self,
        limits: Limits,
        *,
        bank: MotorBank,
        sensing: Sensing,
        heard: Inbox,
        counters: Counters,
        notifier: Notifier,
        clock: Callable[[], float],
    ) -> None:
        """A supervisor in INIT.

        ``bank``: stopped first on a FAULT, configured and read by INIT and the board's
        judgment; ``sensing``: primed by INIT; ``heard``: only asked who is alive and
        what each master last sent.
        """
        self.limits, self.bank, self.sensing = limits, bank, sensing
        self.heard, self.counters, self.notifier, self.clock = heard, counters, notifier, clock
        self.machine = fsm.Machine()
        self.homed = False
        self.transitions = 0
        """How many times the machine changed: the reports publish each change."""
        self._effects: list[Effect] = []
        self._silence: tuple[Arrival, float] | None = None
        """The owner's last command before a command_timeout, and when the fault was."""

    def take_effects(self) -> list[Effect]:
        """The effects of the decisions since the last call, in order."""
        effects = self._effects
        if effects:
            self._effects = []
        return effects

    # --- the state machine, carried out ---

    def apply(self, event: fsm.Event) -> fsm.Outcome:
        """Step the state machine; stop the motors first when the outcome asks for it."""
        before = self.machine
        self.machine, outcome = fsm.step(before, event)
        if outcome.stop_motors:
            self._stop_motors()
        m = self.machine
        if m.state is FsmState.FAULT and before.state is not FsmState.FAULT:
            self.counters.add(Counter.FAULTS)
            log.error("FAULT: %s (%s)", m.fault, m.fault_detail)
            self.notifier.status(f"FAULT {m.fault}: {m.fault_detail[:120]}")
        if m != before or outcome.stop_motors:
            self._effects.append(Transition(before, m, outcome.stop_motors))
        if m != before:
            self.transitions += 1
            log.info("state %s -> %s", before.state, m.state)
            if m.state is not FsmState.FAULT:
                owner = f", owner {m.owner}" if m.owner else ""
                self.notifier.status(f"{m.state}{owner}")
        return outcome

    def fault(self, cause: FaultCause, detail: str) -> None:
        """Enter FAULT with ``cause`` (a no-op if already there)."""
        self.apply(fsm.FaultEvent(cause, detail))

    def verdict(self, verdict: Verdict) -> None:
        """Enter FAULT for a judgment, raising its counter."""
        if verdict.counter is not None:
            self.counters.add(verdict.counter)
        self.fault(verdict.cause, verdict.detail)

    @contextlib.contextmanager
    def faults_named(self, where: str) -> Iterator[None]:
        """Any exception inside becomes a FAULT with its named cause (:meth:`named`)."""
        try:
            yield
        except Exception as e:
            self.fault(*self.named(e, where))

    def named(self, e: Exception, where: str, *, init: bool = False) -> tuple[FaultCause, str]:
        """The one place an exception becomes a fault cause: I2C, a board, encoders, the rest.

        ``init``: raised by INIT's checks, where a board that does not acknowledge is
        missing and anything else fails INIT. Counts ``i2c_errors`` for a failed transfer
        and logs what a FAULT line alone would not tell (the traceback of an internal error).
        """
        if isinstance(e, MotorBusError):
            self.counters.add(Counter.I2C_ERRORS)
            cause = FaultCause.BOARD_MISSING if init and is_nack(e) else FaultCause.I2C_ERROR
            return cause, str(e)
        if init:
            if isinstance(e, BoardCheckError):
                return e.cause, str(e)
            return FaultCause.INIT_FAILED, f"{type(e).__name__}: {e}"  # an encoder, a bench link
        if isinstance(e, EncoderError):
            log.error("%s", e)
            return FaultCause.INTERNAL_ERROR, str(e)
        log.error("internal error in %s:\n%s", where, traceback.format_exc())
        return FaultCause.INTERNAL_ERROR, f"{where}: {type(e).__name__}: {e}"

    def _stop_motors(self) -> None:
        if self.machine.state is FsmState.FAULT:
            failed = self.bank.stop()
            if failed:
                self.counters.add(Counter.I2C_ERRORS, len(failed))
            return
        try:
            self.bank.command({}, self.clock(), force=True)
        except MotorBusError as e:
            self.bank.stop()
            self.fault(*self.named(e, "stopping the motors"))

    def initialize(self) -> None:
        """INIT's checks; ends in IDLE or FAULT."""
        cause: FaultCause | None = None
        detail = ""
        try:
            self.bank.configure()
            self.sensing.prime()
        except Exception as e:
            cause, detail = self.named(e, "INIT", init=True)
        self.sensing.at_rest()
        if cause is None:
            self.homed = True
            for address, board in self.bank.boards.items():
                log.debug(
                    "INIT: board 0x%02X firmware %s, VIN %s V, flags 0x%04X",
                    address,
                    board.firmware,
                    board.vin,
                    board.flags,
                )
            log.debug("INIT: encoder counts %s", self.sensing.counts)
        self.apply(fsm.InitDone(cause, detail))
        self._effects.append(InfoChanged())

    # --- state requests and events ---

    def on_event(self, event: StateRequest | OwnerLost | TwinSeen) -> None:
        """Handle one event the inbox queued: a state request, a twin slave, the owner's loss."""
        if isinstance(event, StateRequest):
            self._handle(event)
        elif isinstance(event, TwinSeen):
            instrument = self.limits.instrument
            log.error("another slave declared itself for %s: %s", instrument, event.token)
            self.fault(
                FaultCause.TWIN_SLAVE,
                f"another slave declared itself for instrument {self.limits.instrument} "
                f"({event.token}): two slaves must never answer one master",
            )
        elif self._teleop_of(event.master):
            self.verdict(
                Verdict(
                    FaultCause.MASTER_LOST,
                    f"master {event.master}'s liveliness token is gone",
                    Counter.MASTER_LOST,
                )
            )

    def _teleop_of(self, master: str) -> bool:
        return self.machine.state is FsmState.TELEOP and master == self.machine.owner

    def _handle(self, request: StateRequest) -> None:
        cmd = request.command
        now = self.clock()
        timeout_s = self.limits.command_timeout_s
        alive = self.heard.is_alive(cmd.sender)
        if cmd.command in (Command.ENABLE, Command.RESUME):
            latest = self.heard.latest(cmd.sender)
            streaming = latest is not None and now - latest.t <= timeout_s
            neutral = latest is not None and latest.command.is_neutral
        else:
            streaming = True
            neutral = self.heard.inputs_neutral(now, timeout_s)
        outcome = self.apply(fsm.CommandEvent(cmd.command, cmd.sender, neutral, alive, streaming))
        self.counters.add(
            Counter.STATE_COMMANDS_ACCEPTED if outcome.accepted else Counter.STATE_COMMANDS_REFUSED
        )
        if outcome.reinitialize:
            self.initialize()
        who = cmd.sender + (f" (certificate {request.identity})" if request.identity else "")
        said = "accepted" if outcome.accepted else f"refused: {outcome.reason}"
        (log.info if outcome.accepted else log.warning)(
            "audit: %s from %s %s; now %s", cmd.command, who, said, self.machine.state
        )
        self._effects.append(
            AuditRecord(
                stamp_mono=self.clock(),
                command=cmd.command,
                sender=cmd.sender,
                identity=request.identity,
                accepted=outcome.accepted,
                fsm_state=self.machine.state,
                reason=outcome.reason,
            )
        )
        self._effects.append(Answer(request, outcome, self.machine))

    # --- judgments ---

    def judge(self, found: Finding | None, last_stall: tuple[float, float] | None) -> None:
        """Act on what sensing found: an encoder jump, or motion that its board may explain."""
        if isinstance(found, Implausible):
            self.bank.read_status(found.board)
            if self.judge_board(found.board, self.clock(), last_stall):
                return  # the board explains it: it stopped or failed
            self.verdict(found.verdict)
        elif found is not None:
            self.verdict(found)

    def judge_board(self, address: int, now: float, last_stall: tuple[float, float] | None) -> bool:
        """Act on a board's last status read; True when it showed something to act on.

        ``last_stall``: (seconds ago, seconds late) of the loop's worst recent late tick.
        """
        board = self.bank.boards[address]
        unfed = board.unfed_s(now)
        action = board_status.board_timeout_action(
            self.machine.state,
            board.flags,
            address,
            unfed_s=unfed,
            board_timeout_s=self.limits.board_timeout_s,
            last_stall=last_stall,
            simulated=self.limits.simulated,
        )
        if action == "clear":
            self.bank.rearm(address)
            self.sensing.at_rest(address)  # it stopped: the prediction starts again from rest
            self.counters.add(Counter.BOARD_TIMEOUTS_CLEARED)
            log.warning(
                "board 0x%02X: its own command timeout latched while IDLE (the slave sent it "
                "nothing for %.0f ms); every speed was zero already: cleared",
                address,
                unfed * 1000,
            )
            return True
        if isinstance(action, Verdict):
            self.verdict(action)
            return True
        found = self.bank.status_fault(address)
        if found is None:
            return False
        cause, detail = found
        self.fault(cause, f"board 0x{address:02X}: {detail}")
        return True

    def watch(self, now: float, heard_t: float, late_s: float) -> None:
        """The owner's silence and liveliness, judged in TELEOP.

        ``heard_t``: when the owner was last heard (its newest command's arrival).
        """
        if self.machine.state is not FsmState.TELEOP:
            return
        owner = self.machine.owner or ""
        found = silence.link_verdict(
            owner,
            alive=self.heard.is_alive(owner),
            silent_s=now - heard_t,
            timeout_s=self.limits.command_timeout_s,
            tick_late_s=late_s,
            period_s=self.limits.period_s,
        )
        if found is not None:
            if found.cause is FaultCause.COMMAND_TIMEOUT:
                last = self.heard.latest(owner)
                self._silence = (last, now) if last is not None else None
            self.verdict(found)

    def explain_silence(self, now: float) -> None:
        """After a command_timeout: once the master is heard again, say which side was silent."""
        if self._silence is None:
            return
        before, when = self._silence
        latest = self.heard.latest(before.command.master)
        if latest is None or latest.t <= before.t:
            if now - when > SILENCE_MEMORY_S:
                self._silence = None  # it never came back: nothing more to tell
            return
        self._silence = None
        told = silence.explain_silence(
            before.command.master,
            seq_gap=latest.command.seq - before.command.seq,
            stamp_gap_s=latest.command.stamp_mono - before.command.stamp_mono,
            arrival_gap_s=latest.t - before.t,
        )
        for counter in told.counters:
            self.counters.add(counter)
        log.warning("command_timeout explained: %s", told.text)

    def late(self, late_s: float, overrun_s: float, cause: str) -> None:
        """A cycle ran ``late_s`` late, over ``overrun_s``: a FAULT where a joint may move."""
        found = stall.overrun_verdict(late_s, overrun_s, self.machine.state, cause)
        if found is not None:
            self.verdict(found)
        else:
            log.warning(
                "the slave stalled: a cycle ran %.1f ms late in %s: %s (every "
                "speed is zero there: counted, not a fault)",
                late_s * 1000,
                self.machine.state,
                cause,
            )
