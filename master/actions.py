"""A master whose hand is a program: joint velocities from a pipe, under the master's safety.

``flexbridge drive`` is how a policy (a LeRobot rollout, a script) commands the
instrument. It is a master like the SpaceMouse's, with an identity of its own: its
liveliness token, its seq, its deadman flag, ``enable`` through the state command, its
certificate under the security profile, the link probes answered. What differs is the
input: each line on its standard input is one action, a JSON object
``{"velocity": [q1, q2, q3, q4]}`` (rad/s, rad/s, m/s, rad/s); ``{"end": true}`` ends
the drive cleanly (zeros, ``disable``, exit).

The master streams the last action at its command rate. Once the last action is older
than ``max_age`` (a bound below the slave's command timeout), it streams zeros with the
deadman released: a stalled policy holds the instrument still, and a fresh action moves
it again. When its input closes without ``end`` (the policy died), it sends zeros at once
and goes silent without ``disable``, so the slave faults (``master_lost`` as its token
goes, else ``command_timeout``) and a
person must ``reset`` before anything moves again. A line that is not a valid action is
dropped and counted; it never moves the instrument and never refreshes the last action.

This process is separate from the policy's on purpose: its command stream does not
wait on the policy's interpreter, so a long inference step cannot starve the watchdog
into a spurious fault, and a killed policy is noticed at once.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import IO

from flexbridge.common.states import JOINTS, ZERO, Vector
from flexbridge.master.config import MasterConfig
from flexbridge.master.node import Master

log = logging.getLogger("flexbridge.master.drive")

DEFAULT_DRIVE_ID = "policy1"
"""The id ``flexbridge drive`` takes unless told another: not the SpaceMouse master's."""
DEFAULT_MAX_AGE_MS = 60.0
"""The slave's default command timeout is 100 ms: a stalled policy is held still well before."""

END = "end"
"""How the feed ended: ``end`` (asked), ``eof`` (the input closed: the policy is gone)."""
EOF = "eof"


def parse_action(line: str) -> Vector | str | None:
    """One input line: a velocity vector, :data:`END`, or None where it is not valid.

    A vector needs four finite numbers within the joints' wire bounds
    (:data:`flexbridge.common.states.JOINTS`); the slave's own, tighter limits apply after.
    """
    try:
        obj = json.loads(line)
    except (ValueError, RecursionError):
        return None
    if not isinstance(obj, dict):
        return None
    if obj.get("end") is True and len(obj) == 1:
        return END
    v = obj.get("velocity")
    if len(obj) != 1 or not isinstance(v, list) or len(v) != len(JOINTS):
        return None
    velocity, _ = checked_velocity(v)
    return velocity


def checked_velocity(values: list[object]) -> tuple[Vector | None, str]:
    """(the four velocities, "") or (None, why): finite numbers within the wire bounds.

    The one check of a program's action, on the drive's input and on the policy's side
    (:func:`flexbridge.learning.policy.action_vector`); the slave's tighter limits apply after.
    """
    out: list[float] = []
    for x, joint in zip(values, JOINTS, strict=True):
        if isinstance(x, bool) or not isinstance(x, int | float):
            return None, f"{joint.name}.vel = {x!r}: not a number"
        if not math.isfinite(x) or abs(x) > joint.velocity_max:
            return None, f"{joint.name}.vel = {x!r}: beyond +-{joint.velocity_max:g}"
        out.append(float(x))
    return (out[0], out[1], out[2], out[3]), ""


PF_EXITING = 0x4
"""The kernel's flag of a task that has begun to exit (``include/linux/sched.h``)."""


def exiting(stat: str) -> bool:
    """Whether a ``/proc/<pid>/stat`` line is of a process that is exiting or gone.

    The command name (field 2) may hold spaces and parentheses: the fields are counted
    after its last ``)``. Exiting: the state is zombie or dead, or the flags (field 9)
    carry ``PF_EXITING``, which a killed process gets at once, while the kernel has yet
    to tear down its memory and close its pipes (tens to hundreds of ms for a big one).
    """
    rest = stat.rpartition(")")[2].split()
    if len(rest) < 7:
        return True
    state, flags = rest[0], int(rest[6])
    return state in ("Z", "X", "x") or bool(flags & PF_EXITING)


