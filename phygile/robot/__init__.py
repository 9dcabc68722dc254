"""The Unitree G1 (29 DoF) robot: model building, named joint/body sets, mirror map, kinematics."""

from phygile.robot.g1 import (
    FOOT_CONTACT_BODIES,
    G1,
    HAND_CONTACT_POINTS,
    JOINT_NAMES,
    NUM_DOF,
    RIC_POINTS,
    VEL_POINTS,
    G1Config,
    default_mjcf_path,
)

__all__ = [
    "FOOT_CONTACT_BODIES",
    "G1",
    "HAND_CONTACT_POINTS",
    "JOINT_NAMES",
    "NUM_DOF",
    "RIC_POINTS",
    "VEL_POINTS",
    "G1Config",
    "default_mjcf_path",
]
