"""The rig file: which devices a cell has, where things are, and the calibration the planner trusts.

A rig is TOML. `throwctl rig show` prints the built-in simulated rig, so a lab starts from a valid file.
Unknown keys and bad values are errors that name the key and what is allowed.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError, field_validator, model_validator

from throwctl.paths import other_than_a_file

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]
# joint limits Ruckig can plan with (0 or negative is an error inside it; a tiny one makes it fail)
_Accel = Annotated[float, Field(ge=0.1, le=100.0)]
_Jerk = Annotated[float, Field(ge=1.0, le=20000.0)]


class RigError(ValueError):
    """A rig file that cannot be used; the message names the key."""


def _numeric(annotation) -> bool:
    """Whether a field holds numbers (float or int, alone or in tuples); StrictBool and strings do not."""
    return annotation in (float, int) or any(_numeric(a) for a in get_args(annotation))


def _not_a_number(v) -> bool:
    return isinstance(v, (bool, str)) or isinstance(v, (list, tuple)) and any(map(_not_a_number, v))


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)   # NaN passes every range check

    @field_validator("*", mode="before")
    @classmethod
    def _numbers_are_numbers(cls, v, info):
        # pydantic takes true as 1.0 and "0.9" as 0.9: `release_delay_s = true` would be a 1 s delay
        if _numeric(cls.model_fields[info.field_name].annotation) and _not_a_number(v):
            raise ValueError("must be a number (not true/false or text)")
        return v


def host_problem(host: str) -> str | None:
    """Why `host` cannot be a UR controller's address as written, or None (whether it resolves and answers is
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


class ArmConfig(_Section):
    type: Literal["ur5e.sim", "ur5e.rtde"] = "ur5e.sim"
    host: str = Field("127.0.0.1", description="controller address (ur5e.rtde)")
    base_position_m: Vec3 = (0.0, 0.0, 0.75)
    home_q_rad: Vec6 = (0.0, -1.9, 1.9, -1.571, -1.571, 0.0)
    tool_length_m: float = Field(0.15, ge=0.0, le=0.5, description="flange → grasp point along tool z")
    period_s: float = Field(0.002, gt=0.0, le=0.02)
    speed_fraction: float = Field(0.9, gt=0.0, le=1.0, description="share of the joint speed limits plans may use")
    max_acceleration_rad_s2: tuple[_Accel, _Accel, _Accel, _Accel, _Accel, _Accel] = (12.0, 12.0, 14.0, 20.0, 20.0,
                                                                                      20.0)
    max_jerk_rad_s3: tuple[_Jerk, _Jerk, _Jerk, _Jerk, _Jerk, _Jerk] = (300.0, 300.0, 300.0, 500.0, 500.0, 500.0)
    missed_deadline_streak: int = Field(10, ge=1, le=100, description="stop the arm after this many control "
                                        "periods in a row were missed (10 = 20 ms without a timely setpoint)")
    servo_lookahead_s: float = Field(0.1, ge=0.03, le=0.2, description="servoJ lookahead (ur5e.rtde)")
    servo_gain: float = Field(300.0, ge=100.0, le=2000.0, description="servoJ gain (ur5e.rtde)")
    upper_range_registers: StrictBool = Field(False, description="use RTDE registers 24-47 (ur5e.rtde)")
    realtime: StrictBool = Field(False, description="run each control loop under SCHED_FIFO when the host permits it "
                           "(throwctl.control.realtime); for a real robot, not a lock-step sim")
    realtime_priority: int = Field(50, ge=2, le=97, description="SCHED_FIFO priority of the control loop")
    realtime_cpu: int = Field(-1, ge=-1, description="pin the control loop to this CPU while it runs (-1: any)")
    realtime_helper_cpu: int = Field(-1, ge=-1, description="pin the driver's I/O threads (ur_rtde's receive "
                                     "threads) to this CPU while a loop runs (-1: realtime_cpu); best a core "
                                     "other than the loop's")

    @field_validator("host")
    @classmethod
    def _an_address(cls, v: str) -> str:
        if why := host_problem(v):
            raise ValueError(why)
        return v


