"""The teleoperator ``flexbridge_master``: what the surgeon's flexbridge master did."""

from __future__ import annotations

from typing import Any

from lerobot.teleoperators.teleoperator import Teleoperator

from flexbridge.learning.policy import Observer, PolicyLinkError, action_features
from lerobot_robot_flexbridge.config_flexbridge import FlexbridgeMasterConfig


class FlexbridgeMaster(Teleoperator):
    """The master keeps the instrument (deadman, ownership, watchdog); this only reads it."""

    config_class = FlexbridgeMasterConfig
    name = "flexbridge_master"

    def __init__(self, config: FlexbridgeMasterConfig) -> None:
        super().__init__(config)
        self.config = config
        self.observer = Observer(config.where(), camera=False, force=False)

    @property
    def action_features(self) -> dict[str, Any]:
        return action_features()

    @property
    def feedback_features(self) -> dict[str, Any]:
        return {}

    @property
    def is_connected(self) -> bool:
        return self.observer.is_open

    def connect(self, calibrate: bool = True) -> None:
        try:
            self.observer.open(self.config.wait_s)
        except PolicyLinkError as e:
            raise ConnectionError(str(e)) from None

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_action(self) -> dict[str, Any]:
        """The applied velocities (source setpoint) or the master's command, now."""
        if self.config.source == "command":
            return self.observer.commanded()
        return self.observer.applied()

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        pass  # the surgeon's feedback is the master's own

    def disconnect(self) -> None:
        self.observer.close()
