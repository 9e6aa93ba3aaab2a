"""The supervisor: the state machine carried out, and every fault named in one place.

It applies the pure state machine (:mod:`.fsm`) and does what each outcome asks: the
motors stopped first, the owner told to the inbox, the state's line in the journal and in
systemd's status. It runs INIT's checks, answers state requests (with an audit entry for
each), and turns every judgment into a FAULT with its true cause: the watchdog's verdicts
(command silence, the owner's token, stalls, a board's own timeout), what sensing found,
and any exception, in :meth:`Supervisor.faults_named`, the one place an exception becomes
a named FAULT.
"""

from __future__ import annotations

import contextlib
import logging
import traceback
from collections.abc import Iterator
from typing import TYPE_CHECKING

from flexbridge.common.errors import ProtocolError
from flexbridge.common.messages import AuditEntry, SetScaleReply, StateCommandReply
from flexbridge.common.states import Command, FaultCause, FsmState, crtk_view
from flexbridge.slave import fsm, watchdog
from flexbridge.slave.drive import scale_refusal
from flexbridge.slave.encoders import EncoderError
from flexbridge.slave.inbox import Arrival, OwnerLost, ScaleRequest, StateRequest, TwinSeen
from flexbridge.slave.motoron.errors import BoardCheckError, MotorBusError
from flexbridge.slave.motors import is_nack
from flexbridge.slave.sensing import Finding, Implausible

if TYPE_CHECKING:  # the slave owns its supervisor; the type is only annotated here
    from flexbridge.slave.node import Slave

log = logging.getLogger("flexbridge.slave")

SILENCE_MEMORY_S = 10.0
"""How long after a command_timeout the slave waits for the master, to say who was silent."""


