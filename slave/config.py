"""The slave's configuration schema (``slave.toml``); every key has a default.

``flexbridge config show slave`` prints it; ``docs/config.md`` explains it. The motor
table (``[motors.*]``) is configuration, never code: each of the five motor roles names
its board, channel, direction, encoder lines, motor constants and drive train.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexbridge.common.config import InstrumentSettings, ZenohSettings, section, setting
from flexbridge.common.kinematics.bending import BendingGeometry
from flexbridge.common.kinematics.body import InstrumentBody
from flexbridge.common.kinematics.gripper import GripperGeometry
from flexbridge.common.kinematics.transmission import Transmission
from flexbridge.common.security import SlaveSecuritySettings
from flexbridge.slave.velocity import RateWindow

SPOOL_RADIUS_MM = 3.0
"""Default tendon spool radius: the tendon moves 2 pi r per spool turn."""

MOTOR_ROLES = ("flexion", "extension", "head", "gripper", "rod")
"""The five motors, in the order the slave reports them."""

ERROR_RESPONSES = ("coast", "brake", "coast_now", "brake_now")
ROTATION_ROLES = ("head", "rod")
"""Motors whose travel is in degrees; the others' is in millimetres."""


@dataclass(frozen=True, slots=True)
class WatchdogSettings:
    """The software watchdog: the slave's own check that the master is still there."""

    command_timeout_ms: int = setting(
        100,
        "in TELEOP, FAULT when no valid servo_jv arrives for this long",
        unit="ms",
        range=(10, 2000),
    )


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """The fixed-rate control loop."""

    rate_hz: float = setting(200.0, "control loop rate", unit="Hz", range=(10, 1000))
    overrun_fault_ms: float = setting(
        50.0,
        "FAULT (loop_overrun) when one cycle ends this late; shorter overruns are only counted",
        unit="ms",
        range=(1, 1000),
    )
    realtime_priority: int = setting(
        0,
        "SCHED_FIFO priority for every thread of the slave process, when the process may "
        "(root, CAP_SYS_NICE or an rtprio limit); 0 leaves the scheduler alone",
        range=(0, 99),
    )


@dataclass(frozen=True, slots=True)
class PublishSettings:
    """How often the slave publishes what it measures."""

    state_rate_hz: float = setting(
        10.0, "operating_state, besides on every change", unit="Hz", range=(0.5, 100)
    )
    telemetry_rate_hz: float = setting(
        100.0,
        "measured_js, jaw/measured_js and setpoint_js (at most the loop rate)",
        unit="Hz",
        range=(1, 1000),
    )
    diagnostics_rate_hz: float = setting(2.0, "diagnostics", unit="Hz", range=(0.1, 50))


@dataclass(frozen=True, slots=True)
class BoardSettings:
    """How INIT sets up every Motoron board, and how the loop talks to them."""

    bus: int = setting(1, "I2C bus number (/dev/i2c-N; the Pi's header is bus 1)", range=(0, 99))
    command_timeout_ms: int = setting(
        100,
        "each board's own command timeout: it stops its motors when the slave goes silent",
        unit="ms",
        range=(8, 1000),
    )
    keepalive_ms: float = setting(
        20.0,
        "unchanged speeds are re-sent at least this often (keeps the board timeout fed)",
        unit="ms",
        range=(1, 500),
    )
    accel: int = setting(140, "max acceleration, speed units per 10 ms (0: none)", range=(0, 6400))
    decel: int = setting(300, "max deceleration, speed units per 10 ms (0: none)", range=(0, 6400))
    min_vin_v: float = setting(9.0, "lowest motor supply accepted", unit="V", range=(0, 40))
    error_response: str = setting(
        "coast_now", "how a board stops on a masked error", choices=ERROR_RESPONSES
    )
    read_delay_ms: float = setting(
        0.0, "pause before reading a response (0 on a Pi 5; 0.5 on older Pis)", range=(0, 10)
    )


