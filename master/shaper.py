"""The command shaper: the SpaceMouse's axes to the fields of one ``servo_jv``, purely.

Axes -> dead zone -> low-pass -> the joint mapping (:mod:`.mapping`) -> joint
velocities; the deadman from its button (or, without one, from fresh input). Then
:func:`command_fields`, the one place that decides whether a command carries the hand's
velocities or zero: zero unless the deadman is held and a single slave answers for the
instrument. Nothing here reads a clock, a device or the network.
"""

from __future__ import annotations

from collections.abc import Sequence

from flexbridge.common.states import ZERO, Vector
from flexbridge.master.config import MasterConfig, button_bit
from flexbridge.master.filters import dead_zone, low_pass
from flexbridge.master.mapping import JointMap, joint_velocities
from flexbridge.master.spacemouse import AXES


def command_fields(velocity: Vector, deadman: bool, *, twin: bool) -> tuple[Vector, bool]:
    """The velocity and deadman a command carries: the hand's only with the deadman held.

    ``twin``: two slaves declare the instrument; the master then holds still.
    """
    if deadman and not twin:
        return velocity, True
    return ZERO, False


class CommandShaper:
    """The filters' state and the mapping of one master."""

    def __init__(self, cfg: MasterConfig) -> None:
        """A shaper at rest for ``cfg``'s filters, mapping and deadman button."""
        m = cfg.mapping
        self.priority = m.priority
        self.maps = [
            JointMap(name, j.axis, j.sign, j.max_velocity)
            for name, j in (
                ("q1_bend", m.q1_bend),
                ("q2_head", m.q2_head),
                ("q3_slider", m.q3_slider),
                ("q4_rod", m.q4_rod),
            )
        ]
        self.filters = {a: getattr(cfg.filter, a) for a in AXES}
        self.filtered: dict[str, float] = dict.fromkeys(AXES, 0.0)
        self.deadman_bit = button_bit(cfg.buttons.deadman)
        self._last_t: float | None = None

    def velocities(self, axes: Sequence[float], now: float) -> Vector:
        """Filter ``axes`` (in :data:`AXES` order, read at ``now``) and map them to joints."""
        dt = 0.0 if self._last_t is None else now - self._last_t
        self._last_t = now
        for a, x in zip(AXES, axes, strict=True):
            f = self.filters[a]
            self.filtered[a] = low_pass(
                self.filtered[a], dead_zone(x, f.dead_zone), dt, f.cutoff_hz
            )
        return joint_velocities(self.filtered, self.maps, self.priority)

    def deadman(self, buttons: int, *, live: bool) -> bool:
        """The deadman: held while its button is (or, without one, while input is live)."""
        held = self.deadman_bit
        return live and (held is None or bool(buttons >> held & 1))

    @property
    def at_neutral(self) -> bool:
        """Every filtered axis at zero."""
        return not any(self.filtered.values())
