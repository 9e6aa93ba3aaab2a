"""The control law, as small pure functions: limits, the antagonistic map, motor commands.

Each cycle in TELEOP the loop runs, in order:

1. :func:`limit_velocities`: the commanded joint velocities, capped at each joint's speed
   limit and zeroed where they would push a joint past its position limit (the joint
   position comes from the encoder estimate). Reported per joint, never a fault.
2. :func:`antagonistic_rates`: the q1 velocity as flexion and extension tendon speeds.
3. :func:`joint_travel_rates`: every joint velocity as a motor travel rate (mm/s for the
   tendons and the slider, deg/s for the rotations).
4. :func:`feedforward_duty` (+ :class:`VelocityPI` when enabled) and :func:`motor_speed`:
   a travel rate as the signed Motoron speed, -800..800.

The antagonistic map (``docs/model.md`` derives it): with the bending estimate ``theta``
and the commanded ``theta_dot``,

    v_flex = rho cos(beta - theta / 2n) theta_dot                   (pull in)
    v_ext  = r rho cos(beta + theta / 2n) theta_dot + c             (pay out)
    c      = clamp(k (s_ext*(theta) - s_ext), -c_max, c_max),  only while theta_dot != 0
    s_ext*(theta) = s_ext(theta) - p

``r`` is the configured extension ratio, ``p`` the pretension (the extension tendon is
held that much shorter than the geometry needs, so it stays taut), ``k`` and ``c_max``
the tension gain and cap. The correction moves a motor only while q1 is commanded: no
motion the operator did not ask for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexbridge.common.kinematics.bending import BendingGeometry, extension_displacement_mm
from flexbridge.common.states import Vector
from flexbridge.slave.config import (
    AntagonisticSettings,
    LimitSettings,
    MotorSettings,
    VelocityLoopSettings,
)


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Position and speed limits of q1..q4 in wire units (rad, rad, m, rad)."""

    lower: Vector
    upper: Vector
    max_speed: Vector

    @classmethod
    def from_settings(cls, s: LimitSettings, slider_range_m: tuple[float, float]) -> JointLimits:
        """The limits from configuration; ``slider_range_m`` is the gripper's dL range."""
        return cls(
            lower=(
                0.0,
                math.radians(s.head_min_deg),
                slider_range_m[0],
                math.radians(s.rod_min_deg),
            ),
            upper=(
                math.radians(s.bend_max_deg),
                math.radians(s.head_max_deg),
                slider_range_m[1],
                math.radians(s.rod_max_deg),
            ),
            max_speed=(s.bend_max_speed, s.head_max_speed, s.slider_max_speed, s.rod_max_speed),
        )


def limit_velocities(
    position: Vector, velocity: Vector, limits: JointLimits, speed_scale: float = 1.0
) -> tuple[Vector, tuple[bool, bool, bool, bool]]:
    """The velocities allowed at ``position`` and, per joint, whether a limit acted.

    A velocity is capped at the joint's speed limit times ``speed_scale`` (0..1, the
    link's verdict); it is zeroed when the joint is at or beyond a position limit and the
    velocity points further out, and everywhere when the scale is 0. Moving back inside
    is always allowed (within the scaled limit).
    """
    scale = min(1.0, max(0.0, speed_scale))
    out: list[float] = []
    limited: list[bool] = []
    for q, v, lo, hi, vmax_full in zip(
        position, velocity, limits.lower, limits.upper, limits.max_speed, strict=True
    ):
        vmax = vmax_full * scale
        if (q >= hi and v > 0) or (q <= lo and v < 0) or (vmax <= 0.0 and v != 0.0):
            out.append(0.0)
            limited.append(True)
        elif abs(v) > vmax:
            out.append(math.copysign(vmax, v))
            limited.append(True)
        else:
            out.append(v)
            limited.append(False)
    return (out[0], out[1], out[2], out[3]), (limited[0], limited[1], limited[2], limited[3])


def tendon_slopes(theta_rad: float, g: BendingGeometry) -> tuple[float, float]:
    """D s_flex / d theta and d s_ext / d theta (mm/rad) at bending ``theta_rad``."""
    rho, beta, n = g.guide_radius_mm, g.half_angle_rad, g.notches_per_side
    phi_half = theta_rad / (2 * n)
    return rho * math.cos(beta - phi_half), rho * math.cos(beta + phi_half)


def antagonistic_rates(
    theta_rad: float,
    theta_dot: float,
    s_ext_mm: float,
    g: BendingGeometry,
    s: AntagonisticSettings,
) -> tuple[float, float]:
    """Flexion pull-in and extension pay-out speeds (mm/s) for a q1 velocity.

    Args:
        theta_rad: the current bending estimate (clamped to the flexure's range).
        theta_dot: the commanded q1 velocity (rad/s), already limited.
        s_ext_mm: the extension tendon's measured pay-out.
        g: the flexure.
        s: ratio, pretension and tension correction.
    """
    if theta_dot == 0.0:
        return 0.0, 0.0
    theta = min(max(theta_rad, 0.0), g.max_angle_rad)
    slope_f, slope_e = tendon_slopes(theta, g)
    target = extension_displacement_mm(theta, g) - s.pretension_mm
    correction = s.tension_gain_per_s * (target - s_ext_mm)
    correction = max(-s.tension_max_mm_s, min(s.tension_max_mm_s, correction))
    return slope_f * theta_dot, s.extension_ratio * slope_e * theta_dot + correction


def joint_travel_rates(velocity: Vector, tendons: tuple[float, float]) -> dict[str, float]:
    """Travel rate of each motor role: tendons mm/s, slider mm/s, rotations deg/s."""
    return {
        "flexion": tendons[0],
        "extension": tendons[1],
        "head": math.degrees(velocity[1]),
        "gripper": velocity[2] * 1000.0,
        "rod": math.degrees(velocity[3]),
    }


