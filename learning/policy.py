"""What a policy framework needs from flexbridge: the instrument's state, and a drive link.

:class:`Observer` watches one instrument (it never publishes) and gives its latest state
as a flat observation, with the names of :mod:`flexbridge.learning.dataset` (so what a
policy sees live is what it was trained on), the velocities the slave applied, and the
master's latest command. :class:`DriveLink` runs ``flexbridge drive`` as a child process,
a master identity of its own, and hands it actions; the child, not the caller, keeps the
command stream, so a policy that stalls is held still and one that dies faults the
slave (``master/actions.py``). The LeRobot plugin (``integrations/lerobot``) is these two
under LeRobot's names.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import IO, Any

from flexbridge.common.args import CONSOLE_DEFAULT_CONNECT
from flexbridge.common.config import ZenohSettings
from flexbridge.common.errors import FlexbridgeError
from flexbridge.common.keys import DEFAULT_INSTRUMENT, DEFAULT_PREFIX
from flexbridge.common.messages import (
    JawMeasuredJs,
    MeasuredJs,
    OperatingState,
    ServoJv,
    SetpointJs,
)
from flexbridge.common.security import Profile, SecuritySettings
from flexbridge.common.session import open_session
from flexbridge.common.states import Vector
from flexbridge.console.watch import LIVE_BACKLOG, Watch, presence_name
from flexbridge.learning.camera import render
from flexbridge.learning.dataset import ACTION_NAMES, CAMERA, IMAGE_SIZE, state_names
from flexbridge.master.actions import DEFAULT_DRIVE_ID, DEFAULT_MAX_AGE_MS, checked_velocity

STALE_S = 0.5
"""An observation older than this is refused: a policy never acts on a state this old."""


class PolicyLinkError(FlexbridgeError):
    """The instrument cannot be observed or driven (no slave, refused, the drive died)."""


@dataclass(frozen=True, slots=True)
class Where:
    """Where the instrument is and how to reach it."""

    connect: tuple[str, ...] = (CONSOLE_DEFAULT_CONNECT,)
    instrument: str = DEFAULT_INSTRUMENT
    prefix: str = DEFAULT_PREFIX
    certs: str | None = None
    """The security profile's certificates (``flexbridge certs``); None: no TLS."""
    identity: str | None = None
    """The observer's certificate (``monitor.<name>``), with ``certs``."""

    def profile(self) -> Profile | None:
        """The observer's security profile, or None without certificates.

        Raises:
            PolicyLinkError: certificates without an identity.
        """
        if not self.certs:
            return None
        if not self.identity:
            raise PolicyLinkError(
                "certs without identity: the observer presents a certificate of its own "
                "(monitor.<name>)"
            )
        return Profile(
            SecuritySettings(enabled=True, certs_dir=self.certs, identity=self.identity),
            self.identity,
        )


def observation_features(*, camera: bool, force: bool) -> dict[str, Any]:
    """The observation's names and kinds (float, or an image's (H, W, 3))."""
    out: dict[str, Any] = dict.fromkeys(state_names(force), float)
    if camera:
        out[CAMERA] = (*IMAGE_SIZE, 3)
    return out


def action_features() -> dict[str, Any]:
    """The action's names: the four joint velocities."""
    return dict.fromkeys(ACTION_NAMES, float)


def action_vector(action: dict[str, Any]) -> Vector:
    """The four velocities of an action dict, checked.

    Raises:
        PolicyLinkError: a name is missing, or a value is not a finite number within the
            joint's wire bound.
    """
    values: list[object] = []
    for name in ACTION_NAMES:
        if name not in action:
            raise PolicyLinkError(f"the action has no {name!r} (it needs {list(ACTION_NAMES)})")
        try:
            values.append(float(action[name]))
        except (TypeError, ValueError):
            raise PolicyLinkError(f"{name} = {action[name]!r}: not a number") from None
    velocity, problem = checked_velocity(values)
    if velocity is None:
        raise PolicyLinkError(problem)
    return velocity


