"""The instrument's kinematic models (paper Sec. III; ``docs/model.md``).

The scissor-linkage gripper, the notched bending flexure and the encoder drive trains.
"""

from flexbridge.common.kinematics.bending import (
    PAPER_FLEXURE,
    BendEstimate,
    BendingGeometry,
    bend_from_extension,
    bend_from_flexion,
    bend_from_tendons,
    extension_displacement_mm,
    flexion_displacement_mm,
)
from flexbridge.common.kinematics.gripper import (
    TABLE_I,
    USABLE_THETA_TOTAL_MAX_RAD,
    GripperGeometry,
    GripperPose,
    GripperPoseArray,
    delta_l_for_theta_total,
    forward,
    forward_array,
    inverse,
    jaw_from_counts,
)
from flexbridge.common.kinematics.transmission import Transmission

__all__ = [
    "PAPER_FLEXURE",
    "TABLE_I",
    "USABLE_THETA_TOTAL_MAX_RAD",
    "BendEstimate",
    "BendingGeometry",
    "GripperGeometry",
    "GripperPose",
    "GripperPoseArray",
    "Transmission",
    "bend_from_extension",
    "bend_from_flexion",
    "bend_from_tendons",
    "delta_l_for_theta_total",
    "extension_displacement_mm",
    "flexion_displacement_mm",
    "forward",
    "forward_array",
    "inverse",
    "jaw_from_counts",
]
