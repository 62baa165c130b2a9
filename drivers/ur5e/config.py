"""The UR5e's rig sections: its arm (simulated, `ur5e.sim`, or over RTDE, `ur5e.rtde`: one section, so a rig
changes backend by its type alone) and a gripper on one digital output (`gripper.ur_io`, and its simulated
double `gripper.sim`). Pydantic only: importing this costs no SDK."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, StrictBool, field_validator

from drivers.config import ArmConfig, GripperConfig, host_problem

Vec6 = tuple[float, float, float, float, float, float]
# joint limits Ruckig can plan with (0 or negative is an error inside it; a tiny one makes it fail)
_Accel = Annotated[float, Field(ge=0.1, le=100.0)]
_Jerk = Annotated[float, Field(ge=1.0, le=20000.0)]


class UR5eArmConfig(ArmConfig):
    type: Literal["ur5e.sim", "ur5e.rtde"] = "ur5e.sim"
    host: str = Field("127.0.0.1", description="controller address (ur5e.rtde)")
    home_q_rad: Vec6 = (0.0, -1.9, 1.9, -1.571, -1.571, 0.0)
    max_acceleration_rad_s2: tuple[_Accel, _Accel, _Accel, _Accel, _Accel, _Accel] = (12.0, 12.0, 14.0, 20.0, 20.0,
                                                                                      20.0)
    max_jerk_rad_s3: tuple[_Jerk, _Jerk, _Jerk, _Jerk, _Jerk, _Jerk] = (300.0, 300.0, 300.0, 500.0, 500.0, 500.0)
    servo_lookahead_s: float = Field(0.1, ge=0.03, le=0.2, description="servoJ lookahead (ur5e.rtde)")
    servo_gain: float = Field(300.0, ge=100.0, le=2000.0, description="servoJ gain (ur5e.rtde)")
    upper_range_registers: StrictBool = Field(False, description="use RTDE registers 24-47 (ur5e.rtde)")

    @field_validator("host")
    @classmethod
    def _an_address(cls, v: str) -> str:
        if why := host_problem(v):
            raise ValueError(why)
        return v

    def model(self):
        from drivers.ur5e.model import ur5e
        return ur5e(base_position=self.base_position_m, tool_length=self.tool_length_m)


OUTPUTS = tuple(f"tool:{i}" for i in range(2)) + tuple(f"standard:{i}" for i in range(8))


class OutputGripperConfig(GripperConfig):
    type: Literal["gripper.sim", "gripper.ur_io"] = "gripper.sim"
    output: str = Field("tool:0", description='digital output wired to the gripper: "tool:0", "tool:1" or '
                                              '"standard:0" … "standard:7"')
    open_level: StrictBool = Field(True, description="output level that opens the gripper")

    @field_validator("output")
    @classmethod
    def _known_output(cls, v: str) -> str:
        if v not in OUTPUTS:
            raise ValueError(f"must be one of {', '.join(OUTPUTS)}")
        return v