def shaft_rps(travel_rate: float, m: MotorSettings) -> float:
    """Motor-shaft speed (rev/s, sign: positive travel) for a travel rate."""
    t = m.transmission
    return travel_rate / t.units_per_output_rev * t.gear_ratio


def feedforward_duty(travel_rate: float, m: MotorSettings, vin_v: float | None) -> float:
    """Duty in [-1, 1] that drives ``travel_rate`` from the motor constants.

    ``duty = rps / free_speed_rps * nominal_vin / vin`` plus ``static_duty`` in the
    direction of motion; without a VIN reading the nominal supply is assumed.
    """
    if travel_rate == 0.0:
        return 0.0
    duty = shaft_rps(travel_rate, m) / m.free_speed_rps / m.supply_scale(vin_v)
    duty += math.copysign(m.static_duty, duty)
    return max(-1.0, min(1.0, duty))


def motor_speed(duty: float, m: MotorSettings) -> int:
    """The Motoron speed for a duty: direction applied, capped at ``max_speed``."""
    raw = round(duty * 800) * m.direction
    return max(-m.max_speed, min(m.max_speed, raw))


@dataclass(frozen=True, slots=True)
class VelocityPI:
    """A per-motor velocity PI's state; :meth:`step` returns the next state and its duty."""

    integral: float = 0.0

    def step(
        self, ref_rps: float, measured_rps: float, dt: float, *, kp: float, ki: float, limit: float
    ) -> tuple[VelocityPI, float]:
        """One update: the correction duty and the new state (integral clamped to ``limit``).

        With a zero reference the loop rests and its integral is cleared, so a motor the
        operator is not moving is never pushed by a stale integral.
        """
        if ref_rps == 0.0:
            return VelocityPI(), 0.0
        error = ref_rps - measured_rps
        integral = max(-limit, min(limit, self.integral + ki * error * dt))
        return VelocityPI(integral), kp * error + integral


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One control step's result.

    Attributes:
        speeds: the Motoron speed of every motor role (empty: every motor at zero).
        applied: the joint velocities applied after the limits (wire units).
        limited: which joints a limit changed.
        duty: each motor's duty in [-1, 1].
    """

    speeds: dict[str, int]
    applied: Vector
    limited: tuple[bool, bool, bool, bool]
    duty: dict[str, float]


class Controller:
    """The control law with its state (the velocity PIs): :meth:`step` each cycle, :meth:`reset`.

    Steps 1-4 of the module's sequence, for the enabled motors of the table. A zero
    velocity, or no estimate, gives every motor zero and clears the PIs.
    """

    def __init__(  # noqa: PLR0917 - each is one part of the slave's configuration
        self,
        motors: dict[str, MotorSettings],
        limits: JointLimits,
        bending: BendingGeometry,
        antagonistic: AntagonisticSettings,
        velocity_loop: VelocityLoopSettings,
        period_s: float,
    ) -> None:
        """A controller for ``motors`` at one loop period."""
        self.motors = motors
        self.limits = limits
        self.bending = bending
        self.antagonistic = antagonistic
        self.velocity_loop = velocity_loop
        self.period_s = period_s
        self._cleared = dict.fromkeys(motors, VelocityPI())
        self._pi = self._cleared
        self._rest = ControlOutput(
            {}, (0.0, 0.0, 0.0, 0.0), (False, False, False, False), dict.fromkeys(motors, 0.0)
        )

    def reset(self) -> ControlOutput:
        """Forget the PIs' integrals; the output of a controller at rest (shared, unchanging)."""
        self._pi = self._cleared
        return self._rest

    def step(
        self,
        position: Vector | None,
        extension_travel_mm: float,
        velocity: Vector,
        vin: dict[str, float | None],
        measured_rps: dict[str, float],
        *,
        speed_scale: float = 1.0,
    ) -> ControlOutput:
        """Motor speeds for the commanded ``velocity`` at the estimated ``position``.

        ``vin`` is each motor's board supply, ``measured_rps`` each motor's shaft speed
        from its encoder (for the PI); ``speed_scale`` scales every speed limit (the
        link's verdict; 0 holds every joint still).
        """
        if position is None or velocity == (0.0, 0.0, 0.0, 0.0):
            return self.reset()
        applied, limited = limit_velocities(position, velocity, self.limits, speed_scale)
        if "extension" in self.motors:
            tendons = antagonistic_rates(
                position[0], applied[0], extension_travel_mm, self.bending, self.antagonistic
            )
        else:
            slope_f, _ = tendon_slopes(position[0], self.bending)
            tendons = (slope_f * applied[0], 0.0)
        rates = joint_travel_rates(applied, tendons)
        vl = self.velocity_loop
        if vl.enabled and self._pi is self._cleared:
            self._pi = dict(self._cleared)  # the integrals start from zero
        speeds: dict[str, int] = {}
        duties: dict[str, float] = {}
        for role, m in self.motors.items():
            duty = feedforward_duty(rates[role], m, vin.get(role))
            if vl.enabled:
                ref = shaft_rps(rates[role], m)
                self._pi[role], extra = self._pi[role].step(
                    ref,
                    measured_rps.get(role, 0.0),
                    self.period_s,
                    kp=vl.kp,
                    ki=vl.ki,
                    limit=vl.integral_limit,
                )
                duty = max(-1.0, min(1.0, duty + extra))
            duties[role] = duty
            speeds[role] = motor_speed(duty, m)
        return ControlOutput(speeds, applied, limited, duties)
