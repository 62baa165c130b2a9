"""The simulated cell's rig sections: `[sim]`, its ground truth (the planner never reads it), and `Cell`, what
the one SimWorld of a simulated rig is built from (the rig assembles it from its arm, workspace, projectile,
target and [sim] sections, so the simulated backends get their cell, not the rig)."""
from __future__ import annotations

from dataclasses import dataclass

from pydantic import Field, StrictBool

from drivers.config import Section
from drivers.sim.models.cell import CellGeometry


class SimConfig(Section):
    """Ground truth of the simulated cell. The planner never reads it."""

    seed: int = Field(0, ge=0, description="the simulation's random seed")
    release_delay_s: float = Field(0.030, ge=0.0, le=1.0)
    release_jitter_s: float = Field(0.002, ge=0.0, le=0.1, description="std of the per-throw release delay")
    servo_lag_s: float = Field(0.034, ge=0.0, le=0.5)
    timestep_s: float = Field(0.0005, gt=0.0, le=0.002)
    paced: StrictBool = Field(False, description="pace the simulation to the wall clock instead of lock-step")


@dataclass(frozen=True)
class Cell:
    geometry: CellGeometry
    sim: SimConfig
    drag_coefficient: float
    air_density: float
    home_q: tuple[float, ...]
    target: tuple[tuple[float, float, float], tuple[float, float, float], float, bool]   # position, normal, r, sticky