class ThrowConfig(_Section):
    """How throws are shaped: where the release happens and which launch angles the planner may pick."""

    release_points_m: tuple[tuple[float, float], ...] = Field(
        ((0.75, -0.15), (0.75, 0.0)), min_length=1, description="candidate (forward, up) from the base")
    seed_q_rad: Vec6 = Field((0.0, -2.75, -1.4, -0.5, 1.571, 0.0), description="release pose family (IK branch)")
    elevation_range_deg: tuple[float, float] = Field((10.0, 68.0), description="launch angles the planner may pick")
    elevation_step_deg: float = Field(2.0, ge=0.1, le=30.0)
    approach_speed: float = Field(0.7, gt=0.0, le=1.0, description="share of the throw limits for the wind-up move")
    windup_margin: float = Field(1.3, ge=1.0, le=3.0)


    @field_validator("elevation_range_deg")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not -80.0 <= v[0] <= v[1] <= 85.0:
            raise ValueError("must be [low, high] with -80 ≤ low ≤ high ≤ 85")
        return v

    @property
    def elevations_deg(self) -> list[float]:
        lo, hi = self.elevation_range_deg
        n = int((hi - lo) / self.elevation_step_deg + 1e-9)
        return [lo + i * self.elevation_step_deg for i in range(n + 1)]


class GripperConfig(_Section):
    type: Literal["gripper.sim", "gripper.ur_io"] = "gripper.sim"
    output: str = Field("tool:0", description='digital output wired to the gripper: "tool:0", "tool:1" or '
                                              '"standard:0" … "standard:7"')
    open_level: StrictBool = Field(True, description="output level that opens the gripper")

    @field_validator("output")
    @classmethod
    def _known_output(cls, v: str) -> str:
        allowed = [f"tool:{i}" for i in range(2)] + [f"standard:{i}" for i in range(8)]
        if v not in allowed:
            raise ValueError(f"must be one of {', '.join(allowed)}")
        return v


class WorkspaceConfig(_Section):
    floor_z_m: float = 0.0
    min_clearance_m: float = Field(0.15, ge=0.0, description="lowest a TCP/wrist point may go above the floor")
    fence_radius_m: float = Field(1.2, gt=0.0, description="no part of the arm beyond this from the base axis")
    base_keepout_radius_m: float = Field(0.14, ge=0.0, description="TCP keeps out of this cylinder round the base")
    air_density_kg_m3: float = Field(1.2, gt=0.0, le=2.0)


class TargetConfig(_Section):
    position_m: Vec3 = (1.7, 0.0, 0.0)
    normal: Vec3 = (0.0, 0.0, 1.0)
    radius_m: float = Field(0.15, gt=0.0, le=2.0)
    sticky: StrictBool = Field(True, description="the target holds what lands on it (a bin, a magnetic board)")

    @field_validator("normal")
    @classmethod
    def _unit(cls, v: Vec3) -> Vec3:
        n = math.sqrt(sum(c * c for c in v))
        if n < 1e-9:
            raise ValueError("normal must be a non-zero vector")
        return tuple(c / n for c in v)  # type: ignore[return-value]


class ProjectileConfig(_Section):
    shape: Literal["ball", "box"] = Field("ball", description='"ball" (radius_m) or "box" (a flat block, size_m)')
    mass_kg: float = Field(0.057, gt=0.0, le=2.0)
    radius_m: float = Field(0.033, gt=0.0, le=0.2, description="ball: its radius")
    size_m: Vec3 = Field((0.07, 0.045, 0.012), description="box: its edges in any order; gripped across the longest, "
                         "held flat (the shortest along the tool)")
    drag_coefficient: float = Field(0.5, ge=0.0, le=2.0, description="on the ball's cross-section, or on a box's "
                                    "mean projected area (surface / 4)")

    @field_validator("size_m")
    @classmethod
    def _edges(cls, v: Vec3) -> Vec3:
        if not all(0.0 < e <= 0.3 for e in v):
            raise ValueError("each edge must be > 0 and ≤ 0.3 m")
        return v