class Supervisor:
    """The slave's state machine and its judgments, carried out on the slave's parts."""

    def __init__(self, slave: Slave) -> None:
        """The supervisor of ``slave``, in INIT."""
        self.slave = slave
        self.machine = fsm.Machine()
        self.homed = False
        self.timeout_s = slave.cfg.watchdog.command_timeout_ms / 1000.0
        self._audit_seq = 0
        self._silence: tuple[Arrival, float] | None = None
        """The owner's last command before a command_timeout, and when the fault was."""

    # --- the state machine, carried out ---

    def apply(self, event: fsm.Event) -> fsm.Outcome:
        """Step the state machine and carry out its outcome."""
        s = self.slave
        before = self.machine
        self.machine, outcome = fsm.step(before, event)
        if outcome.stop_motors:
            self._stop_motors()
        m = self.machine
        if m.state is FsmState.FAULT and before.state is not FsmState.FAULT:
            s.inbox.count("faults")
            log.error("FAULT: %s (%s)", m.fault, m.fault_detail)
            s.notifier.status(f"FAULT {m.fault}: {m.fault_detail[:120]}")
        if m != before:
            s.inbox.set_owner(m.owner)
            s.reports.changed = True
            heard = None
            if m.state is FsmState.TELEOP:
                latest = s.inbox.latest(m.owner or "")
                heard = latest.t if latest else s.clock()
            s.drive.new_state(heard)
            log.info("state %s -> %s", before.state, m.state)
            if m.state is not FsmState.FAULT:
                owner = f", owner {m.owner}" if m.owner else ""
                s.notifier.status(f"{m.state}{owner}")
        return outcome

    def fault(self, cause: FaultCause, detail: str) -> None:
        """Enter FAULT with ``cause`` (a no-op if already there)."""
        self.apply(fsm.FaultEvent(cause, detail))

    def verdict(self, verdict: watchdog.Verdict) -> None:
        """Enter FAULT for a judgment, raising its counter."""
        if verdict.counter:
            self.slave.inbox.count(verdict.counter)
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
            self.slave.inbox.count("i2c_errors")
            return (FaultCause.BOARD_MISSING if init and is_nack(e) else FaultCause.I2C_ERROR), str(
                e
            )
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
        s = self.slave
        s.drive.reset()
        if self.machine.state is FsmState.FAULT:
            failed = s.bank.stop()
            if failed:
                s.inbox.count("i2c_errors", len(failed))
            return
        try:
            s.bank.command({}, s.clock(), force=True)
        except MotorBusError as e:
            s.bank.stop()
            self.fault(*self.named(e, "stopping the motors"))

    def initialize(self) -> None:
        """INIT's checks; ends in IDLE or FAULT."""
        s = self.slave
        cause: FaultCause | None = None
        detail = ""
        try:
            s.bank.configure()
            s.sensing.prime()
        except Exception as e:
            cause, detail = self.named(e, "INIT", init=True)
        s.sensing.at_rest()
        if cause is None:
            self.homed = True
            for address, board in s.bank.boards.items():
                log.debug(
                    "INIT: board 0x%02X firmware %s, VIN %s V, flags 0x%04X",
                    address,
                    board.firmware,
                    board.vin,
                    board.flags,
                )
            log.debug("INIT: encoder counts %s", s.sensing.counts)
        self.apply(fsm.InitDone(cause, detail))
        s.reports.refresh_info()

    # --- state requests and events ---

    def events(self) -> None:
        """Handle what the inbox queued: state requests, a twin slave, the owner's loss."""
        s = self.slave
        for event in s.inbox.take_events():
            if isinstance(event, StateRequest):
                self._handle(event)
            elif isinstance(event, ScaleRequest):
                self._set_scale(event)
            elif isinstance(event, TwinSeen):
                log.error("another slave declared itself for %s: %s", s.keys.base, event.token)
                self.fault(
                    FaultCause.TWIN_SLAVE,
                    f"another slave declared itself for instrument {s.keys.instrument} "
                    f"({event.token}): two slaves must never answer one master",
                )
            elif isinstance(event, OwnerLost) and self._teleop_of(event.master):
                self.verdict(
                    watchdog.Verdict(
                        FaultCause.MASTER_LOST,
                        f"master {event.master}'s liveliness token is gone",
                        "master_lost",
                    )
                )

    def _teleop_of(self, master: str) -> bool:
        return self.machine.state is FsmState.TELEOP and master == self.machine.owner

    def _handle(self, request: StateRequest) -> None:
        s = self.slave
        cmd = request.command
        now = s.clock()
        alive = s.inbox.is_alive(cmd.sender)
        if cmd.command in (Command.ENABLE, Command.RESUME):
            latest = s.inbox.latest(cmd.sender)
            streaming = latest is not None and now - latest.t <= self.timeout_s
            neutral = latest is not None and latest.command.is_neutral
        else:
            streaming = True
            neutral = s.inbox.inputs_neutral(now, self.timeout_s)
        outcome = self.apply(fsm.CommandEvent(cmd.command, cmd.sender, neutral, alive, streaming))
        s.inbox.count("state_commands_accepted" if outcome.accepted else "state_commands_refused")
        if outcome.reinitialize:
            self.initialize()
        crtk, _ = crtk_view(self.machine.state, paused=self.machine.paused)
        self._audit(request, outcome)
        request.answer(
            StateCommandReply(
                command=cmd.command,
                accepted=outcome.accepted,
                state=crtk,
                fsm_state=self.machine.state,
                reason=outcome.reason,
            )
        )

    def _set_scale(self, queued: ScaleRequest) -> None:
        s, req = self.slave, queued.request
        lo, hi = s.drive.scale_bounds
        why = scale_refusal(req.scale, req.sender, self.machine, lo, hi)
        if why:
            s.inbox.count("rejected_set_scale")
            log.warning("set_scale %g from %s refused: %s", req.scale, req.sender, why)
        else:
            if req.scale != s.drive.scale:  # the teleop report publishes the change
                s.inbox.count("scale_changes")
            log.info(
                "set_scale: %s set the motion scale %g -> %g", req.sender, s.drive.scale, req.scale
            )
            s.drive.scale = req.scale
        queued.answer(SetScaleReply(accepted=not why, scale=s.drive.scale, reason=why))

    def _audit(self, request: StateRequest, outcome: fsm.Outcome) -> None:
        """One line in the journal and one message on diagnostics/audit, per state command."""
        s = self.slave
        cmd = request.command
        who = cmd.sender + (f" (certificate {request.identity})" if request.identity else "")
        verdict = "accepted" if outcome.accepted else f"refused: {outcome.reason}"
        (log.info if outcome.accepted else log.warning)(
            "audit: %s from %s %s; now %s", cmd.command, who, verdict, self.machine.state
        )
        self._audit_seq += 1
        entry = AuditEntry(
            stamp_mono=s.clock(),
            stamp_epoch=s.wall_clock(),
            seq=self._audit_seq,
            command=cmd.command,
            sender=cmd.sender,
            identity=request.identity,
            accepted=outcome.accepted,
            fsm_state=self.machine.state,
            reason=outcome.reason[:256],
        )
        try:
            s.outbox.put(s.keys.audit, entry.encode())
        except ProtocolError:
            s.inbox.count("publish_errors")

    def refuse_waiting(self, why: str) -> None:
        """Answer every state request still queued with a refusal (the slave is stopping)."""
        for event in self.slave.inbox.take_events():
            if isinstance(event, StateRequest):
                event.answer(None, why)
            elif isinstance(event, ScaleRequest):
                s = self.slave
                event.answer(SetScaleReply(accepted=False, scale=s.drive.scale, reason=why))

    # --- judgments ---

    def judge(self, found: Finding | None) -> None:
        """Act on what sensing found: an encoder jump, or motion that its board may explain."""
        if isinstance(found, Implausible):
            s = self.slave
            s.bank.read_status(found.board)
            if self.judge_board(found.board, s.clock()):
                return  # the board explains it: it stopped or failed
            self.verdict(found.verdict)
        elif found is not None:
            self.verdict(found)

    def judge_board(self, address: int, now: float) -> bool:
        """Act on a board's last status read; True when it showed something to act on."""
        s = self.slave
        board = s.bank.boards[address]
        unfed = board.unfed_s(now)
        action = watchdog.board_timeout_action(
            self.machine.state,
            board.flags,
            address,
            unfed_s=unfed,
            board_timeout_s=s.cfg.boards.command_timeout_ms / 1000.0,
            last_stall=s.stats.last_stall(now),
            simulated=s.hardware == "sim",
        )
        if action == "clear":
            s.bank.rearm(address)
            s.sensing.at_rest(address)  # it stopped: the prediction starts again from rest
            s.inbox.count("board_timeouts_cleared")
            log.warning(
                "board 0x%02X: its own command timeout latched while IDLE (the slave sent it "
                "nothing for %.0f ms); every speed was zero already: cleared",
                address,
                unfed * 1000,
            )
            return True
        if isinstance(action, watchdog.Verdict):
            self.verdict(action)
            return True
        found = s.bank.status_fault(address)
        if found is None:
            return False
        cause, detail = found
        self.fault(cause, f"board 0x{address:02X}: {detail}")
        return True

    def watch(self, now: float, arrival: Arrival | None, late_s: float) -> None:
        """The owner's silence and liveliness, judged in TELEOP."""
        if self.machine.state is not FsmState.TELEOP:
            return
        s = self.slave
        owner = self.machine.owner or ""
        heard = arrival.t if arrival is not None else s.drive.last_cmd_t
        verdict = watchdog.link_verdict(
            owner,
            alive=s.inbox.is_alive(owner),
            silent_s=now - heard,
            timeout_s=self.timeout_s,
            tick_late_s=late_s,
            period_s=s.period_s,
        )
        if verdict is not None:
            if verdict.cause is FaultCause.COMMAND_TIMEOUT:
                last = s.inbox.latest(owner)
                self._silence = (last, now) if last is not None else None
            self.verdict(verdict)

    def explain_silence(self, now: float) -> None:
        """After a command_timeout: once the master is heard again, say which side was silent."""
        if self._silence is None:
            return
        before, when = self._silence
        latest = self.slave.inbox.latest(before.command.master)
        if latest is None or latest.t <= before.t:
            if now - when > SILENCE_MEMORY_S:
                self._silence = None  # it never came back: nothing more to tell
            return
        self._silence = None
        silence = watchdog.explain_silence(
            before.command.master,
            seq_gap=latest.command.seq - before.command.seq,
            stamp_gap_s=latest.command.stamp_mono - before.command.stamp_mono,
            arrival_gap_s=latest.t - before.t,
        )
        self.slave.inbox.count(f"silences_{silence.side}_side")
        self.slave.inbox.count(f"silences_{silence.kind}")
        log.warning("command_timeout explained: %s", silence.text)

    def late(self, late_s: float, overrun_s: float, cause: str) -> None:
        """A cycle ran ``late_s`` late, over ``overrun_s``: a FAULT where a joint may move."""
        verdict = watchdog.overrun_verdict(late_s, overrun_s, self.machine.state, cause)
        if verdict is not None:
            self.verdict(verdict)
        else:
            log.warning(
                "the slave stalled: a cycle ran %.1f ms late in %s: %s (every "
                "speed is zero there: counted, not a fault)",
                late_s * 1000,
                self.machine.state,
                cause,
            )
