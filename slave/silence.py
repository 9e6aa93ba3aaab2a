"""Command silence, judged: the owner went away or went silent, and who was silent.

* :func:`link_verdict`: in TELEOP, the owner's liveliness token is gone (``master_lost``),
  or no valid ``servo_jv`` arrived for longer than the command timeout
  (``command_timeout``). A command waiting in the inbox counts as heard: the loop takes it
  before it judges. A silence measured across the slave's own late tick is not the
  master's: it is judged again on the next, on-time tick.
* :func:`explain_silence`: once the master is heard again after a ``command_timeout``,
  whether it stopped sending, the link lost its commands, or held them up.

Pure functions: nothing here reads a clock or touches the hardware.
"""

from __future__ import annotations

from dataclasses import dataclass

from flexbridge.common.counters import Counter
from flexbridge.common.states import FaultCause
from flexbridge.slave.verdict import Verdict


def link_verdict(
    owner: str,
    *,
    alive: bool,
    silent_s: float,
    timeout_s: float,
    tick_late_s: float,
    period_s: float,
) -> Verdict | None:
    """In TELEOP: whether the owner went away or went silent for longer than the timeout.

    ``silent_s`` is the time since the owner's newest valid command arrived (a command
    still waiting in the inbox included). ``tick_late_s`` is how late this tick ran: a
    silence that only exceeds the timeout because the slave itself was late is not judged
    now (the Zenoh thread may hold a command the stalled process has not delivered yet).
    """
    if not alive:
        return Verdict(
            FaultCause.MASTER_LOST,
            f"master {owner}'s liveliness token is gone",
            Counter.MASTER_LOST,
        )
    if silent_s <= timeout_s:
        return None
    if tick_late_s > period_s and silent_s - tick_late_s <= timeout_s:
        return None  # the slave was the one stalled: judge on the next tick
    return Verdict(
        FaultCause.COMMAND_TIMEOUT,
        f"no valid servo_jv from master {owner} for {silent_s * 1000:.0f} ms "
        f"(timeout {timeout_s * 1000:.0f} ms): the master or the link went silent; "
        f"the slave's loop was on time (this tick {max(0.0, tick_late_s) * 1000:.1f} ms late)",
        Counter.WATCHDOG_TIMEOUTS,
    )


@dataclass(frozen=True, slots=True)
class Silence:
    """Who was silent, told once the master is heard again after a ``command_timeout``.

    Attributes:
        kind: ``lost`` (the master kept sending: its seq jumped, so commands were sent and
            never arrived), ``unsent`` (its seq and its own stamps both show a pause: it
            sent nothing) or ``held_up`` (seq and stamps continuous, the arrival late: the
            link or the slave's receiving side held the commands up).
        text: the log line's words.
    """

    kind: str
    text: str

    @property
    def side(self) -> str:
        """``master`` when the master itself was silent, else ``link``."""
        return "master" if self.kind == "unsent" else "link"

    @property
    def counters(self) -> tuple[Counter, Counter]:
        """The counters it raises: its side's and its kind's."""
        return Counter(f"silences_{self.side}_side"), Counter(f"silences_{self.kind}")


def explain_silence(
    master: str, *, seq_gap: int, stamp_gap_s: float, arrival_gap_s: float
) -> Silence:
    """Who was silent, from the commands before and after a ``command_timeout``.

    ``seq_gap`` is the difference of the two commands' seq (1: none between them was
    sent), ``stamp_gap_s`` the gap between their stamps (the master's own clock: a
    difference, so clock offsets cancel), ``arrival_gap_s`` the gap between their arrivals
    at the slave. Stamps alone cannot tell a command lost from one never sent; the seq can.
    A seq that went back is a new run of the master: it stopped and started again.
    """
    if seq_gap < 1:
        return Silence(
            "unsent",
            f"master {master} resumed as a new run (its seq began again): it stopped; the "
            f"slave heard nothing for {arrival_gap_s * 1000:.0f} ms",
        )
    if seq_gap > 1:
        return Silence(
            "lost",
            f"master {master} resumed: {seq_gap - 1} of its commands never arrived (its seq "
            f"jumped by {seq_gap} over {stamp_gap_s * 1000:.0f} ms of its own stamps): it "
            f"kept sending and the link lost them; the slave heard nothing for "
            f"{arrival_gap_s * 1000:.0f} ms",
        )
    if stamp_gap_s >= 0.5 * arrival_gap_s:
        return Silence(
            "unsent",
            f"master {master} resumed: its own stamps and seq show it sent nothing for "
            f"{stamp_gap_s * 1000:.0f} ms (it stalled or stopped), the slave heard nothing "
            f"for {arrival_gap_s * 1000:.0f} ms",
        )
    return Silence(
        "held_up",
        f"master {master} resumed: it kept sending (its stamps {stamp_gap_s * 1000:.0f} ms "
        f"apart, its seq continuous) but its commands arrived {arrival_gap_s * 1000:.0f} ms "
        "apart: the link or the slave's receiving side held them up",
    )
