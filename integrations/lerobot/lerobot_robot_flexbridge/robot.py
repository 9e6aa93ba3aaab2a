"""The robot ``flexbridge``: observations from the slave; in drive mode, actions to it."""

from __future__ import annotations

from typing import Any

from lerobot.robots.robot import Robot

from flexbridge.learning.policy import (
    DriveLink,
    DriveSettings,
    Observer,
    PolicyLinkError,
    action_features,
    action_vector,
    observation_features,
)
from lerobot_robot_flexbridge.config_flexbridge import FlexbridgeConfig


class Flexbridge(Robot):
    """The flexbridge instrument. Velocity actions; joint, jaw and camera observations."""

    config_class = FlexbridgeConfig
    name = "flexbridge"

    def __init__(self, config: FlexbridgeConfig) -> None:
        super().__init__(config)
        self.config = config
        self.cameras: dict[str, Any] = {}  # the camera is drawn here, not a LeRobot camera
        self.observer = Observer(config.where(), camera=config.camera, force=config.grasp_force)
        self.drive: DriveLink | None = None
        if config.mode == "drive":
            self.drive = DriveLink(
                config.where(),
                DriveSettings(
                    master_id=config.master_id,
                    max_age_ms=config.max_action_age_ms,
                    config=config.master_config,
                    certs=config.certs,
                    identity=config.master_identity,
                ),
            )

    @property
    def observation_features(self) -> dict[str, Any]:
        return observation_features(camera=self.config.camera, force=self.config.grasp_force)

    @property
    def action_features(self) -> dict[str, Any]:
        return action_features()

    @property
    def is_connected(self) -> bool:
        return self.observer.is_open and (self.drive is None or self.drive.running)

    def connect(self, calibrate: bool = True) -> None:
        try:
            self.observer.open(self.config.wait_s)
            if self.drive is not None:
                self.drive.start()
        except PolicyLinkError as e:
            self.observer.close()
            raise ConnectionError(str(e)) from None

    @property
    def is_calibrated(self) -> bool:
        return True  # the slave homes its own joints

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict[str, Any]:
        if self.drive is not None and not self.drive.running:
            raise ConnectionError(f"the drive ended: {self.drive.ended}")
        try:
            return self.observer.observation()
        except PolicyLinkError as e:
            raise ConnectionError(str(e)) from None

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """Drive: hand the velocities to the drive and return them. Observe: send nothing."""
        try:
            velocity = action_vector(action)
        except PolicyLinkError as e:
            raise ValueError(str(e)) from None
        sent = dict(zip(self.action_features, velocity, strict=True))
        if self.drive is None:
            return sent  # observe: the master commands; this is what it was shown
        try:
            self.drive.send(velocity)
        except PolicyLinkError as e:
            raise ConnectionError(str(e)) from None
        return sent

    def disconnect(self) -> None:
        if self.drive is not None:
            self.drive.stop()
        self.observer.close()
