"""The simulated cell's rig sections: `[sim]`, its ground truth (the planner never reads it), and `Cell`, what
the one SimWorld of a simulated rig is built from (the rig assembles it from its arm, workspace, projectile,
target and [sim] sections, so the simulated backends get their cell, not the rig).

The truth depends on the robot's kind: its gripper and its drives are different hardware. `SimConfig`'s
defaults are the UR5e cell's; `sim_defaults(kind)` gives a kind's (a delta's vacuum cup frees the object
35 ms ± 2 ms after the command, a two-finger gripper on the UR5e 30 ms ± 2 ms; a delta under EGM follows its
references ~14 ms behind (EGM's 20 Hz low-pass, a cycle and the drive), servoJ ~34 ms)."""
from __future__ import annotations

from dataclasses import dataclass

from pydantic import Field, StrictBool

from drivers.base import RobotModel
from drivers.config import Section
from drivers.sim.models.cell import CellGeometry


class SimConfig(Section):
    """Ground truth of the simulated cell. The planner never reads it."""

    seed: int = Field(0, ge=0, description="the simulation's random seed")
    release_delay_s: float = Field(0.030, ge=0.0, le=1.0)
    release_jitter_s: float = Field(0.002, ge=0.0, le=0.1, description="std of the per-throw release delay")
    servo_lag_s: float = Field(0.034, ge=0.0, le=0.5)
    timestep_s: float = Field(0.001, gt=0.0, le=0.002, description="physics step (s)")
    grasp_shift_sd_m: float = Field(0.002, ge=0.0, le=0.01, description="a dart: std of where along its shaft it is "
                                    "grasped, per throw (the hidden variable the tactile probe reveals)")
    grasp_tilt_sd_deg: float = Field(1.5, ge=0.0, le=10.0, description="a dart: std of its tilt in the fingers, "
                                     "per throw")
    loosened_grip_damping_nms: float = Field(2e-3, ge=0.0, le=0.1, description="a loosened grip (gripper.sim's "
                                             "loosen): the fingers' viscous friction on the pivoting object, N·m·s/rad")
    drag_coefficient: float | None = Field(None, ge=0.0, le=2.0, description="the object's true drag coefficient, "
                                           "when it is not what [projectile] says (a light object the planner's "
                                           "drag model gets wrong); not set: the projectile's")
    paced: StrictBool = Field(False, description="pace the simulation to the wall clock instead of lock-step")


# each kind's truth where it differs from SimConfig's defaults
SIM_DEFAULTS: dict[str, dict] = {
    "ur5e": {},
    "delta": {"release_delay_s": 0.035, "release_jitter_s": 0.002, "servo_lag_s": 0.014, "timestep_s": 0.0005},
}


def sim_defaults(kind: str) -> SimConfig:
    """The [sim] section a cell of this robot kind starts from."""
    if kind not in SIM_DEFAULTS:
        raise ValueError(f"no simulated cell for robot kind {kind!r} (known: {', '.join(SIM_DEFAULTS)})")
    return SimConfig(**SIM_DEFAULTS[kind])


@dataclass(frozen=True)
class Cell:
    geometry: CellGeometry
    sim: SimConfig
    drag_coefficient: float
    air_density: float
    home_q: tuple[float, ...]
    target: tuple[tuple[float, float, float], tuple[float, float, float], float, bool]   # position, normal, r, sticky
    robot: RobotModel | None = None      # the arm's model, which picks the robot's twin; None: the UR5e
