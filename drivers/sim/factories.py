"""Registry factories for the simulated cell: every sim device of a rig shares one `SimWorld`, built from the
rig's cell (drivers.sim.config.Cell) by the first device that needs it."""
from __future__ import annotations

from drivers.config import ArmConfig
from drivers.sim.config import Cell
from drivers.sim.backends import SimArm, SimGripper
from drivers.sim.models.twin import Twin
from drivers.sim.world import SimWorld, Truth


def _ur5e_twin(cell: Cell) -> Twin:
    from drivers.sim.models.ur5e import UR5eTwin
    return UR5eTwin(base_position=tuple(cell.geometry.base_position), tool_length=cell.geometry.tool_length)


def _delta_twin(cell: Cell) -> Twin:
    from drivers.delta.model import geometry_of
    from drivers.sim.models.delta import DeltaTwin
    return DeltaTwin(geometry=geometry_of(cell.robot), base_position=tuple(cell.geometry.base_position))


TWINS = {"ur5e": _ur5e_twin, "delta": _delta_twin}      # robot kind → its twin in the cell


def twin_of(cell: Cell) -> Twin:
    """The robot standing in the cell: its arm model's kind picks the twin (no model: the UR5e)."""
    kind = "ur5e" if cell.robot is None else cell.robot.kind
    if kind not in TWINS:
        raise ValueError(f"no simulated twin of a {kind!r} (known: {', '.join(TWINS)})")
    return TWINS[kind](cell)


def new_world(cell: Cell) -> SimWorld:
    """A SimWorld of the cell, the target placed, the arm at home."""
    sim = cell.sim
    truth = Truth(seed=sim.seed, release_delay_s=sim.release_delay_s, release_jitter_s=sim.release_jitter_s,
                  servo_lag_s=sim.servo_lag_s, grasp_shift_sd_m=sim.grasp_shift_sd_m,
                  grasp_tilt_sd_deg=sim.grasp_tilt_sd_deg, loosened_grip_damping_nms=sim.loosened_grip_damping_nms)
    world = SimWorld(cell.geometry, truth, robot=twin_of(cell), drag_coefficient=cell.drag_coefficient,
                     air_density=cell.air_density, home_q=cell.home_q)
    world.set_target(*cell.target)
    return world


def world_of(context) -> SimWorld:
    """The context's one SimWorld (drivers.registry.Context), made from its cell on first use."""
    if context.world is None:
        if context.cell is None:
            raise ValueError("a simulated device needs the rig's simulated cell (a simulated arm and [sim])")
        context.world = new_world(context.cell)
    return context.world


def open_arm(config: ArmConfig, context) -> SimArm:
    return SimArm(world_of(context), period_s=config.period_s, paced=context.cell.sim.paced, model=config.model())


def open_gripper(config, context) -> SimGripper:
    return SimGripper(world_of(context))
