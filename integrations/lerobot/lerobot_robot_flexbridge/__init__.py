"""LeRobot's view of flexbridge: the robot ``flexbridge``, the teleoperator ``flexbridge_master``.

LeRobot imports this module by the distribution's name (``register_third_party_plugins``);
importing it registers both configurations. ``docs/lerobot.md`` tells the whole story.
"""

from lerobot_robot_flexbridge.config_flexbridge import FlexbridgeConfig, FlexbridgeMasterConfig
from lerobot_robot_flexbridge.robot import Flexbridge
from lerobot_robot_flexbridge.teleoperator import FlexbridgeMaster

__all__ = ["Flexbridge", "FlexbridgeConfig", "FlexbridgeMaster", "FlexbridgeMasterConfig"]