@dataclass(frozen=True, slots=True)
class MotorSettings:
    """One motor: where it is, which way it turns, its encoder and its constants."""

    enabled: bool = setting(True, "false only for extension, in the two-board build")
    board: int = setting(16, "Motoron I2C address (16 = 0x10)", range=(1, 0x77))
    channel: int = setting(1, "motor channel on the board", choices=(1, 2))
    direction: int = setting(
        1, "sign of the Motoron speed that moves the joint's travel positive", choices=(1, -1)
    )
    max_speed: int = setting(
        800, "cap on the commanded Motoron speed (800 = full duty)", range=(1, 800)
    )
    free_speed_rps: float = setting(
        150.0,
        "motor-shaft speed at full duty and nominal_vin_v: the feed-forward constant",
        unit="rev/s",
        range=(0.1, 10_000),
    )
    nominal_vin_v: float = setting(
        12.0, "supply at which free_speed_rps holds", unit="V", range=(1, 40)
    )
    static_duty: float = setting(
        0.0, "duty added in the direction of motion to overcome friction", range=(0, 0.5)
    )
    time_constant_s: float = setting(
        0.02,
        "mechanical time constant, the slowest the motor gets: its speed follows its duty "
        "with this lag at most (the encoder check predicts the travel for any lag up to "
        "it; measure it as the time to 63 % of a speed step, loaded and cold)",
        unit="s",
        range=(0, 1),
    )
    torque_constant_nm_per_a: float = setting(
        0.0018, "motor torque constant, at the motor shaft", unit="N m/A", range=(0, 1)
    )
    no_load_current_a: float = setting(
        0.1, "current drawn free-running, not turned into output torque", unit="A", range=(0, 20)
    )
    gear_efficiency: float = setting(0.6, "gearbox efficiency", range=(0.01, 1))
    stall_current_a: float = setting(
        1.6,
        "current the motor draws with its shaft held, at full duty and nominal_vin_v; a "
        "driven motor drawing a good part of that at its present duty is held (a grasp)",
        unit="A",
        range=(0.01, 50),
    )
    encoder_a: int = setting(5, "GPIO line of encoder channel A", range=(0, 511))
    encoder_b: int = setting(6, "GPIO line of encoder channel B", range=(0, 511))
    transmission: Transmission = section(Transmission, "encoder counts -> joint travel")

    def supply_scale(self, vin_v: float | None) -> float:
        """The measured supply over ``nominal_vin_v`` (1 without a usable reading)."""
        return vin_v / self.nominal_vin_v if vin_v and vin_v > 1.0 else 1.0

    def output_torque_nm(self, current_a: float) -> float:
        """Torque at the gearbox output for a sensed current (never negative)."""
        useful = max(0.0, abs(current_a) - self.no_load_current_a)
        gear = self.transmission.gear_ratio
        return useful * self.torque_constant_nm_per_a * gear * self.gear_efficiency


def _motor(
    board: int, channel: int, pins: tuple[int, int], units: float, *, zero: int = 0
) -> MotorSettings:
    return MotorSettings(
        board=board,
        channel=channel,
        encoder_a=pins[0],
        encoder_b=pins[1],
        transmission=Transmission(units_per_output_rev=units, zero_counts=zero),
    )


_SPOOL_MM = 2 * math.pi * SPOOL_RADIUS_MM


@dataclass(frozen=True, slots=True)
class MotorTable:
    """The five motors; travel units: mm for tendons and the slider, deg for rotations."""

    flexion: MotorSettings = section(
        lambda: _motor(0x10, 1, (5, 6), _SPOOL_MM), "bend flexion tendon (travel: mm pulled in)"
    )
    extension: MotorSettings = section(
        lambda: _motor(0x10, 2, (13, 19), _SPOOL_MM),
        "bend extension tendon (travel: mm paid out)",
    )
    head: MotorSettings = section(
        lambda: _motor(0x11, 1, (12, 16), 360.0), "distal head rotation q2 (travel: deg)"
    )
    gripper: MotorSettings = section(
        lambda: _motor(0x11, 2, (20, 21), 1.0),
        "gripper slider q3 (travel: dL in mm; units_per_output_rev is the lead screw's lead)",
    )
    rod: MotorSettings = section(
        lambda: _motor(0x12, 1, (23, 24), 360.0), "rod rotation q4 (travel: deg)"
    )

    def __post_init__(self) -> None:
        """Reject a table in which two motors share a channel or an encoder line."""
        for role in ("flexion", "head", "gripper", "rod"):
            if not getattr(self, role).enabled:
                raise ValueError(f"{role}.enabled = false: only extension can be left out")
        seen: dict[tuple[int, int], str] = {}
        lines: dict[int, str] = {}
        for role, m in self.enabled():
            where = (m.board, m.channel)
            if where in seen:
                raise ValueError(
                    f"{role} and {seen[where]} both on board 0x{m.board:02X} channel {m.channel}"
                )
            seen[where] = role
            for line in (m.encoder_a, m.encoder_b):
                if line in lines:
                    raise ValueError(f"{role} and {lines[line]} both use GPIO line {line}")
                lines[line] = role

    def enabled(self) -> list[tuple[str, MotorSettings]]:
        """(role, motor) for every enabled motor, in MOTOR_ROLES order."""
        out = [(r, getattr(self, r)) for r in MOTOR_ROLES]
        return [(r, m) for r, m in out if m.enabled]

    @property
    def boards(self) -> tuple[int, ...]:
        """The board addresses the enabled motors use, ascending."""
        return tuple(sorted({m.board for _, m in self.enabled()}))


