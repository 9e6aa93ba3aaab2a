"""The slave's configuration schema (``slave.toml``); every key has a default.

``flexbridge config show slave`` prints it; ``docs/config.md`` explains it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flexbridge.common.config import InstrumentSettings, ZenohSettings, section, setting
from flexbridge.common.kinematics.bending import BendingGeometry
from flexbridge.common.kinematics.gripper import GripperGeometry
from flexbridge.common.kinematics.transmission import Transmission

SPOOL_RADIUS_MM = 3.0
"""Default tendon spool radius: the tendon moves 2 pi r per spool turn."""


@dataclass(frozen=True, slots=True)
class WatchdogSettings:
    """The software watchdog (safety layer 2 in design.md)."""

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


@dataclass(frozen=True, slots=True)
class GripperSettings:
    """The gripper q3: linkage geometry and the drive from motor to slider."""

    geometry: GripperGeometry = section(GripperGeometry, "scissor-linkage geometry, paper Table I")
    transmission: Transmission = section(
        lambda: Transmission(units_per_output_rev=1.0),
        "gripper motor encoder -> slider displacement dL (units: mm); measure your lead screw",
    )


def _spool() -> Transmission:
    return Transmission(units_per_output_rev=2 * math.pi * SPOOL_RADIUS_MM)


@dataclass(frozen=True, slots=True)
class BendingSettings:
    """The bending joint q1: flexure geometry and the two tendon drives."""

    geometry: BendingGeometry = section(BendingGeometry, "notched flexure geometry")
    flexion: Transmission = section(_spool, "flexion motor encoder -> tendon pull (mm)")
    extension: Transmission = section(_spool, "extension motor encoder -> tendon pay-out (mm)")


@dataclass(frozen=True, slots=True)
class SlaveConfig:
    """Everything the slave reads from ``slave.toml``."""

    instrument: InstrumentSettings = section(InstrumentSettings, "which instrument this is")
    zenoh: ZenohSettings = section(
        lambda: ZenohSettings(listen=("tcp/127.0.0.1:7447",)),
        "Zenoh network; the default listens on loopback only",
    )
    watchdog: WatchdogSettings = section(WatchdogSettings)
    loop: LoopSettings = section(LoopSettings)
    gripper: GripperSettings = section(GripperSettings)
    bending: BendingSettings = section(BendingSettings)
