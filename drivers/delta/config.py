"""The delta's rig sections: its arm, simulated (`delta.sim`) or over ABB EGM (`delta.egm`), in one section so a
rig changes backend by its type alone, and the vacuum gripper fired from the EGM packet (`gripper.egm`; in a
simulated cell the gripper is `gripper.sim`). Pydantic only: importing this costs no SDK.

The geometry is the rig's: link lengths, joint range, envelope (drivers.delta.kinematics.DeltaGeometry); the
built-in one is the IRB 360-1/1130 class. `home_q_rad` is the arm's rest pose, three upper-arm angles (four with
the rotation axis); the default puts the TCP 1.0 m below the base on its axis.
"""
from __future__ import annotations

from typing import Literal

from pydantic import Field, StrictBool, field_validator, model_validator

from drivers.config import ArmConfig, GripperConfig, Section, Vec3, host_problem


class DeltaGeometryConfig(Section):
    """`[arm.geometry]`: the delta's links and limits (metres, radians); see DeltaGeometry."""

    base_radius: float = Field(0.200, gt=0.0, le=2.0)
    upper_arm: float = Field(0.350, gt=0.0, le=2.0)
    forearm: float = Field(0.800, gt=0.0, le=3.0)
    platform_radius: float = Field(0.045, ge=0.0, le=1.0)
    joint_lower: float = Field(-0.805, ge=-3.14, le=3.14)
    joint_upper: float = Field(1.745, ge=-3.14, le=3.14)
    tcp_offset: float = Field(0.050, ge=0.0, le=0.5, description="TCP below the platform centre")
    rotation_axis: StrictBool = Field(False, description="the optional 4th axis (TCP rotation about z)")
    max_tcp_speed: float = Field(10.0, gt=0.0, le=20.0)
    max_tcp_accel: float = Field(100.0, gt=0.0, le=200.0)
    max_cond: float = Field(10.0, ge=2.0, le=100.0, description="refuse poses where cond(J) exceeds this")

    def build(self):
        from drivers.delta.kinematics import DeltaGeometry
        return DeltaGeometry(**self.model_dump())


class DeltaArmConfig(ArmConfig):
    type: Literal["delta.sim", "delta.egm"] = "delta.sim"
    base_position_m: Vec3 = (0.0, 0.0, 2.0)      # the base frame (motor plane, z up); the TCP hangs below
    tool_length_m: float = Field(0.0, ge=0.0, le=0.0, description="unused: a delta's TCP offset is geometry's")
    period_s: float = Field(0.004, gt=0.0, le=0.02, description="EGM's 250 Hz")
    # On by default for a delta: EGM takes the reply to each datagram only until the next one leaves (one
    # period), and a reply that misses it moves the arm late. The emulator's throws with the client under normal
    # scheduling on a busy 2-core machine landed 0.01–48 cm off (2–28 missed cycles), under SCHED_FIFO within
    # 0.1 mm. Applied to delta.egm only (a simulation never runs real-time), and only where permitted.
    realtime: StrictBool = Field(True, description="run each control loop under SCHED_FIFO when the host permits "
                                 "it (throwctl.control.realtime); for the real robot, not the simulation")
    home_q_rad: tuple[float, ...] = (0.8141, 0.8141, 0.8141)
    geometry: DeltaGeometryConfig = DeltaGeometryConfig()
    arm_speed_rad_s: float = Field(30.0, gt=0.0, le=100.0, description="upper-arm speed limit")
    host: str = Field("127.0.0.1", description="controller address, for RWS (delta.egm)")
    rws_port: int = Field(80, ge=1, le=65535, description="the controller's RWS port (delta.egm)")
    egm_port: int = Field(6510, ge=1, le=65535, description="this PC's UDP port the controller sends EGM to "
                                                           "(its UCdevice; delta.egm)")
    egm_listen: str = Field("127.0.0.1", description="address this PC receives EGM on (delta.egm): the "
                                                     "interface facing the controller; never all of them by default")
    rws_user: str = Field("Default User", description="RWS user (delta.egm)")
    rws_password: str = Field("robotics", description="RWS password (delta.egm)")

    @field_validator("host", "egm_listen")
    @classmethod
    def _an_address(cls, v: str) -> str:
        if why := host_problem(v):
            raise ValueError(why)
        return v

    @model_validator(mode="after")
    def _home_has_every_joint(self):
        n = 4 if self.geometry.rotation_axis else 3
        if len(self.home_q_rad) != n:
            raise ValueError(f"home_q_rad: a delta {'with' if n == 4 else 'without'} the rotation axis has {n} "
                             f"joints, got {len(self.home_q_rad)} values")
        return self

    def model(self):
        from drivers.delta.model import delta
        return delta(base_position=self.base_position_m, geometry=self.geometry.build(),
                     arm_speed=self.arm_speed_rad_s)


class EgmGripperConfig(GripperConfig):
    type: Literal["gripper.egm"] = "gripper.egm"
    open_level: StrictBool = Field(True, description="digVal that opens (releases) the vacuum cup")
