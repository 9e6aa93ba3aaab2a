"""The wire contract: one frozen dataclass per payload, encoded as a msgpack map.

Every map carries the schema version under ``v``. Construction validates every field,
so a message that exists is a valid message, whether it was built in code or decoded
from the wire; :meth:`Message.decode` raises :class:`ProtocolError` for anything else:
bytes that are not msgpack, a payload that is not a map, a wrong or missing version,
missing or unknown fields, wrong types, wrong vector lengths, NaN or infinity, and
values outside the physical bounds in ``JOINTS`` and in each field's check.

Units on the wire are SI: rad, rad/s, m, m/s, N, s, V. The field-by-field reference is
``docs/protocol.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, Self, TypeVar

import msgpack

from flexbridge.common import fields
from flexbridge.common.counters import Counter
from flexbridge.common.errors import ProtocolError
from flexbridge.common.fields import spec
from flexbridge.common.states import (
    CRTK_VIEW,
    JAW_NAME,
    Command,
    CrtkState,
    FaultCause,
    FsmState,
)

SCHEMA_VERSION = 2
"""The wire version ``v`` every payload carries; a receiver rejects any other.

v2: the CRTK operating state in ``state`` (the paper's state in ``fsm_state``), pause and
resume, a one-joint ``jaw/measured_js`` with the scissor details on ``jaw/scissor``,
every stamp named for its clock, the sender's id in every command key.
"""


# --- the messages ---

M = TypeVar("M", bound="Message")


@dataclass(frozen=True, slots=True)
class Message:
    """Base of every payload: validation, msgpack encoding and strict decoding."""

    KEY: ClassVar[str] = ""
    """The key expression suffix (after ``flexbridge/<instrument>/``) it travels on."""
    MAX_BYTES: ClassVar[int] = 4096
    """Payloads larger than this are rejected before they are unpacked."""

    def __post_init__(self) -> None:
        """Validate and normalize every field, or raise :class:`ProtocolError`."""
        for name, check in _checks(type(self)):
            object.__setattr__(self, name, check(name, getattr(self, name)))
        self._check_consistency()

    def _check_consistency(self) -> None:
        """Relations between fields; overridden where a message has any."""

    def to_wire(self) -> dict[str, Any]:
        """The msgpack map: ``v`` and every field, enums as their strings."""
        out: dict[str, Any] = {"v": SCHEMA_VERSION}
        for name, _ in _checks(type(self)):
            out[name] = _plain(getattr(self, name))
        return out

    def encode(self) -> bytes:
        """The payload bytes."""
        data: bytes = msgpack.packb(self.to_wire(), use_bin_type=True)
        return data

    @classmethod
    def from_wire(cls, data: Any) -> Self:
        """Build from an unpacked map, checking version and the exact field set."""
        if not isinstance(data, Mapping):
            raise ProtocolError(
                f"{cls.KEY}: payload must be a msgpack map, got {type(data).__name__}"
            )
        version = data.get("v")
        if type(version) is not int or version != SCHEMA_VERSION:
            shown = repr(version)[:40]
            raise ProtocolError(
                f"{cls.KEY}: wire version v = {shown}: this build speaks wire v{SCHEMA_VERSION} "
                "only (the integer "
                + str(SCHEMA_VERSION)
                + "); "
                + (
                    f"v{version} is an older or newer flexbridge: run the same version on both ends"
                    if type(version) is int
                    else "the version must be that integer"
                )
            )
        names = _field_names(cls)
        given = set(data) - {"v"}
        if given != names:
            missing = sorted(names - given)
            unknown = sorted(map(repr, given - names))
            parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
                [f"unknown {', '.join(unknown)}"] if unknown else []
            )
            raise ProtocolError(f"{cls.KEY}: fields {'; '.join(parts)}")
        try:
            return cls(**{k: data[k] for k in names})
        except ProtocolError as e:
            raise ProtocolError(f"{cls.KEY}: {e}") from None

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> Self:
        """Decode and validate a payload.

        Raises:
            ProtocolError: for anything that is not a valid message of this type.
        """
        if len(payload) > cls.MAX_BYTES:
            raise ProtocolError(
                f"{cls.KEY}: payload of {len(payload)} bytes exceeds {cls.MAX_BYTES}"
            )
        try:
            data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        except Exception as e:  # msgpack raises many types for garbage; all mean the same
            raise ProtocolError(
                f"{cls.KEY}: not a msgpack payload ({type(e).__name__}: {e})"
            ) from None
        try:
            return cls.from_wire(data)
        except ProtocolError:
            raise
        except (RecursionError, MemoryError, ValueError, TypeError, OverflowError) as e:
            # a hostile shape (nesting a thousand deep, ...) fails somewhere inside the checks
            raise ProtocolError(f"{cls.KEY}: unusable payload ({type(e).__name__})") from None


_CHECKS: dict[type[Message], tuple[tuple[str, fields.Check], ...]] = {}
_NAMES: dict[type[Message], frozenset[str]] = {}


def _checks(cls: type[Message]) -> tuple[tuple[str, fields.Check], ...]:
    """Each field's name and check, in declaration order, worked out once per class."""
    found = _CHECKS.get(cls)
    if found is None:
        found = _CHECKS[cls] = tuple((f.name, f.metadata["check"]) for f in dataclasses.fields(cls))
    return found


def _field_names(cls: type[Message]) -> frozenset[str]:
    found = _NAMES.get(cls)
    if found is None:
        found = _NAMES[cls] = frozenset(name for name, _ in _checks(cls))
    return found


def _plain(value: Any) -> Any:
    if isinstance(value, StrEnum):
        return value.value
    if isinstance(value, Message):
        wire = value.to_wire()
        del wire["v"]
        return wire
    if isinstance(value, tuple | list):
        return [_plain(x) for x in value]
    return value


@dataclass(frozen=True, slots=True)
class ServoJv(Message):
    """Joint-velocity command, master -> slave (key ``servo_jv/<master>``).

    Attributes:
        seq: the master's message counter, strictly increasing within one master run.
        stamp_mono: seconds on the master's monotonic clock when the input was read
            (echoed back in ``setpoint_js.cmd_stamp_mono``).
        master: id of the sending master; must equal the last chunk of the key.
        velocity: q1..q4 velocities: rad/s, rad/s, m/s, rad/s.
        deadman: the operator's enable/deadman flag; the slave moves only while True.
    """

    KEY: ClassVar[str] = "servo_jv"
    seq: int = spec(fields.uint64)
    stamp_mono: float = spec(fields.stamp)
    master: str = spec(fields.ident)
    velocity: tuple[float, ...] = spec(fields.joint_vector("velocity", allow_empty=False))
    deadman: bool = spec(fields.boolean)

    @property
    def is_neutral(self) -> bool:
        """True when every commanded velocity is exactly zero."""
        return not any(self.velocity)


@dataclass(frozen=True, slots=True)
class StateCommand(Message):
    """Request to a state-command queryable (``state_command/<sender>`` or ``safety/...``).

    Attributes:
        command: enable, disable, pause, resume (CRTK), reset or estop (flexbridge).
        sender: id of the requester; must equal the last chunk of the key.
        stamp_epoch: seconds since the Unix epoch on the sender's wall clock (for the
            audit trail only: nothing is timed by it).
    """

    KEY: ClassVar[str] = "state_command"
    command: Command = spec(fields.enum_of(Command))
    sender: str = spec(fields.ident)
    stamp_epoch: float = spec(fields.stamp)


@dataclass(frozen=True, slots=True)
class StateCommandReply(Message):
    """The slave's answer to a :class:`StateCommand`.

    Attributes:
        command: the command answered.
        accepted: whether it was carried out.
        state: the CRTK state after handling it.
        fsm_state: the slave's own state after handling it.
        reason: why not, when not accepted (empty when accepted).
    """

    KEY: ClassVar[str] = "state_command"
    command: Command = spec(fields.enum_of(Command))
    accepted: bool = spec(fields.boolean)
    state: CrtkState = spec(fields.enum_of(CrtkState))
    fsm_state: FsmState = spec(fields.enum_of(FsmState))
    reason: str = spec(fields.text())

    def _check_consistency(self) -> None:
        if not self.accepted and not self.reason:
            raise ProtocolError("reason = '': a refused command must say why")
        if self.state not in CRTK_VIEW[self.fsm_state]:
            raise ProtocolError(f"state = {self.state} contradicts fsm_state = {self.fsm_state}")


SCALE_BOUNDS = (0.01, 4.0)
"""The widest motion scale the wire carries; the slave's ``[teleop]`` bounds are tighter."""


@dataclass(frozen=True, slots=True)
class SetScale(Message):
    """Request to the slave's ``teleop/set_scale/<sender>`` queryable: a new motion scale.

    Attributes:
        scale: the factor the owner's commanded velocities are multiplied by, before the
            slave's limits; accepted within the slave's ``[teleop]`` bounds.
        sender: id of the requester; must equal the last chunk of the key and own TELEOP.
        stamp_epoch: the sender's wall clock (the audit trail only).
    """

    KEY: ClassVar[str] = "teleop/set_scale"
    scale: float = spec(fields.real(*SCALE_BOUNDS))
    sender: str = spec(fields.ident)
    stamp_epoch: float = spec(fields.stamp)


@dataclass(frozen=True, slots=True)
class SetScaleReply(Message):
    """The slave's answer to a :class:`SetScale`.

    Attributes:
        accepted: whether the scale is now in force.
        scale: the scale in force after handling it.
        reason: why not, when not accepted (empty when accepted).
    """

    KEY: ClassVar[str] = "teleop/set_scale"
    accepted: bool = spec(fields.boolean)
    scale: float = spec(fields.real(*SCALE_BOUNDS))
    reason: str = spec(fields.text())

    def _check_consistency(self) -> None:
        if not self.accepted and not self.reason:
            raise ProtocolError("reason = '': a refused scale must say why")


@dataclass(frozen=True, slots=True)
class Teleop(Message):
    """The teleoperation's state, on every change and with operating_state (key ``teleop``).

    The dVRK's teleop topics, from the slave's own view of its owner's commands.

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        seq: publication counter.
        master: the owning master, else nil.
        operator_present: the owner's latest command, within the command timeout, holds
            the deadman (a hand on the SpaceMouse, a ROS client's presence).
        following: the instrument follows the owner now: TELEOP, not paused, operator
            present.
        scale: the motion scale in force (the owner's commands are multiplied by it).
        scale_min: the lowest scale ``set_scale`` accepts.
        scale_max: the highest.
    """

    KEY: ClassVar[str] = "teleop"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    seq: int = spec(fields.uint64)
    master: str | None = spec(fields.optional(fields.ident))
    operator_present: bool = spec(fields.boolean)
    following: bool = spec(fields.boolean)
    scale: float = spec(fields.real(*SCALE_BOUNDS))
    scale_min: float = spec(fields.real(*SCALE_BOUNDS))
    scale_max: float = spec(fields.real(*SCALE_BOUNDS))

    def _check_consistency(self) -> None:
        if not self.scale_min <= self.scale <= self.scale_max:
            raise ProtocolError(
                f"scale = {self.scale} is outside [{self.scale_min}, {self.scale_max}]"
            )
        if self.following and not (self.operator_present and self.master):
            raise ProtocolError("following = true needs an owner with the operator present")


@dataclass(frozen=True, slots=True)
class OperatingState(Message):
    """The slave's state, on every change and periodically (key ``operating_state``).

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        seq: publication counter.
        state: the CRTK state: DISABLED, ENABLED, PAUSED or FAULT.
        is_homed: whether the joint estimates have a known zero.
        is_busy: True while initializing.
        fsm_state: the slave's own state machine (the paper's): INIT, IDLE, TELEOP, FAULT.
        fault: the named cause while in FAULT, else nil.
        fault_detail: free text about the fault (board, value), empty otherwise.
        owner: id of the master that owns the instrument, else nil.
        masters: the ids of the masters whose liveliness tokens the slave sees (sorted;
            the slave tracks at most 32): who is connected, in a peer-to-peer setup
            where no one else can see their tokens.
    """

    KEY: ClassVar[str] = "operating_state"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    seq: int = spec(fields.uint64)
    state: CrtkState = spec(fields.enum_of(CrtkState))
    is_homed: bool = spec(fields.boolean)
    is_busy: bool = spec(fields.boolean)
    fsm_state: FsmState = spec(fields.enum_of(FsmState))
    fault: FaultCause | None = spec(fields.optional(fields.enum_of(FaultCause)))
    fault_detail: str = spec(fields.text())
    owner: str | None = spec(fields.optional(fields.ident))
    masters: tuple[str, ...] = spec(fields.idents(32))

    def _check_consistency(self) -> None:
        if self.state not in CRTK_VIEW[self.fsm_state]:
            raise ProtocolError(f"state = {self.state} contradicts fsm_state = {self.fsm_state}")
        if self.is_busy != (self.fsm_state is FsmState.INIT):
            raise ProtocolError(f"is_busy = {self.is_busy}: true in INIT and only there")
        if (self.fault is None) == (self.fsm_state is FsmState.FAULT):
            raise ProtocolError(f"fault = {self.fault}: set in FAULT and only there")
        if self.fsm_state is FsmState.TELEOP and self.owner is None:
            raise ProtocolError("owner = None: TELEOP always has an owning master")


@dataclass(frozen=True, slots=True)
class MeasuredJs(Message):
    """Joint state from the encoders (key ``measured_js``); CRTK's rules for vectors.

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock; 0 means the data is invalid.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        name: the joint names, always ``JOINT_NAMES``.
        position: q1..q4 (rad, rad, m, rad), or empty when unavailable.
        velocity: their rates, or empty.
        effort: torques or force (N m, N m, N, N m) where current is sensed, or empty.
    """

    KEY: ClassVar[str] = "measured_js"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    name: tuple[str, ...] = spec(fields.joint_names)
    position: tuple[float, ...] = spec(fields.joint_vector("position", allow_empty=True))
    velocity: tuple[float, ...] = spec(fields.joint_vector("velocity", allow_empty=True))
    effort: tuple[float, ...] = spec(fields.joint_vector("effort", allow_empty=True))


def _jaw_name(name: str, value: Any) -> tuple[str, ...]:
    if tuple(fields.sequence(name, value, 1)) != (JAW_NAME,):
        raise fields.fail(name, value, f"must be [{JAW_NAME!r}]")
    return (JAW_NAME,)


def _one(lo: float, hi: float) -> fields.Check:
    """One number within [lo, hi], or empty (unavailable, CRTK's rule)."""
    inner = fields.real(lo, hi)

    def check(name: str, value: Any) -> tuple[float, ...]:
        items = fields.sequence(name, value, 1)
        return tuple(inner(f"{name}[0]", x) for x in items)

    return check


@dataclass(frozen=True, slots=True)
class JawMeasuredJs(Message):
    """The jaw as CRTK's one-joint JointState (key ``jaw/measured_js``).

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock; 0 means the data is invalid.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        name: always ``["jaw"]``.
        position: the jaw angle: the angle between the two jaws, theta_total (rad).
        velocity: its rate (rad/s), or empty.
        effort: the estimated total grasp force (N), or empty until the gripper's
            current has been read.
    """

    KEY: ClassVar[str] = "jaw/measured_js"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    name: tuple[str, ...] = spec(_jaw_name)
    position: tuple[float, ...] = spec(_one(-math.pi, 2 * math.pi))
    velocity: tuple[float, ...] = spec(_one(-100.0, 100.0))
    effort: tuple[float, ...] = spec(_one(-1000.0, 1000.0))


@dataclass(frozen=True, slots=True)
class JawScissor(Message):
    """The scissor linkage's details behind the jaw estimate (key ``jaw/scissor``).

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock; 0 means the data is invalid.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        delta_l: slider displacement dL (m).
        theta_total: angle between the jaws (rad).
        theta_jaw: angle of each jaw (rad).
        width: tip-to-tip opening (m).
        grasp_force: estimated total grasp force (N), nil where current is not sensed.
    """

    KEY: ClassVar[str] = "jaw/scissor"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    delta_l: float = spec(fields.real(-0.05, 0.05))
    theta_total: float = spec(fields.real(-math.pi, 2 * math.pi))
    theta_jaw: float = spec(fields.real(-math.pi / 2, math.pi))
    width: float = spec(fields.real(-0.1, 0.1))
    grasp_force: float | None = spec(fields.optional(fields.real(-1000.0, 1000.0)))


@dataclass(frozen=True, slots=True)
class SetpointJs(Message):
    """The velocities actually applied after limits (key ``setpoint_js``).

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        name: the joint names, always ``JOINT_NAMES``.
        velocity: applied q1..q4 velocities (rad/s, rad/s, m/s, rad/s).
        limited: per joint, True where a limit zeroed or cut the command.
        seq: the ``seq`` of the command applied, nil before the first.
        cmd_stamp_mono: that command's ``stamp_mono`` (the master's clock), echoed for
            the master's round-trip figure.
        master: that command's master.
    """

    KEY: ClassVar[str] = "setpoint_js"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    name: tuple[str, ...] = spec(fields.joint_names)
    velocity: tuple[float, ...] = spec(fields.joint_vector("velocity", allow_empty=False))
    limited: tuple[bool, ...] = spec(fields.bool_vector)
    seq: int | None = spec(fields.optional(fields.uint64))
    cmd_stamp_mono: float | None = spec(fields.optional(fields.stamp))
    master: str | None = spec(fields.optional(fields.ident))

    def _check_consistency(self) -> None:
        echoed = (self.seq is None, self.cmd_stamp_mono is None, self.master is None)
        if len(set(echoed)) != 1:
            raise ProtocolError("seq, cmd_stamp_mono and master are echoed together or not at all")


@dataclass(frozen=True, slots=True)
class LinkPing(Message):
    """The slave's probe of the link (key ``link/ping``), about 20 times a second.

    Every master answers at once with a :class:`LinkPong`; the slave times the answer on
    its own clock. ``nonce`` is random, so no one can answer a ping before receiving it.

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock when it was sent.
        seq: the slave's ping counter.
        nonce: a random 64-bit number the answer must carry back.
    """

    KEY: ClassVar[str] = "link/ping"
    MAX_BYTES: ClassVar[int] = 256
    stamp_mono: float = spec(fields.stamp)
    seq: int = spec(fields.uint64)
    nonce: int = spec(fields.uint64)


@dataclass(frozen=True, slots=True)
class LinkPong(Message):
    """A master's answer to one :class:`LinkPing` (key ``link/pong/<master>``).

    Attributes:
        master: the answering master's id; must equal the last chunk of the key.
        seq: the ping's ``seq``.
        nonce: the ping's ``nonce``.
        stamp_mono: seconds on the master's monotonic clock when it answered (shown only:
            the slave times the round trip on its own clock).
    """

    KEY: ClassVar[str] = "link/pong"
    MAX_BYTES: ClassVar[int] = 256
    master: str = spec(fields.ident)
    seq: int = spec(fields.uint64)
    nonce: int = spec(fields.uint64)
    stamp_mono: float = spec(fields.stamp)


@dataclass(frozen=True, slots=True)
class LinkQuality(Message):
    """One end's view of the link over a sliding window (key ``link/quality/<observer>``).

    The slave's (``observer`` = ``slave``) times its pings' answers from the master it
    follows and carries the speed scale it applies; a master's (``observer`` = its id)
    times the echo of its own commands in setpoint_js, and counts the pings it missed.

    Attributes:
        stamp_mono: seconds on the observer's monotonic clock.
        stamp_epoch: seconds since the Unix epoch on the observer's wall clock.
        seq: the observer's publication counter.
        observer: ``slave`` or the master's id.
        peer: the other end (the master the slave follows, or the instrument), nil if none.
        window_s: the window's length.
        samples: round trips measured in the window.
        rtt_p50_s: their median (s), nil without samples.
        rtt_p90_s: their 90th percentile (s), nil without samples.
        jitter_s: the mean change between consecutive round trips (s), nil below two.
        loss: the fraction of probes in the window that went unanswered (0..1).
        speed_scale: the fraction of every joint's speed limit the slave allows (0..1);
            nil in a master's view.
        reason: why the scale is what it is (``good``, or the figure over its bound).
    """

    KEY: ClassVar[str] = "link/quality"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    seq: int = spec(fields.uint64)
    observer: str = spec(fields.ident)
    peer: str | None = spec(fields.optional(fields.ident))
    window_s: float = spec(fields.real(0.0, 3600.0))
    samples: int = spec(fields.integer(0, 1_000_000))
    rtt_p50_s: float | None = spec(fields.optional(fields.real(0.0, 3600.0)))
    rtt_p90_s: float | None = spec(fields.optional(fields.real(0.0, 3600.0)))
    jitter_s: float | None = spec(fields.optional(fields.real(0.0, 3600.0)))
    loss: float = spec(fields.real(0.0, 1.0))
    speed_scale: float | None = spec(fields.optional(fields.real(0.0, 1.0)))
    reason: str = spec(fields.text())

    def _check_consistency(self) -> None:
        if (self.rtt_p50_s is None) != (self.samples == 0):
            raise ProtocolError("rtt_p50_s is nil exactly when samples = 0")
        if (self.rtt_p90_s is None) != (self.rtt_p50_s is None):
            raise ProtocolError("rtt_p50_s and rtt_p90_s are given together")


@dataclass(frozen=True, slots=True)
class AuditEntry(Message):
    """One state command the slave accepted or refused (key ``diagnostics/audit``).

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        seq: the slave's audit counter.
        command: the command.
        sender: the id in the key it came on (equal to the payload's).
        identity: under the secure profile, the certificate name the access rules bind
            to that key (no other certificate can use it); nil without TLS.
        accepted: whether it was carried out.
        fsm_state: the slave's state after it.
        reason: why it was refused; empty when accepted.
    """

    KEY: ClassVar[str] = "diagnostics/audit"
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    seq: int = spec(fields.uint64)
    command: Command = spec(fields.enum_of(Command))
    sender: str = spec(fields.ident)
    identity: str | None = spec(fields.optional(fields.text(128)))
    accepted: bool = spec(fields.boolean)
    fsm_state: FsmState = spec(fields.enum_of(FsmState))
    reason: str = spec(fields.text())


@dataclass(frozen=True, slots=True)
class BoardStatus(Message):
    """One Motoron board inside :class:`Diagnostics` (not a payload of its own).

    Attributes:
        address: 7-bit I2C address.
        status_flags: the board's status-flags register.
        vin: supply voltage (V), nil when it could not be read.
        errors: I2C errors seen on this board.
    """

    KEY: ClassVar[str] = "board"
    address: int = spec(fields.integer(0, 127))
    status_flags: int = spec(fields.integer(0, 0xFFFF))
    vin: float | None = spec(fields.optional(fields.real(0.0, 100.0)))
    errors: int = spec(fields.uint64)


def _boards(name: str, value: Any) -> tuple[BoardStatus, ...]:
    items = fields.sequence(name, value, 16)
    out = []
    for i, item in enumerate(items):
        if isinstance(item, BoardStatus):
            out.append(item)
            continue
        if not isinstance(item, Mapping):
            raise fields.fail(f"{name}[{i}]", item, "must be a map")
        try:
            out.append(BoardStatus.from_wire({"v": SCHEMA_VERSION, **item}))
        except ProtocolError as e:
            raise ProtocolError(f"{name}[{i}].{e}") from None
    return tuple(out)


DIAGNOSTICS_COUNTERS = tuple(c.value for c in Counter)
"""Every counter the slave reports in ``diagnostics.counters``, each always present
(their meanings: docs/protocol.md)."""


@dataclass(frozen=True, slots=True)
class Diagnostics(Message):
    """Health of the slave (key ``diagnostics``).

    Attributes:
        stamp_mono: seconds on the slave's monotonic clock.
        stamp_epoch: seconds since the Unix epoch on the slave's wall clock.
        loop_rate_hz: the control loop's configured rate.
        loop_period_mean_ms: mean measured period since the last report.
        loop_period_max_ms: longest measured period since the last report.
        loop_overruns: ticks that overran their period, since start.
        counters: named event counts since start (rejected payloads by reason, watchdog
            timeouts, I2C errors, ...), listed in ``docs/protocol.md``.
        boards: one entry per Motoron board.
    """

    KEY: ClassVar[str] = "diagnostics"
    MAX_BYTES: ClassVar[int] = 16384
    stamp_mono: float = spec(fields.stamp)
    stamp_epoch: float = spec(fields.stamp)
    loop_rate_hz: float = spec(fields.real(0.0, 100_000.0))
    loop_period_mean_ms: float = spec(fields.real(0.0, 60_000.0))
    loop_period_max_ms: float = spec(fields.real(0.0, 60_000.0))
    loop_overruns: int = spec(fields.uint64)
    counters: dict[str, int] = spec(fields.counters)
    boards: tuple[BoardStatus, ...] = spec(_boards)


@dataclass(frozen=True, slots=True)
class Info(Message):
    """Reply of the ``info`` queryable: versions, configuration and model parameters.

    Attributes:
        instrument: the instrument id.
        software: component name -> version string.
        config: the slave's effective configuration.
        model: the kinematic model's parameters.
    """

    KEY: ClassVar[str] = "info"
    MAX_BYTES: ClassVar[int] = 262_144
    instrument: str = spec(fields.ident)
    software: dict[str, Any] = spec(fields.tree)
    config: dict[str, Any] = spec(fields.tree)
    model: dict[str, Any] = spec(fields.tree)


STATE_PAYLOADS: tuple[type[Message], ...] = (
    OperatingState,
    MeasuredJs,
    JawMeasuredJs,
    JawScissor,
    SetpointJs,
    Teleop,
    Diagnostics,
    AuditEntry,
)
"""What the slave publishes about the instrument, each on ``<prefix>/<instrument>/<KEY>``
(its view of the link, on ``link/quality/slave``, apart)."""

PAYLOADS: tuple[type[Message], ...] = (
    ServoJv,
    StateCommand,
    StateCommandReply,
    SetScale,
    SetScaleReply,
    *STATE_PAYLOADS,
    Info,
    LinkPing,
    LinkPong,
    LinkQuality,
)
"""Every message type that travels as a payload of its own."""
