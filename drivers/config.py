"""What a device's section of the rig file may say: strict, typed, and naming the key when it is wrong.

Each backend has a config class (in its driver package, registered in drivers/registry.py by type name); the
rig file's sections are validated into them and a backend's factory gets its own config object. The base
classes here hold what every arm, gripper or sensor section has; a robot's arm config adds what only that
robot has (its joints' home pose and limits are its own length: six for a UR5e, three for a delta).
"""
from __future__ import annotations

import re
from typing import get_args

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator, model_validator

Vec3 = tuple[float, float, float]


def _numeric(annotation) -> bool:
    """Whether a field holds numbers (float or int, alone or in tuples); StrictBool and strings do not."""
    return annotation in (float, int) or any(_numeric(a) for a in get_args(annotation))


def _not_a_number(v) -> bool:
    return isinstance(v, (bool, str)) or isinstance(v, (list, tuple)) and any(map(_not_a_number, v))


class Section(BaseModel):
    """A rig file section: unknown keys, NaN and infinities are errors (NaN passes every range check)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _numbers_are_numbers(cls, v, info):
        # pydantic takes true as 1.0 and "0.9" as 0.9: `release_delay_s = true` would be a 1 s delay
        if _numeric(cls.model_fields[info.field_name].annotation) and _not_a_number(v):
            raise ValueError("must be a number (not true/false or text)")
        return v


def host_problem(host: str) -> str | None:
    """Why `host` cannot be a controller's address as written, or None (whether it resolves and answers is
    `throwctl doctor`'s reach check)."""
    if not host.strip():
        return "no address given (the controller's: Settings → System → Network on the pendant)"
    if host.startswith("[") or re.fullmatch(r"[^:]+:\d+", host):
        return f"{host!r}: give the address alone, without brackets or a port (the controller's ports are fixed)"
    try:
        host.encode("idna")
    except UnicodeError:
        return f"{host!r} is not a host name or an IP address"
    return None


class DeviceConfig(Section):
    type: str                      # the backend's type name (drivers.registry.BACKENDS)


class ArmConfig(DeviceConfig):
    """What every arm section has: where it stands, its tool, its control rate, what plans may use of it, and how
    its control loop is scheduled. A robot's config adds its joint-sized keys and its RobotModel (`model()`)."""

    base_position_m: Vec3 = (0.0, 0.0, 0.75)
    tool_length_m: float = Field(0.15, ge=0.0, le=0.5, description="flange → grasp point along tool z")
    period_s: float = Field(0.002, gt=0.0, le=0.02)
    speed_fraction: float = Field(0.9, gt=0.0, le=1.0, description="share of the joint speed limits plans may use")
    missed_deadline_streak: int = Field(10, ge=1, le=100, description="stop the arm after this many control "
                                        "periods in a row were missed (10 = 20 ms without a timely setpoint)")
    realtime: StrictBool = Field(False, description="run each control loop under SCHED_FIFO when the host permits it "
                                 "(throwctl.control.realtime); for a real robot, not a lock-step sim")
    realtime_priority: int = Field(50, ge=2, le=97, description="SCHED_FIFO priority of the control loop")
    realtime_cpu: int = Field(-1, ge=-1, description="pin the control loop to this CPU while it runs (-1: any)")
    realtime_helper_cpu: int = Field(-1, ge=-1, description="pin the driver's I/O threads (ur_rtde's client) to "
                                     "this CPU while a loop runs (-1: a CPU other than realtime_cpu where there "
                                     "is one)")

    home_q_rad: tuple[float, ...]

    def model(self):
        """The arm's RobotModel (drivers.base), as its driver will declare it."""
        raise NotImplementedError


class GripperConfig(DeviceConfig):
    loosen_at_start: StrictBool = Field(False, description="ease the grip at the throw's start so the object "
                                        "pivots in the fingers (a dart, as DartBot throws it); gripper.sim only: "
                                        "the others only open and close")

    @model_validator(mode="after")
    def _loosens_only_in_simulation(self):
        if self.loosen_at_start and self.type != "gripper.sim":
            raise ValueError(f"loosen_at_start: {self.type} only opens and closes (gripper.sim can loosen)")
        return self


class SensorConfig(DeviceConfig):
    pass
