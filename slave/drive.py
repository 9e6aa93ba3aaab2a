"""Driving: the owner's command through the control law to the motors' speeds.

Only TELEOP moves, and only with the deadman held and no pause; every other case sends
zero. The owner's velocities are multiplied by the motion scale (``[teleop]``; each TELEOP
session starts at its default, and only the owner may change it, within its bounds). The
control law (:class:`.control.Controller`) applies the joint limits, the
antagonistic coupling, the optional velocity loop and the link's speed scale; the bank
writes the speeds that changed.
"""

from __future__ import annotations

import logging
import math

from flexbridge.common.counters import Counter
from flexbridge.common.kinematics.gripper import delta_l_for_theta_total
from flexbridge.common.messages import SetScaleReply
from flexbridge.common.states import ZERO, FsmState, Vector
from flexbridge.slave import control, fsm
from flexbridge.slave.config import SlaveConfig
from flexbridge.slave.counters import Counters
from flexbridge.slave.estimate import Estimate
from flexbridge.slave.inbox import Arrival, ScaleRequest
from flexbridge.slave.motors import MotorBank

log = logging.getLogger("flexbridge.slave")


def scale_refusal(scale: float, sender: str, machine: fsm.Machine, lo: float, hi: float) -> str:
    """Why ``sender`` may not set ``scale`` now, or "" when it may."""
    if machine.state is not FsmState.TELEOP or machine.owner != sender:
        owner = machine.owner or "none"
        return f"only the owner of TELEOP may set the scale (state {machine.state}, owner {owner})"
    if not lo <= scale <= hi:
        return f"scale {scale:g} is outside [{lo:g}, {hi:g}] (the slave's [teleop] bounds)"
    return ""


class Drive:
    """The command applied now, the control law and what it last sent."""

    def __init__(self, cfg: SlaveConfig, bank: MotorBank, counters: Counters) -> None:
        """A drive of ``bank``'s motors; it raises ``counters``."""
        self.bank = bank
        self._count = counters.add
        self.scale_bounds = (cfg.teleop.scale_min, cfg.teleop.scale_max)
        self.default_scale = cfg.teleop.scale
        self.scale = cfg.teleop.scale
        """The motion scale in force: the owner's velocities are multiplied by it."""
        g = cfg.gripper.geometry
        closed_mm, usable_mm = g.usable_mm
        opening_mm = delta_l_for_theta_total(math.radians(cfg.limits.gripper_max_opening_deg), g)
        self.limits = control.JointLimits.from_settings(
            cfg.limits, (closed_mm / 1000.0, min(usable_mm, opening_mm) / 1000.0)
        )
        self.controller = control.Controller(
            bank.motors,
            self.limits,
            cfg.bending.geometry,
            cfg.antagonistic,
            cfg.velocity_loop,
            1.0 / cfg.loop.rate_hz,
        )
        self.output = self.controller.reset()
        self.last_cmd: Arrival | None = None
        """The owner's command applied now (None: nothing since the last change of state)."""
        self.last_cmd_t = 0.0
        """When the owner was last heard (loop clock), for the silence watchdog."""

    def reset(self) -> None:
        """Forget the control law's state: the motors are being stopped."""
        self.output = self.controller.reset()

    def new_state(self, heard_t: float | None) -> None:
        """A new state (or a pause, a resume) applies nothing from before.

        ``heard_t``: in TELEOP, when the owner was last heard (the silence clock starts there);
        None outside TELEOP, where the scale goes back to its default for the next session.
        """
        self.last_cmd = None
        if heard_t is not None:
            self.last_cmd_t = heard_t
        else:
            self.scale = self.default_scale

    def set_scale(self, queued: ScaleRequest, machine: fsm.Machine) -> None:
        """Carry out (or refuse) a set_scale request, and answer it."""
        req = queued.request
        lo, hi = self.scale_bounds
        why = scale_refusal(req.scale, req.sender, machine, lo, hi)
        if why:
            self._count(Counter.REJECTED_SET_SCALE)
            log.warning("set_scale %g from %s refused: %s", req.scale, req.sender, why)
        else:
            if req.scale != self.scale:  # the teleop report publishes the change
                self._count(Counter.SCALE_CHANGES)
            log.info(
                "set_scale: %s set the motion scale %g -> %g", req.sender, self.scale, req.scale
            )
            self.scale = req.scale
        queued.answer(SetScaleReply(accepted=not why, scale=self.scale, reason=why))

    def refuse(self, queued: ScaleRequest, why: str) -> None:
        """Answer a set_scale request with a refusal (the slave is stopping)."""
        queued.answer(SetScaleReply(accepted=False, scale=self.scale, reason=why))

    def command(self, machine: fsm.Machine, arrival: Arrival | None) -> Vector:
        """The joint velocities asked for now; ``arrival`` is a newly arrived owner command."""
        teleop = machine.state is FsmState.TELEOP
        if arrival is not None and teleop:
            self.last_cmd = arrival
            self.last_cmd_t = arrival.t
            self._count(Counter.COMMANDS_APPLIED)
            if not arrival.command.deadman:
                self._count(Counter.DEADMAN_RELEASED)
        last = self.last_cmd
        held = machine.paused or (last is not None and not last.command.deadman)
        if not teleop or last is None or held:
            return ZERO
        v, k = last.command.velocity, self.scale
        return (v[0] * k, v[1] * k, v[2] * k, v[3] * k)

    def step(
        self,
        now: float,
        velocity: Vector,
        est: Estimate | None,
        rps: dict[str, float],
        speed_scale: float,
    ) -> int:
        """Compute the speeds for ``velocity`` and send them; returns the frames sent."""
        vin = {role: self.bank.boards[m.board].vin for role, m in self.bank.motors.items()}
        before = self.output
        self.output = self.controller.step(
            est.position if est else None,
            est.travel.get("extension", 0.0) if est else 0.0,
            velocity,
            vin,
            rps,
            speed_scale=speed_scale,
        )
        if any(self.output.limited) and not any(before.limited):
            self._count(Counter.LIMIT_HITS)
        return self.bank.command(self.output.speeds, now)
