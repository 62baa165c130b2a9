"""Registry factories for the simulated cell: every sim device of a rig shares one `SimWorld`."""
from __future__ import annotations

from drivers.sim.backends import SimArm, SimGripper
from drivers.sim.models.cell import CellGeometry
from drivers.sim.world import SimWorld, Truth


def world_for(rig: dict, shared: dict) -> SimWorld:
    if "world" not in shared:
        arm, sim, proj, ws, tgt = rig["arm"], rig["sim"], rig["projectile"], rig["workspace"], rig["target"]
        geometry = CellGeometry(base_position=tuple(arm["base_position_m"]), tool_length=arm["tool_length_m"],
                                floor_z=ws["floor_z_m"], projectile_radius=proj["radius_m"],
                                projectile_mass=proj["mass_kg"], timestep=sim["timestep_s"],
                                projectile_shape=proj["shape"], projectile_size=tuple(proj["size_m"]))
        truth = Truth(seed=sim["seed"], release_delay_s=sim["release_delay_s"],
                      release_jitter_s=sim["release_jitter_s"], servo_lag_s=sim["servo_lag_s"])
        world = SimWorld(geometry, truth, drag_coefficient=proj["drag_coefficient"],
                         air_density=ws["air_density_kg_m3"], home_q=arm["home_q_rad"])
        world.set_target(tgt["position_m"], tgt["normal"], tgt["radius_m"], tgt["sticky"])
        shared["world"] = world
    return shared["world"]


def open_arm(section: dict, rig: dict, shared: dict) -> SimArm:
    return SimArm(world_for(rig, shared), period_s=section["period_s"], paced=rig["sim"]["paced"])


def open_gripper(section: dict, rig: dict, shared: dict) -> SimGripper:
    return SimGripper(world_for(rig, shared))