def parent_exiting(pid: int) -> bool:
    """Whether process ``pid`` is exiting or gone (Linux ``/proc``)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            return exiting(f.read())
    except OSError:
        return True


class ActionFeed:
    """The master's input: the latest action read from a text stream, and when it came.

    A reader thread takes the lines; :meth:`read` wakes the master's loop when one comes.
    It stands in for the SpaceMouse input (``connected``, ``problem``, ``buttons``).
    """

    buttons = 0
    problem: str | None = None

    def __init__(self, stream: IO[str] | None, clock: Callable[[], float] = time.monotonic) -> None:
        """Read actions from ``stream`` (call :meth:`start`), or take them by :meth:`offer`."""
        self.stream = stream
        self.clock = clock
        self.latest: Vector = ZERO
        self.at: float | None = None
        """When the latest valid action arrived (``clock``), None before the first."""
        self.actions = 0
        self.malformed = 0
        self.ended: str | None = None
        self._lock = threading.Lock()
        self._new = threading.Event()
        self.done = threading.Event()
        """Set once the feed has ended (:attr:`ended` says how)."""
        self._thread = threading.Thread(target=self._read, name="drive-input", daemon=True)

    @property
    def connected(self) -> bool:
        """Always: the feed's end stops the master itself."""
        return True

    def start(self) -> None:
        """Start reading."""
        self._thread.start()

    def offer(self, velocity: Vector) -> None:
        """A new valid action, now: it is in force until ``max_age`` passes."""
        with self._lock:
            self.latest, self.at = velocity, self.clock()
            self.actions += 1
        self._new.set()

    def _read(self) -> None:
        try:
            for line in self.stream or ():
                if not line.strip():
                    continue
                parsed = parse_action(line)
                if parsed == END:
                    self._end(END)
                    return
                if parsed is None:
                    self.malformed += 1
                    if self.malformed == 1 or self.malformed % 100 == 0:
                        log.warning(
                            "dropped %d malformed actions (last: %.80r)", self.malformed, line
                        )
                    continue
                self.offer(parsed)  # type: ignore[arg-type]
        except (OSError, ValueError) as e:  # a closed or undecodable stream ends it too
            log.warning("the action input failed: %s", e)
        self._end(EOF)

    def watch(self, pid: int, period_s: float = 0.01) -> None:
        """End the feed (as at EOF) once process ``pid``, the policy, begins to exit.

        A killed process's pipe closes only once the kernel has torn down its memory; its
        exit flag is set at once. Checked every ``period_s`` on a thread of its own.
        """

        def check() -> None:
            while self.ended is None:
                if parent_exiting(pid):
                    log.warning("the policy process %d is exiting without end", pid)
                    self._end(EOF)
                    return
                self.done.wait(period_s)

        threading.Thread(target=check, name="drive-parent", daemon=True).start()

    def _end(self, how: str) -> None:
        with self._lock:
            if self.ended is None:
                self.ended = how
        self._new.set()
        self.done.set()

    def read(self, timeout: float) -> bool:
        """Wait up to ``timeout`` for a new action (or the end); True when one came."""
        came = self._new.wait(timeout)
        self._new.clear()
        return came

    def action(self, now: float, max_age_s: float) -> tuple[Vector, bool]:
        """(velocity, deadman): the latest action while it is fresh, else zero, released."""
        with self._lock:
            latest, at, ended = self.latest, self.at, self.ended
        if ended is not None or at is None or now - at > max_age_s:
            return ZERO, False
        return latest, True

    def close(self) -> None:
        """Nothing to release: the stream belongs to the caller."""


class ActionMaster(Master):
    """A :class:`Master` fed by an :class:`ActionFeed` instead of a SpaceMouse."""

    def __init__(
        self,
        cfg: MasterConfig,
        feed: ActionFeed,
        max_age_s: float,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """A master streaming ``feed``'s actions, zero once one is older than ``max_age_s``."""
        super().__init__(cfg, feed, clock=clock)  # type: ignore[arg-type]
        self.feed = feed
        self.max_age_s = max_age_s
        self.held = 0
        """Commands sent as zeros because the last action was older than the bound."""
        self.moved = 0
        """Commands sent carrying an action."""

    def update(self, now: float) -> Vector:
        """The action in force now (zero once stale or ended)."""
        self.velocity, self.deadman = self.feed.action(now, self.max_age_s)
        return self.velocity

    @property
    def at_neutral(self) -> bool:
        """At zero: no action in force."""
        return not self.deadman

    def publish(self, velocity: Vector, deadman: bool) -> None:
        """Put one command, counted as moving or held."""
        if deadman:
            self.moved += 1
        elif self.feed.at is not None and self.feed.ended is None:
            self.held += 1
        super().publish(velocity, deadman)

    @property
    def disable_on_exit(self) -> bool:
        """Disable only at a clean end: a vanished policy leaves the slave to fault."""
        return self.feed.ended != EOF
