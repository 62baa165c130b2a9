"""The UR5e as a RobotModel: UR's DH table and limits (spec.py), mounted at `base_position`, the TCP
`tool_length` along the flange's z. /tf names its frames base (DH frame 0) → shoulder → … → wrist_3 (the
flange) → tcp."""
from __future__ import annotations

from drivers.base import RobotModel
from drivers.serial_model import serial_arm
from drivers.ur5e import spec

JOINT_NAMES = ("base", "shoulder", "elbow", "wrist_1", "wrist_2", "wrist_3")
FRAMES = ("base", "shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3", "tcp")


def ur5e(base_position=(0.0, 0.0, 0.0), tool_length: float = 0.15) -> RobotModel:
    limits = spec.limits()
    return serial_arm("ur5e", list(zip(spec.DH_D, spec.DH_A, spec.DH_ALPHA)), limits.lower, limits.upper,
                      limits.velocity, limits.torque, base_position=base_position, tool_length=tool_length,
                      joint_names=JOINT_NAMES, frames=FRAMES)