@dataclass(frozen=True, slots=True)
class LimitSettings:
    """Joint limits, checked against the encoder estimate every cycle (never a fault)."""

    bend_max_deg: float = setting(
        90.0,
        "bending q1 range is 0 to this (the flexure's own limit is 90)",
        unit="deg",
        range=(1, 90),
    )
    gripper_max_opening_deg: float = setting(
        120.0, "largest angle between the jaws q3 may open to", unit="deg", range=(1, 180)
    )
    head_min_deg: float = setting(
        -180.0, "head rotation q2 lower limit", unit="deg", range=(-720, 0)
    )
    head_max_deg: float = setting(180.0, "head rotation q2 upper limit", unit="deg", range=(0, 720))
    rod_min_deg: float = setting(-180.0, "rod rotation q4 lower limit", unit="deg", range=(-720, 0))
    rod_max_deg: float = setting(180.0, "rod rotation q4 upper limit", unit="deg", range=(0, 720))
    bend_max_speed: float = setting(1.5, "q1 speed cap", unit="rad/s", range=(0.01, 6))
    head_max_speed: float = setting(3.0, "q2 speed cap", unit="rad/s", range=(0.01, 12))
    slider_max_speed: float = setting(0.002, "q3 slider speed cap", unit="m/s", range=(1e-5, 0.05))
    rod_max_speed: float = setting(3.0, "q4 speed cap", unit="rad/s", range=(0.01, 12))


@dataclass(frozen=True, slots=True)
class TeleopSettings:
    """The motion scale: the owner's velocities are multiplied by it, then limited.

    Every TELEOP session starts at ``scale``; its owner may change it within
    ``scale_min``..``scale_max`` (``teleop/set_scale``). The joint limits apply after it.
    """

    scale: float = setting(1.0, "the motion scale each TELEOP session starts at", range=(0.01, 4))
    scale_min: float = setting(0.1, "the lowest scale the owner may set", range=(0.01, 4))
    scale_max: float = setting(
        1.0, "the highest scale the owner may set (the speed caps still apply)", range=(0.01, 4)
    )

    def __post_init__(self) -> None:
        """The starting scale lies within the bounds."""
        if not self.scale_min <= self.scale <= self.scale_max:
            raise ValueError(
                f"scale = {self.scale:g} must lie between scale_min = {self.scale_min:g} and "
                f"scale_max = {self.scale_max:g}"
            )


@dataclass(frozen=True, slots=True)
class AntagonisticSettings:
    """The bending map: one q1 velocity -> flexion and extension tendon speeds."""

    extension_ratio: float = setting(
        1.0,
        "scales the extension pay-out the geometry asks for (below 1 takes up stretch)",
        range=(0.5, 1.5),
    )
    pretension_mm: float = setting(
        0.2,
        "the extension tendon is held this much shorter than the geometry needs",
        unit="mm",
        range=(0, 2),
    )
    tension_gain_per_s: float = setting(
        5.0,
        "rate at which a pretension error is corrected while q1 moves",
        unit="1/s",
        range=(0, 100),
    )
    tension_max_mm_s: float = setting(2.0, "cap on that correction", unit="mm/s", range=(0, 50))


@dataclass(frozen=True, slots=True)
class VelocityLoopSettings:
    """Optional per-motor velocity PI on the encoders, added to the feed-forward."""

    enabled: bool = setting(False, "closed-loop velocity control (the paper's future work)")
    kp: float = setting(0.004, "proportional gain, duty per motor rev/s of error", range=(0, 1))
    ki: float = setting(0.04, "integral gain, duty per motor rev of error", range=(0, 10))
    integral_limit: float = setting(0.3, "cap on the integral term", unit="duty", range=(0, 1))