class CalibrationConfig(_Section):
    """What the planner believes about the cell (measured by `throwctl calibrate …`)."""

    release_delay_s: float = Field(0.030, ge=0.0, le=1.0, description="gripper open command → object free "
                                   "(used when records_dir has no release_delay record for this rig)")
    tracking_lag_s: float = Field(0.034, ge=0.0, le=0.5, description="setpoint → measured motion")
    records_dir: str = Field("calibration/records", min_length=1,
                             description="calibration records (throwctl calibrate …); relative to the working "
                                         "directory")
    use_records: StrictBool = Field(True, description="false: plan with the values above, ignore the records")


class CameraConfig(_Section):
    """The landing camera; the target carries the ArUco layout of drivers.camera.markers."""

    type: Literal["none", "kinect.sim", "kinect.k4a", "camera.uvc"] = "kinect.sim"
    device: str = Field("0", description="camera.uvc: index, /dev/videoN, video file or URL; kinect.k4a: index")
    width: int = Field(1280, ge=64, le=4096)
    height: int = Field(720, ge=48, le=3072)
    fps: float = Field(0.0, ge=0.0, le=240.0, description="0 = the device's default")
    depth: StrictBool = Field(True, description="capture depth too (kinect.*)")
    fovy_deg: float = Field(45.0, gt=1.0, lt=179.0, description="camera.uvc without fx_px: nominal field of view")
    fx_px: float = Field(0.0, ge=0.0, description="camera.uvc intrinsics, px (0 = nominal from fovy_deg)")
    fy_px: float = Field(0.0, ge=0.0)
    cx_px: float = Field(0.0, ge=0.0)
    cy_px: float = Field(0.0, ge=0.0)
    distortion: tuple[float, ...] = Field((0.0, 0.0, 0.0, 0.0, 0.0), description="OpenCV k1 k2 p1 p2 k3")
    frames_after: int = Field(3, ge=2, le=10, description="frames captured after landing")
    frame_gap_s: float = Field(0.05, gt=0.0, le=1.0)
    settle_s: float = Field(0.1, ge=0.0, le=3.0, description="after touch-down (sim) / predicted landing")
    jpeg_quality: int = Field(90, ge=10, le=100)


class SimConfig(_Section):
    """Ground truth of the simulated cell. The planner never reads it."""

    seed: int = Field(0, ge=0, description="the simulation's random seed")
    release_delay_s: float = Field(0.030, ge=0.0, le=1.0)
    release_jitter_s: float = Field(0.002, ge=0.0, le=0.1, description="std of the per-throw release delay")
    servo_lag_s: float = Field(0.034, ge=0.0, le=0.5)
    timestep_s: float = Field(0.0005, gt=0.0, le=0.002)
    paced: StrictBool = Field(False, description="pace the simulation to the wall clock instead of lock-step")


