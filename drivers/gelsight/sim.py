"""`gelsight.sim`: a GelSight Mini on a finger of the simulated gripper.

Each frame is the gel under what the held object does to the gripper now (`SimWorld.grip_wrench`: the force
and torque MuJoCo's grip constraint carries, about the grasp point, in the tool frame), turned into a contact on
the pad (drivers/gelsight/gel.py) and drawn as the processed frame (drivers/gelsight/render.py), so the same
OpenCV pipeline reads it as reads a real one.

The pad: the fingers close along the tool's x, the gel on the +x finger faces the object; on the frame, right is
the tool's +y and down its +z (towards the fingertips); the contact is at the frame's centre. The two pads share
the load: each carries half the shear and half the torque about the closing axis (which twists the gel), and
presses with the grip force plus half the load along the closing axis. Moments about axes in the pad's plane
would tilt the pressure across the pad; the elastic model has no kernel for that and they are left out.
"""
from __future__ import annotations

import numpy as np

from drivers.base import Frame, MarkerLayout, Tactile
from drivers.gelsight.gel import Contact, displacement
from drivers.gelsight.render import COLS, HEIGHT, PITCH_PX, ROWS, WIDTH, marker_grid, render


class SimGelSight(Tactile):
    name = "gelsight.sim"

    def __init__(self, world, grip_force_n: float = 5.0, seed: int = 0):
        self.world = world
        self.grip_force_n = float(grip_force_n)
        self.markers = MarkerLayout(ROWS, COLS, PITCH_PX)
        self._grid = marker_grid()
        self._seed = int(seed)
        self._count = 0

    def contact(self, loaded: bool = True) -> Contact | None:
        """The pad's contact now (`loaded` False: the grip's press alone); None when the gripper holds nothing."""
        if not self.world.holding:
            return None
        force, torque = self.world.grip_wrench() if loaded else (np.zeros(3), np.zeros(3))
        return Contact(centre=(WIDTH / 2, HEIGHT / 2), normal_n=max(0.0, self.grip_force_n + force[0] / 2),
                       shear_n=(force[1] / 2, force[2] / 2), torque_nm=torque[0] / 2)

    def marker_positions(self, loaded: bool = True) -> np.ndarray:
        """Where the markers are (rows·cols, 2) px, now or (`loaded` False) in the reference frame: the true
        positions the tracking is tested against."""
        c = self.contact(loaded)
        return self._grid if c is None else self._grid + displacement(self._grid, [c])

    def capture(self) -> Frame:
        return self._frame(self.marker_positions())

    def reference(self) -> Frame:
        """The gel as the grasp alone presses it: the object grasped where it lies, before it is lifted (its
        weight on the table, not on the fingers), which is what a probe measures its marker flow from; with
        nothing grasped, the untouched gel. (The cell has no table to lay the object on: the sensor renders the
        pad under the grip force alone.)"""
        return self._frame(self.marker_positions(loaded=False))

    def _frame(self, markers: np.ndarray) -> Frame:
        self._count += 1
        return Frame(t=self.world.time, color=render(markers, seed=self._seed * 1_000_003 + self._count),
                     index=self._count, meta={"clock": "sim"})


def open_sensor(config, context) -> SimGelSight:
    """Registry factory for `gelsight.sim` (drivers.gelsight.config.SimGelSightConfig; shares the rig's world)."""
    from drivers.sim.factories import world_of
    world = world_of(context)
    return SimGelSight(world, config.grip_force_n, seed=world.truth.seed)