class Observer:
    """The latest state of one instrument, as a policy sees it."""

    TOPICS: dict[str, type[Any]] = {  # noqa: RUF012 - read only
        "operating_state": OperatingState,
        "measured_js": MeasuredJs,
        "jaw/measured_js": JawMeasuredJs,
        "setpoint_js": SetpointJs,
        "servo_jv": ServoJv,
    }

    def __init__(
        self,
        where: Where,
        *,
        camera: bool = True,
        force: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """Nothing is opened until :meth:`open`."""
        self.where = where
        self.camera = camera
        self.force = force
        self.clock = clock
        self._stack: contextlib.ExitStack | None = None
        self._watch: Watch | None = None
        self._force = 0.0

    @property
    def is_open(self) -> bool:
        """Whether it watches."""
        return self._watch is not None

    def open(self, wait_s: float = 10.0) -> None:
        """Watch the instrument, and wait for its first joint state.

        Raises:
            PolicyLinkError: no joint state within ``wait_s``.
        """
        stack = contextlib.ExitStack()
        profile = self.where.profile()
        session = stack.enter_context(
            open_session(ZenohSettings(connect=self.where.connect), "console", profile)
        )
        self._watch = Watch(
            session,
            self.where.prefix,
            self.where.instrument,
            topics=self.TOPICS,
            presence=presence_name("policy", profile.identity if profile else ""),
            backlog=LIVE_BACKLOG,
        )
        stack.callback(self._watch.close)
        self._stack = stack
        deadline = self.clock() + wait_s
        while self._latest("measured_js") is None:
            if self.clock() > deadline:
                self.close()
                raise PolicyLinkError(
                    f"no measured_js from instrument {self.where.instrument} within "
                    f"{wait_s:g} s at {', '.join(self.where.connect)}: is its slave running?"
                )
            time.sleep(0.02)

    def _latest(self, topic: str) -> tuple[Any, float] | None:
        if self._watch is None:
            raise PolicyLinkError("not connected: connect() first")
        with self._watch.lock:
            view = self._watch.views.get(self.where.instrument)
            if view is None or topic not in view.latest:
                return None
            return view.latest[topic], view.received_at[topic]

    def state(self) -> OperatingState | None:
        """The slave's latest operating state."""
        got = self._latest("operating_state")
        return got[0] if got else None

    def observation(self) -> dict[str, Any]:
        """The latest joint state as a flat dict (and the camera's frame).

        Raises:
            PolicyLinkError: no joint state, or none for :data:`STALE_S`.
        """
        got = self._latest("measured_js")
        if got is None:
            raise PolicyLinkError("no measured_js yet")
        js, at = got
        age = self.clock() - at
        if age > STALE_S or not js.position or not js.velocity:
            raise PolicyLinkError(
                f"the slave's joint state is {age:.2f} s old (or invalid): it stopped "
                "reporting, so no observation is given"
            )
        jaw = self._latest("jaw/measured_js")
        angle = float(jaw[0].position[0]) if jaw and jaw[0].position else 0.0
        if jaw and jaw[0].effort:
            self._force = float(jaw[0].effort[0])
        values = [*js.position, *js.velocity, angle]
        if self.force:
            values.append(self._force)  # the last estimate; 0 before the first
        out: dict[str, Any] = {
            name: float(v) for name, v in zip(state_names(self.force), values, strict=True)
        }
        if self.camera:
            q = js.position
            out[CAMERA] = render(q[0], q[1], q[3], angle, size=IMAGE_SIZE)
        return out

    def applied(self) -> dict[str, float]:
        """The velocities the slave applies now (``setpoint_js``), zero before any."""
        got = self._latest("setpoint_js")
        velocity = got[0].velocity if got else (0.0,) * 4
        return {name: float(v) for name, v in zip(ACTION_NAMES, velocity, strict=True)}

    def commanded(self) -> dict[str, float]:
        """The latest master command (zero with the deadman released), zero before any."""
        got = self._latest("servo_jv")
        velocity = got[0].velocity if got and got[0].deadman else (0.0,) * 4
        return {name: float(v) for name, v in zip(ACTION_NAMES, velocity, strict=True)}

    def close(self) -> None:
        """Stop watching."""
        stack, self._stack, self._watch = self._stack, None, None
        if stack is not None:
            stack.close()


@dataclass(frozen=True, slots=True)
class DriveSettings:
    """How the drive child runs: its identity, its bound, its network."""

    master_id: str = DEFAULT_DRIVE_ID
    max_age_ms: float = DEFAULT_MAX_AGE_MS
    """An action older than this is replaced by zeros, deadman released."""
    config: str | None = None
    """A master.toml for the child (network, security, instrument); None: the defaults."""
    certs: str | None = None
    identity: str | None = None
    """The child's certificate (``master.<id>``), with ``certs``."""
    enable_timeout_s: float = 10.0
    start_timeout_s: float = 20.0
    watch_policy: bool = True
    """The child watches this process and stops once it begins to exit (``--policy-pid``)."""


class DriveLink:
    """``flexbridge drive`` as a child process: actions in, events out."""

    def __init__(self, where: Where, settings: DriveSettings) -> None:
        """Nothing runs until :meth:`start`."""
        self.where = where
        self.settings = settings
        self.proc: subprocess.Popen[str] | None = None
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self.ended: dict[str, Any] | None = None
        self.stderr: collections.deque[str] = collections.deque(maxlen=40)
        self.sent = 0

    def command(self) -> list[str]:
        """The child's command line."""
        s = self.settings
        args = [sys.executable, "-m", "flexbridge.tools", "drive", "--id", s.master_id]
        args += ["--max-age-ms", f"{s.max_age_ms:g}", "--enable"]
        args += ["--enable-timeout", f"{s.enable_timeout_s:g}"]
        if s.watch_policy:
            args += ["--policy-pid", str(os.getpid())]
        if s.config:
            args += ["--config", s.config]
        else:
            for ep in self.where.connect:
                args += ["--connect", ep]
        if s.certs:
            args += ["--certs", s.certs, "--identity", s.identity or f"master.{s.master_id}"]
        return args

    def start(self) -> None:
        """Start the child and wait until it streams and the slave accepted ``enable``.

        Raises:
            PolicyLinkError: the child failed, or the slave refused.
        """
        self.proc = subprocess.Popen(
            self.command(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        threading.Thread(target=self._events, args=(self.proc.stdout,), daemon=True).start()
        threading.Thread(target=self._errors, args=(self.proc.stderr,), daemon=True).start()
        self._wait("ready", self.settings.start_timeout_s)
        enabled = self._wait("enable", self.settings.enable_timeout_s + 5.0)
        if not enabled.get("accepted"):
            self.stop()
            raise PolicyLinkError(f"the slave refused enable: {enabled.get('reason')}")

    def _events(self, stream: IO[str]) -> None:
        for line in stream:
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                if event.get("event") == "end":
                    self.ended = event
                self.events.put(event)

    def _errors(self, stream: IO[str]) -> None:
        for line in stream:
            self.stderr.append(line.rstrip("\n"))

    def _wait(self, name: str, timeout: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            try:
                event = self.events.get(timeout=0.05)
            except queue.Empty:
                event = None
            if event is not None and event.get("event") == name:
                return event
            if event is not None and event.get("event") == "error":
                self.stop()
                raise PolicyLinkError(f"flexbridge drive: {event.get('message')}")
            exited = self.proc is not None and self.proc.poll() is not None
            if exited or time.monotonic() > deadline:
                if exited:
                    time.sleep(0.1)  # its last words
                self.stop()
                tail = "\n  ".join(list(self.stderr)[-6:]) or "(nothing on stderr)"
                why = "exited" if exited else f"said no {name} within {timeout:g} s"
                raise PolicyLinkError(f"flexbridge drive {why}:\n  {tail}")

    @property
    def running(self) -> bool:
        """Whether the child runs."""
        return self.proc is not None and self.proc.poll() is None

    def send(self, velocity: Vector) -> None:
        """Hand the child one action.

        Raises:
            PolicyLinkError: the child is gone.
        """
        if self.proc is None or self.proc.stdin is None:
            raise PolicyLinkError("the drive is not started")
        try:
            self.proc.stdin.write(json.dumps({"velocity": list(velocity)}) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError, OSError):
            tail = "\n  ".join(list(self.stderr)[-6:])
            raise PolicyLinkError(f"the drive process is gone:\n  {tail}") from None
        self.sent += 1

    def stop(self, timeout_s: float = 5.0) -> dict[str, Any] | None:
        """End cleanly (zeros, disable), wait for the child; returns its ``end`` event."""
        proc, self.proc = self.proc, None
        if proc is None:
            return self.ended
        with contextlib.suppress(BrokenPipeError, ValueError, OSError):
            assert proc.stdin is not None
            proc.stdin.write(json.dumps({"end": True}) + "\n")
            proc.stdin.close()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        deadline = time.monotonic() + 1.0
        while self.ended is None and time.monotonic() < deadline:
            time.sleep(0.01)
        return self.ended


@contextlib.contextmanager
def driving(where: Where, settings: DriveSettings) -> Iterator[DriveLink]:
    """A started :class:`DriveLink`, stopped on the way out."""
    link = DriveLink(where, settings)
    link.start()
    try:
        yield link
    finally:
        link.stop()