class Rig(_Section):
    name: str = "sim-ur5e"
    arm: ArmConfig = ArmConfig()
    gripper: GripperConfig = GripperConfig()
    throw: ThrowConfig = ThrowConfig()
    workspace: WorkspaceConfig = WorkspaceConfig()
    target: TargetConfig = TargetConfig()
    projectile: ProjectileConfig = ProjectileConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    camera: CameraConfig = CameraConfig()
    sim: SimConfig | None = SimConfig()

    @model_validator(mode="before")
    @classmethod
    def _no_default_camera_on_hardware(cls, data):
        # the built-in camera is simulated: a hardware rig that names no camera has none
        if isinstance(data, dict) and "camera" not in data:
            arm = data.get("arm") or {}
            if isinstance(arm, dict) and not str(arm.get("type", "ur5e.sim")).endswith(".sim"):
                data = {**data, "camera": {"type": "none"}}
        return data

    @model_validator(mode="after")
    def _sim_needs_sim_section(self) -> "Rig":
        if self.arm.type.endswith(".sim") and self.sim is None:
            raise ValueError("a simulated arm needs a [sim] section")
        if self.camera.type == "kinect.sim" and not self.arm.type.endswith(".sim"):
            raise ValueError("camera.type 'kinect.sim' needs a simulated arm (use camera.uvc, kinect.k4a or none)")
        pairs = {"ur5e.sim": "gripper.sim", "ur5e.rtde": "gripper.ur_io"}
        if pairs[self.arm.type] != self.gripper.type:
            raise ValueError(f"gripper.type {self.gripper.type!r} does not work with arm.type {self.arm.type!r} "
                             f"(use {pairs[self.arm.type]!r})")
        return self

    @property
    def simulated(self) -> bool:
        return self.arm.type.endswith(".sim")

    def with_backend(self, backend: str | None, host: str | None = None) -> "Rig":
        """This rig driving the arm through `backend` ("sim" in-process, "rtde" a UR controller at `host`).

        On a UR the simulated camera goes: it would render this process's MuJoCo, not the robot's cell."""
        if backend == "sim":
            arm, gripper = "ur5e.sim", "gripper.sim"
        elif backend == "rtde" or host:
            arm, gripper = "ur5e.rtde", "gripper.ur_io"
        else:
            return self
        camera = self.camera.model_dump()
        if arm != "ur5e.sim" and camera["type"] == "kinect.sim":
            camera["type"] = "none"
        data = self.model_dump()
        data["arm"] |= {"type": arm} | ({"host": host} if host else {})
        data["gripper"]["type"] = gripper
        data["camera"] = camera
        return parse_rig(data, "command line")

    def to_toml(self) -> str:
        """The rig as TOML, each key preceded by what it means (where the schema says)."""
        lines = [f"name = {_toml_value(self.name)}"]
        for section, value in self:
            if not isinstance(value, BaseModel):
                continue
            lines += ["", f"[{section}]"]
            for key, info in type(value).model_fields.items():
                if info.description:
                    lines.append(f"# {info.description}")
                lines.append(f"{key} = {_toml_value(getattr(value, key))}")
        return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def _explain(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "literal_error":
            msg = f"must be one of {e['ctx']['expected']}"
        shown = e["type"] != "missing" and e["loc"]    # a whole-rig error would echo the whole file
        lines.append(f"{key}: {msg} (got {e.get('input')!r})" if shown else f"{key}: {msg}")
    return f"{source}: " + "; ".join(lines)


def parse_rig(data: dict, source: str = "rig") -> Rig:
    try:
        return Rig.model_validate(data)
    except ValidationError as e:
        raise RigError(_explain(e, source)) from None
    except RecursionError:
        raise RigError(f"{source}: nested too deeply to be a rig") from None


def load_rig(path: str | Path | None = None) -> Rig:
    """The rig in `path`, or the built-in simulated rig when no path is given."""
    if path is None:
        return Rig()
    p = Path(path)
    what = other_than_a_file(p)
    if what:
        raise RigError(f"{p}: not a rig file (it is {what})")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8-sig"))       # (a byte-order mark is no error)
    except FileNotFoundError:
        raise RigError(f"{p}: no such rig file") from None
    except UnicodeDecodeError as e:
        raise RigError(f"{p}: not a text (UTF-8) file: byte {e.start} is {e.object[e.start:e.start + 1]!r}") from None
    except OSError as e:
        raise RigError(f"{p}: cannot read the rig file: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise RigError(f"{p}: not valid TOML: {e}") from None
    except RecursionError:
        raise RigError(f"{p}: nested too deeply to be a rig file") from None
    return parse_rig(data, str(p))