@dataclass(frozen=True, slots=True)
class EncoderSettings:
    """Encoders and their health checks."""

    chip: str = setting("/dev/gpiochip0", "GPIO chip of the encoder lines (gpiod backend)")
    unseen_travel_deg: float = setting(
        3.0,
        "FAULT (encoder_stuck) when a rotation motor (head, rod) has been sent speeds that "
        "should have turned its joint this much more than its encoder reports",
        unit="deg",
        range=(0.5, 45),
    )
    unseen_travel_mm: float = setting(
        0.2,
        "the same bound for the tendons and the gripper slider (0.2 mm is about 3 deg of "
        "bend or of jaw angle)",
        unit="mm",
        range=(0.01, 5),
    )
    held_fraction: float = setting(
        0.5,
        "a driven motor drawing (above its no-load current) this fraction of what it would "
        "draw held at its present duty is held (a grasp, a stop): not expected to move",
        range=(0.05, 1),
    )
    speed_credit: float = setting(
        0.5,
        "a motor running this fraction of its model's speed (load, friction) never counts "
        "as unseen travel; an encoder that reports less is stuck or slipping",
        range=(0.05, 1),
    )
    jump_margin: float = setting(
        3.0,
        "FAULT (encoder_jump) when counts change faster than this times the motor's free speed",
        range=(1.1, 100),
    )
    velocity_counts: int = setting(
        4,
        "the velocity estimate spans at least this many counts between timed edges (4: a "
        "whole quadrature cycle, which cancels the spacing error of its edges) ...",
        range=(1, 64),
    )
    velocity_window_ms: float = setting(
        10.0,
        "... or at least this long, whichever comes first: its lag is about half the span",
        unit="ms",
        range=(1, 500),
    )
    velocity_stop_ms: float = setting(
        300.0,
        "no encoder edge for this long reads zero velocity: the slowest rate told from rest "
        "is one count in this time",
        unit="ms",
        range=(10, 5000),
    )

    def rate_window(self) -> RateWindow:
        """The velocity estimate's span (:mod:`flexbridge.slave.velocity`)."""
        return RateWindow(
            counts=self.velocity_counts,
            window_s=self.velocity_window_ms / 1000.0,
            stop_s=self.velocity_stop_ms / 1000.0,
        )


@dataclass(frozen=True, slots=True)
class SimSettings:
    """The simulated bench (``--hardware sim``): supply and motors."""

    vin_v: float = setting(12.0, "simulated motor supply", unit="V", range=(0, 40))
    time_constant_s: float = setting(
        0.02, "simulated motors' mechanical time constant", unit="s", range=(0.001, 1)
    )
    stall_current_a: float = setting(1.6, "simulated stall current", unit="A", range=(0.01, 20))


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """Speed follows the link: the slave's probes, and the curve from link quality to speed.

    The slave probes every master (``link/ping``) and times the answers on its own clock;
    over the window it takes the 90th percentile round trip and the jitter of the master
    it follows. Up to ``good_*`` the joints may use their full speed limits; the limits
    fall linearly to ``floor_fraction`` at ``floor_*``; above ``hold_*`` every speed is
    zero (held, not FAULT: the watchdog's FAULT on silence is separate and unchanged).
    """

    enabled: bool = setting(
        True, "scale the speed limits by the link's quality (false: always full speed)"
    )
    ping_rate_hz: float = setting(20.0, "probes of the link per second", unit="Hz", range=(1, 200))
    window_s: float = setting(
        2.0, "sliding window of the round trips, jitter and loss", unit="s", range=(0.2, 60)
    )
    good_rtt_ms: float = setting(
        30.0, "full speed up to this round trip (90th percentile)", unit="ms", range=(0.1, 1e4)
    )
    floor_rtt_ms: float = setting(
        150.0,
        "the speed limits reach floor_fraction at this round trip",
        unit="ms",
        range=(0.1, 1e4),
    )
    hold_rtt_ms: float = setting(
        300.0, "above this round trip every speed is zero", unit="ms", range=(0.1, 1e4)
    )
    good_jitter_ms: float = setting(
        10.0, "full speed up to this jitter", unit="ms", range=(0.01, 1e4)
    )
    floor_jitter_ms: float = setting(
        50.0,
        "the speed limits reach floor_fraction at this jitter",
        unit="ms",
        range=(0.01, 1e4),
    )
    hold_jitter_ms: float = setting(
        100.0, "above this jitter every speed is zero", unit="ms", range=(0.01, 1e4)
    )
    floor_fraction: float = setting(
        0.25, "the fraction of the speed limits between floor and hold", range=(0, 1)
    )
    hold_loss: float = setting(
        0.5, "above this fraction of unanswered probes every speed is zero", range=(0, 1)
    )
    recover_per_s: float = setting(
        0.5,
        "how fast the scale may rise again, in fractions of full speed per second (it "
        "falls at once)",
        unit="1/s",
        range=(0.01, 100),
    )

    def __post_init__(self) -> None:
        """The thresholds must rise: good < floor < hold, for the round trip and the jitter."""
        for what, good, floor, hold in (
            ("rtt", self.good_rtt_ms, self.floor_rtt_ms, self.hold_rtt_ms),
            ("jitter", self.good_jitter_ms, self.floor_jitter_ms, self.hold_jitter_ms),
        ):
            if not good < floor <= hold:
                raise ValueError(
                    f"link.good_{what}_ms = {good:g}, floor_{what}_ms = {floor:g}, "
                    f"hold_{what}_ms = {hold:g}: must rise (good < floor <= hold)"
                )


