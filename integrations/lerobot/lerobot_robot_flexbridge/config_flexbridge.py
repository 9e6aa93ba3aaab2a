"""The configurations LeRobot parses from ``--robot.*`` and ``--teleop.*``."""

from __future__ import annotations

import math
from dataclasses import dataclass

from lerobot.robots.config import RobotConfig
from lerobot.teleoperators.config import TeleoperatorConfig

from flexbridge.common.args import CONSOLE_DEFAULT_CONNECT
from flexbridge.common.keys import DEFAULT_INSTRUMENT, DEFAULT_PREFIX
from flexbridge.learning.dataset import ACTION_SOURCES
from flexbridge.learning.policy import Where
from flexbridge.master.actions import DEFAULT_DRIVE_ID, DEFAULT_MAX_AGE_MS

MODES = ("observe", "drive")


@dataclass(kw_only=True)
class _Reach:
    """Where the instrument is (the fields both devices share)."""

    connect: str = CONSOLE_DEFAULT_CONNECT
    """Zenoh endpoints, comma-separated (the slave's, or a router's)."""
    instrument: str = DEFAULT_INSTRUMENT
    prefix: str = DEFAULT_PREFIX
    certs: str | None = None
    """The security profile's certificate folder (flexbridge certs); None: no TLS."""
    identity: str | None = None
    """The observer's certificate, monitor.<name>, with certs."""

    def where(self) -> Where:
        """The flexbridge side of these fields."""
        endpoints = tuple(e.strip() for e in self.connect.split(",") if e.strip())
        if not endpoints:
            raise ValueError("connect: at least one Zenoh endpoint, e.g. tcp/127.0.0.1:7447")
        return Where(endpoints, self.instrument, self.prefix, self.certs, self.identity)


@RobotConfig.register_subclass("flexbridge")
@dataclass(kw_only=True)
class FlexbridgeConfig(_Reach, RobotConfig):
    """The instrument as a LeRobot robot.

    mode observe (the default): the flexbridge master keeps the instrument; this robot only
    watches and never commands. mode drive: this robot is a master of its own (master_id)
    and the actions it is sent move the instrument (flexbridge drive; docs/lerobot.md).
    """

    mode: str = "observe"
    camera: bool = True
    """The synthetic camera (observation.images.instrument), drawn from the joints."""
    grasp_force: bool = True
    """jaw.force in observation.state (the slave's estimate where current is sensed)."""
    master_id: str = DEFAULT_DRIVE_ID
    master_config: str | None = None
    """A master.toml for the drive (network, security, instrument); None: connect above."""
    master_identity: str | None = None
    """The drive's certificate (default master.<master_id>), with certs."""
    max_action_age_ms: float = DEFAULT_MAX_AGE_MS
    """An action older than this is replaced by zeros, deadman released (drive)."""
    wait_s: float = 10.0
    """How long connect waits for the slave's first joint state."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mode not in MODES:
            raise ValueError(f"mode = {self.mode!r}: one of {', '.join(MODES)}")
        if not (math.isfinite(self.max_action_age_ms) and self.max_action_age_ms > 0):
            raise ValueError(f"max_action_age_ms = {self.max_action_age_ms!r}: must be > 0")
        self.where()


@TeleoperatorConfig.register_subclass("flexbridge_master")
@dataclass(kw_only=True)
class FlexbridgeMasterConfig(_Reach, TeleoperatorConfig):
    """What the surgeon's flexbridge master did, as a LeRobot teleoperator (it commands nothing).

    source setpoint (the default): the velocities the slave applied; command: the
    master's command (zero with the deadman released).
    """

    source: str = "setpoint"
    wait_s: float = 10.0

    def __post_init__(self) -> None:
        if self.source not in ACTION_SOURCES:
            raise ValueError(f"source = {self.source!r}: one of {', '.join(ACTION_SOURCES)}")
        self.where()
