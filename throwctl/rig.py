"""The rig file: which devices a cell has, where things are, and the calibration the planner trusts.

A rig is TOML. `throwctl rig show` prints a built-in simulated rig (`--cell ur5e`, the default, or `--cell
delta`), so a lab starts from a valid file. Unknown keys and bad values are errors that name the key and what
is allowed. What a section leaves out comes from the built-in cell of the arm's robot kind (`CELLS`): a delta's
rig file that names only its arm gets the delta's simulated truth and calibration, not the UR5e's.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from functools import partial
from typing import Annotated, Literal

from pydantic import (BaseModel, BeforeValidator, Field, SerializeAsAny, StrictBool, ValidationError, create_model,
                      field_validator, model_validator)

from drivers import registry
from drivers.camera.config import CameraConfig
from drivers.config import ArmConfig, DeviceConfig, GripperConfig, Section, SensorConfig, host_problem
from drivers.registry import DeviceSet
from drivers.sim.config import Cell, SimConfig, sim_defaults
from drivers.sim.models.cell import CellGeometry
from drivers.sim.models.dart import AXIAL_CD, HEAD_RADIUS_M, TABLE_III, Dart
from drivers.ur5e.config import OutputGripperConfig, UR5eArmConfig
from throwctl.paths import other_than_a_file

__all__ = ["CELLS", "NAMED_CELLS", "Rig", "RigError", "host_problem", "load_rig", "parse_rig"]

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]
_Section = Section


class RigError(ValueError):
    """A rig file that cannot be used; the message names the key."""


class ThrowConfig(_Section):
    """How throws are shaped: where the release happens and which launch angles the planner may pick."""

    release_points_m: tuple[tuple[float, float], ...] = Field(
        ((0.75, -0.15), (0.75, 0.0)), min_length=1, description="candidate (forward, up) from the base")
    seed_q_rad: Vec6 = Field((0.0, -2.75, -1.4, -0.5, 1.571, 0.0), description="release pose family (IK branch)")
    elevation_range_deg: tuple[float, float] = Field((10.0, 68.0), description="launch angles the planner may pick")
    elevation_step_deg: float = Field(2.0, ge=0.1, le=30.0)
    approach_speed: float = Field(0.7, gt=0.0, le=1.0, description="share of the throw limits for the wind-up move")
    windup_margin: float = Field(1.3, ge=1.0, le=3.0)
    release_window_ms: tuple[float, float] = Field(
        (-30.0, 70.0), description="how early and late the gripper may open against the plan, for a robust map's "
                                   "windows (throwctl robust-map)")
    robust_map: str | None = Field(None, description="a robust map file (throwctl robust-map): throws ride its "
                                                     "release windows")

    @field_validator("release_window_ms")
    @classmethod
    def _around_zero(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not (-200.0 <= v[0] <= 0.0 <= v[1] <= 200.0 and v[1] - v[0] >= 10.0):
            raise ValueError("must be [early, late] ms with -200 ≤ early ≤ 0 ≤ late ≤ 200, at least 10 ms apart")
        return v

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


# The built-in base throw (throwctl.plan.dart_throw): an overhand swing in the plane of joint 1 at 0.078 rad (the
# board's centre seen past the shoulder's 13 cm offset), the wrist's x along the hinge the loosened dart pivots on.
# From the wound-up first waypoint (hand behind the shoulder) the seven lie on a gentle curve in joint space up,
# over and forward to the last, where the arm has braked. Found on the simulated cell by a cross-entropy search
# over such curves (end points, a bend, the release time; tools/search_base_throw.py) scoring darts 1 and 2
# landing near the board's centre with the release up to 4 ms off and sticking face first 20 ms off, so that
# the gripper's jitter hardly moves the landing (~1.7 mm per ms at the window's centre); what it gives every
# dart over the release window: docs/dartbot.md.
DART_WAYPOINTS: tuple[Vec6, ...] = (
    (0.078, -0.7203, 0.9508, -0.9297, 1.5708, 0.0),
    (0.078, -1.1, 0.6731, -0.9672, 1.5708, 0.0),
    (0.078, -1.4435, 0.3851, -0.9863, 1.5708, 0.0),
    (0.078, -1.7509, 0.0867, -0.9869, 1.5708, 0.0),
    (0.078, -2.0221, -0.2221, -0.9689, 1.5708, 0.0),
    (0.078, -2.2571, -0.5413, -0.9325, 1.5708, 0.0),
    (0.078, -2.456, -0.8708, -0.8776, 1.5708, 0.0),
)


class DartThrowConfig(_Section):
    """DartBot's base throw (a UR5e's): seven joint waypoints passed at the joint speed, the corners rounded; a
    policy turns joint 1 by ψ and chooses the release time (throwctl.plan.dart_throw)."""

    waypoints_rad: tuple[Vec6, Vec6, Vec6, Vec6, Vec6, Vec6, Vec6] = Field(
        DART_WAYPOINTS, description="the path's seven joint positions (rad), joint 1 at ψ = 0")
    joint_speed_rad_s: float = Field(3.14, gt=0.0, le=math.pi, description="the pace of the path (the paper's "
                                     "3.14 rad/s)")
    settle_s: float = Field(0.458, ge=0.0, le=2.0, description="at the first waypoint with the grip loosened, before "
                            "the path starts: the dart pivots to hang (the release time counts from the loosening)")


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
    shape: Literal["ball", "box", "dart"] = Field("ball", description='"ball" (radius_m), "box" (a flat block, '
                                                 'size_m) or "dart" (one of DartBot\'s five, dart)')
    mass_kg: float = Field(0.057, gt=0.0, le=2.0, description="a dart's is its own (Table III)")
    radius_m: float = Field(0.033, gt=0.0, le=0.2, description="ball: its radius (a dart: its head's)")
    size_m: Vec3 = Field((0.07, 0.045, 0.012), description="box: its edges in any order; gripped across the longest, "
                         "held flat (the shortest along the tool)")
    drag_coefficient: float = Field(0.5, ge=0.0, le=2.0, description="on the ball's cross-section, or on a box's "
                                    "mean projected area (surface / 4); a dart's: head first, on its head's")
    dart: int = Field(1, ge=1, le=5, description="dart: which of the paper's Table III (1-5: 3.81-4.53 g, "
                      "78.7-83.0 mm)")
    dart_hold_deg: float = Field(143.0, ge=0.0, le=180.0, description="dart: its heading in the gripper, in the "
                                 "tool's y-z plane from +z towards -y (143: along the release velocity of a throw "
                                 "at the 1.7 m board)")

    @model_validator(mode="before")
    @classmethod
    def _a_dart_is_its_own(cls, data):
        """A dart's mass, head radius and head-first drag are the dart's: filled in, and a different value given
        for one of them is refused by name."""
        if not isinstance(data, dict) or data.get("shape") != "dart":
            return data
        dart = Dart.of(data.get("dart", 1)) if data.get("dart", 1) in TABLE_III else None
        if dart is None:
            return data                     # the field's own range check names it
        own = {"mass_kg": dart.mass_kg, "radius_m": HEAD_RADIUS_M, "drag_coefficient": AXIAL_CD}
        for key, value in own.items():
            if key in data and not math.isclose(float(data[key]), value, rel_tol=1e-9):
                raise ValueError(f"{key} = {data[key]!r}: dart {dart.number}'s is {value:.6g}, its own; leave "
                                 f"{key} out")
        return {**data, **own}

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


DEVICE_SECTIONS = {"arm": "arm", "gripper": "gripper", "camera": "sensor"}   # rig section → registry kind
DEFAULT_TYPE = {"arm": "ur5e.sim", "gripper": "gripper.sim", "sensor": "kinect.sim"}   # the built-in cell's


def _device(kind: str, v):
    """A device section validated into its backend's config class (the registry's, by its `type`)."""
    if isinstance(v, DeviceConfig) or not isinstance(v, dict):
        return v                      # a config already, or not a table: the field's own type says what is wrong
    name = v.get("type", DEFAULT_TYPE.get(kind))
    if name not in registry.types(kind):
        # validated as a type that must be one of the known ones, so the error names the key and the choices
        known = create_model("Type", type=(Literal[tuple(registry.types(kind))], ...))
        known.model_validate({"type": name})
    return registry.config_class(kind, name).model_validate(v)


# The built-in cells, by robot kind: what a rig of that kind has where its file is silent (the UR5e's is the
# Rig's own defaults). The delta's: a vacuum cup (35 ms ± 2 ms) and a drive 14 ms behind its references (what
# EGM's 20 Hz low-pass, one 4 ms cycle and the drive add up to: the emulator's measured 14.2 ms), both
# the simulated truth and what the planner believes until calibrated; its throws are the seed deck's Cartesian
# ones, shaped by the planner (no [throw] section, which shapes a serial arm's release candidates).
CELLS: dict[str, dict] = {
    "ur5e": {},
    "delta": {"name": "sim-delta", "arm": {"type": "delta.sim"}, "throw": None, "dart_throw": None,
              "sim": sim_defaults("delta").model_dump(), "target": {"position_m": (1.1, 0.0, 0.0)},
              "calibration": {"release_delay_s": 0.035, "tracking_lag_s": 0.014}},
}


# The rigs `--cell` names: each robot kind's built-in cell, and DartBot's (seed 001): the UR5e with a GelSight on a
# finger and a dart in its loosened grip, allowed the joints' full 180°/s (the paper's 3.14 rad/s), a magnetic board of 15 cm radius 1.7 m out with its centre at a
# dartboard's 1.73 m. No landing camera: the board says where a dart stuck (the simulation's contact), and a
# dart is too thin for the landing detector's blob.
NAMED_CELLS: dict[str, dict] = {
    **CELLS,
    "dartbot": {"name": "sim-dartbot", "arm": {"speed_fraction": 1.0}, "projectile": {"shape": "dart", "dart": 1},
                "gripper": {"loosen_at_start": True}, "camera": {"type": "none"},
                "sensors": {"gel": {"type": "gelsight.sim"}},
                "target": {"position_m": (1.7, 0.0, 1.73), "normal": (-1.0, 0.0, 0.0), "radius_m": 0.15,
                           "sticky": True}},
}


def _kind_of(data: dict) -> str:
    arm = data.get("arm")
    arm_type = arm.type if isinstance(arm, ArmConfig) else arm.get("type") if isinstance(arm, dict) else None
    return registry.robot_kind(arm_type) if isinstance(arm_type, str) else "ur5e"


class Rig(_Section):
    name: str = "sim-ur5e"
    arm: SerializeAsAny[ArmConfig] = UR5eArmConfig()
    gripper: SerializeAsAny[GripperConfig] = OutputGripperConfig()
    throw: ThrowConfig | None = ThrowConfig()
    dart_throw: DartThrowConfig | None = DartThrowConfig()
    workspace: WorkspaceConfig = WorkspaceConfig()
    target: TargetConfig = TargetConfig()
    projectile: ProjectileConfig = ProjectileConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    camera: SerializeAsAny[SensorConfig] = CameraConfig()       # the landing camera (the sensor named "camera")
    sensors: dict[str, Annotated[SerializeAsAny[SensorConfig], BeforeValidator(partial(_device, "sensor"))]] = Field(
        {}, description="more sensors, by name: [sensors.NAME] type = …")
    sim: SimConfig | None = SimConfig()

    @field_validator("arm", "gripper", "camera", mode="before")
    @classmethod
    def _by_type(cls, v, info):
        return _device(DEVICE_SECTIONS[info.field_name], v)

    @field_validator("sensors", mode="before")
    @classmethod
    def _sensors_by_type(cls, v):
        if not isinstance(v, dict):
            return v
        for name in v:
            if name == "camera" or not re.fullmatch(r"[a-z][a-z0-9_]{0,31}", str(name)):
                raise ValueError(f"{name!r}: a sensor's name is lower case letters, digits and _ (up to 32), "
                                 f"and not 'camera' (that is the [camera] section)")
        return v

    @model_validator(mode="before")
    @classmethod
    def _cell_of_its_kind(cls, data):
        """Sections the file leaves out, and keys a [sim], [calibration] or [target] leaves out, from its kind's
        cell."""
        if not isinstance(data, dict):
            return data
        kind = _kind_of(data)
        cell = CELLS.get(kind, {})
        if kind != "ur5e" and data.get("throw") is not None:
            raise ValueError(f"[throw] shapes a serial arm's release candidates; a {kind}'s throws are planned "
                             "without it: remove the section")
        if kind != "ur5e" and data.get("dart_throw") is not None:
            raise ValueError(f"[dart_throw] is a UR5e's joint path; a {kind} has no DartBot throw: remove the "
                             "section")
        out = {**{k: v for k, v in cell.items() if k != "arm"}, **data}
        for section in ("sim", "calibration", "target"):
            if isinstance(data.get(section), dict) and isinstance(cell.get(section), dict):
                out[section] = {**cell[section], **data[section]}
        return out

    @model_validator(mode="before")
    @classmethod
    def _no_default_camera_on_hardware(cls, data):
        # the built-in camera is simulated: a hardware rig that names no camera has none
        if isinstance(data, dict) and "camera" not in data:
            arm = data.get("arm") or {}
            arm_type = arm.type if isinstance(arm, ArmConfig) else arm.get("type") if isinstance(arm, dict) else None
            if arm_type in registry.types("arm") and not registry.backend("arm", arm_type).simulated:
                data = {**data, "camera": {"type": "none"}}
        return data

    @model_validator(mode="after")
    def _devices_fit_together(self) -> "Rig":
        if self.simulated and self.sim is None:
            raise ValueError("a simulated arm needs a [sim] section")
        if self.throw is None and registry.robot_kind(self.arm.type) == "ur5e":
            raise ValueError("a UR5e's throws need the [throw] section")
        arm = self.arm.type
        if not registry.works_with(self.gripper.type, arm):
            fits = [g for g in registry.types("gripper") if registry.works_with(g, arm)]
            raise ValueError(f"gripper.type {self.gripper.type!r} does not work with arm.type {arm!r} "
                             f"(use {' or '.join(map(repr, fits))})")
        for where, sensor in [("camera", self.camera)] + [(f"sensors.{n}", c) for n, c in self.sensors.items()]:
            if registry.backend("sensor", sensor.type).simulated and not self.simulated:
                real = [t for t in registry.types("sensor") if not registry.backend("sensor", t).simulated]
                raise ValueError(f"{where}.type {sensor.type!r} needs a simulated arm (use {', '.join(real)})")
        dof = self.arm.model().dof
        if len(self.arm.home_q_rad) != dof:
            raise ValueError(f"arm.home_q_rad: {len(self.arm.home_q_rad)} values for a {dof}-joint arm")
        return self

    @property
    def simulated(self) -> bool:
        return registry.backend("arm", self.arm.type).simulated

    def with_backend(self, backend: str | None, host: str | None = None) -> "Rig":
        """This rig driving the same robot through `backend` ("sim" in-process, "rtde" a UR controller at
        `host`): its arm's type of that transport, a gripper that works with it.

        On a real robot the simulated sensors go: they would render this process's MuJoCo, not the robot's
        cell."""
        robot = registry.robot_kind(self.arm.type)
        own = [t for t in registry.types("arm") if registry.robot_kind(t) == robot]
        if backend is None and host:           # an address: the robot's controller, over its real transport
            backend = next((registry.backend("arm", t).transport for t in own
                            if not registry.backend("arm", t).simulated), None)
        if backend is None:
            return self
        arms = [t for t in own if registry.backend("arm", t).transport == backend]
        if not arms:
            raise RigError(f"--backend {backend}: arm {self.arm.type!r} has no such backend")
        arm = arms[0]
        data = self.model_dump()
        data["arm"] |= {"type": arm} | ({"host": host} if host else {})
        if not registry.works_with(self.gripper.type, arm):
            gripper = next(g for g in registry.types("gripper") if registry.works_with(g, arm))
            keys = registry.config_class("gripper", gripper).model_fields      # what the other gripper has too
            data["gripper"] = {k: v for k, v in data["gripper"].items() if k in keys} | {"type": gripper}
        if registry.backend("arm", arm).simulated and data.get("sim") is None:
            data["sim"] = sim_defaults(robot).model_dump()   # a real cell, simulated: its kind's simulated truth
        if not registry.backend("arm", arm).simulated:
            if registry.backend("sensor", self.camera.type).simulated:
                data["camera"] = {**data["camera"], "type": "none"}
            data["sensors"] = {n: c for n, c in data["sensors"].items()
                               if not registry.backend("sensor", c["type"]).simulated}
        return parse_rig(data, "command line")

    def cell(self) -> Cell | None:
        """The simulated cell this rig describes (what its simulated devices share), None on hardware."""
        if not self.simulated:
            return None
        a, w, p, t = self.arm, self.workspace, self.projectile, self.target
        geometry = CellGeometry(base_position=tuple(a.base_position_m), tool_length=a.tool_length_m,
                                floor_z=w.floor_z_m, projectile_radius=p.radius_m, projectile_mass=p.mass_kg,
                                timestep=self.sim.timestep_s, projectile_shape=p.shape,
                                projectile_size=tuple(p.size_m), dart=p.dart, dart_hold_deg=p.dart_hold_deg)
        true_drag = p.drag_coefficient if self.sim.drag_coefficient is None else self.sim.drag_coefficient
        return Cell(geometry=geometry, sim=self.sim, drag_coefficient=true_drag,
                    air_density=w.air_density_kg_m3, home_q=tuple(a.home_q_rad),
                    target=(t.position_m, t.normal, t.radius_m, t.sticky), robot=a.model())

    def device_set(self) -> DeviceSet:
        """What to open for this rig: its devices' configs and, simulated, the cell they share."""
        return DeviceSet(arm=self.arm, gripper=self.gripper, sensors={"camera": self.camera, **self.sensors},
                         cell=self.cell())

    def to_toml(self) -> str:
        """The rig as TOML, each key preceded by what it means (where the schema says)."""
        lines = [f"name = {_toml_value(self.name)}"]
        tables = [(name, value) for name, value in self if isinstance(value, BaseModel)]
        tables += [(f"sensors.{name}", value) for name, value in self.sensors.items()]
        while tables:
            section, value = tables.pop(0)
            lines += ["", f"[{section}]"]
            inner = []
            for key, info in type(value).model_fields.items():
                v = getattr(value, key)
                if isinstance(v, BaseModel):          # a table of its own, after this one's keys
                    inner.append((f"{section}.{key}", v))
                    continue
                if info.description:
                    lines.append(f"# {info.description}")
                lines.append(f"# {key} = (not set)" if v is None else f"{key} = {_toml_value(v)}")   # TOML has no null
            tables[:0] = inner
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


def load_rig(path: str | Path | None = None, cell: str | None = None) -> Rig:
    """The rig in `path`, or the built-in simulated cell `cell` (one of NAMED_CELLS; default the UR5e's) when no
    path is given."""
    if path is not None and cell is not None:
        raise RigError(f"--rig {path} and --cell {cell}: a rig file or a built-in cell, not both")
    if path is None:
        if cell is not None and cell not in NAMED_CELLS:
            raise RigError(f"--cell {cell}: no such built-in cell (choose from {', '.join(NAMED_CELLS)})")
        return parse_rig(NAMED_CELLS[cell or "ur5e"], f"the built-in {cell or 'ur5e'} cell")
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