@dataclass(frozen=True, slots=True)
class GripperSettings:
    """The gripper q3: the scissor linkage."""

    geometry: GripperGeometry = section(GripperGeometry, "scissor-linkage geometry, paper Table I")


@dataclass(frozen=True, slots=True)
class BendingSettings:
    """The bending joint q1: the notched flexure."""

    geometry: BendingGeometry = section(BendingGeometry, "notched flexure geometry")


@dataclass(frozen=True, slots=True)
class SlaveConfig:
    """Everything the slave reads from ``slave.toml``."""

    instrument: InstrumentSettings = section(InstrumentSettings, "which instrument this is")
    zenoh: ZenohSettings = section(
        ZenohSettings, "Zenoh network; by default the slave listens on loopback only"
    )
    security: SlaveSecuritySettings = section(
        SlaveSecuritySettings, "mutual TLS and access control (docs/network.md)"
    )
    watchdog: WatchdogSettings = section(WatchdogSettings)
    loop: LoopSettings = section(LoopSettings)
    publish: PublishSettings = section(PublishSettings)
    link: LinkSettings = section(LinkSettings, "speed follows the link's quality")
    boards: BoardSettings = section(BoardSettings)
    motors: MotorTable = section(MotorTable)
    limits: LimitSettings = section(LimitSettings)
    teleop: TeleopSettings = section(TeleopSettings)
    antagonistic: AntagonisticSettings = section(AntagonisticSettings)
    velocity_loop: VelocityLoopSettings = section(VelocityLoopSettings)
    encoders: EncoderSettings = section(EncoderSettings)
    gripper: GripperSettings = section(GripperSettings)
    bending: BendingSettings = section(BendingSettings)
    body: InstrumentBody = section(
        InstrumentBody,
        "the instrument's dimensions the models do not give, for its 3D model (docs/model.md)",
    )
    sim: SimSettings = section(SimSettings)

    def __post_init__(self) -> None:
        """Reject timing that would let a board time out, and a linkage the head cannot hold."""
        problem = self.body.problem(self.gripper.geometry)
        if problem:
            raise ValueError(f"body.{problem}")
        period_ms = 1000.0 / self.loop.rate_hz
        feed_ms = max(self.boards.keepalive_ms, period_ms)
        if self.boards.command_timeout_ms < 2 * feed_ms:
            raise ValueError(
                f"boards.command_timeout_ms = {self.boards.command_timeout_ms} must be at least "
                f"twice the longest gap between commands to a board ({feed_ms:g} ms: "
                "boards.keepalive_ms or one loop period)"
            )
        if self.watchdog.command_timeout_ms < 2 * period_ms:
            raise ValueError(
                f"watchdog.command_timeout_ms = {self.watchdog.command_timeout_ms} must be at "
                f"least two loop periods ({2 * period_ms:g} ms)"
            )
