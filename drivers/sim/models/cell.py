"""The simulated throwing cell as MJCF: floor, the robot (its twin's bodies, models/twin.py), projectile, and
the target. Everything here is the same whichever robot stands in the cell.

The projectile is a ball, a flat box or one of DartBot's darts (`CellGeometry.projectile_shape`); the box sits
in the gripper with its longest edge across the fingers and its shortest along the tool (see
`CellGeometry.box_half_size`), a dart by its grasped end, heading `dart_hold_deg` from the tool's z in its y-z
plane (models/dart.py).

The target is a mocap body (a disc on a backing plate) so it can be moved between throws: a bin on the floor
or a board on a wall. The projectile collides only with the floor and the plate, never with the arm, so a
release is decided by the weld alone.

The plate's top face carries four ArUco markers (`drivers.camera.markers.DEFAULT_LAYOUT`, painted by a
visual-only geom `target_markers` just above the plate and below the disc), and the target body carries the
landing camera `landing_cam` (1280×720, fovy 45°). The camera rides with the target: wherever `set_target`
puts a bin or a board, the camera sees it from the same place in the target frame, 1.0 m to the target's −y side
and 1.2 m out along the normal (1.56 m away, ~5.6 px/cm), looking at the centre. For a floor bin that is
beside and above the bin; for a wall board (target x = world up) it stands in front of the board, off to the
side, away from the plane the arm throws in. Image up is the target's +x (world up on a board).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.sim.models.dart import HEAD_RADIUS_M, Dart
from drivers.sim.models.twin import Twin

PLATE_HALF_SIZE_M = 0.6
PLATE_HALF_THICKNESS_M = 0.01
MARKERS_HALF_THICKNESS_M = 0.0002        # the marker skin: top 0.4 mm above the plate, under the disc (1 mm)
LANDING_CAM_POS_M = (0.0, -1.0, 1.2)     # in the target frame
LANDING_CAM_FOVY_DEG = 45.0
LANDING_CAM_SIZE_PX = (1280, 720)


@dataclass(frozen=True)
class CellGeometry:
    base_position: tuple[float, float, float]          # the robot's base frame in the world (where its twin stands)
    tool_length: float             # a serial arm's flange → grasp point (a delta's TCP offset is in its geometry)
    floor_z: float
    projectile_radius: float
    projectile_mass: float
    timestep: float
    projectile_shape: str = "ball"                     # "ball" (projectile_radius), "box" (projectile_size), "dart"
    projectile_size: tuple[float, float, float] = (0.07, 0.045, 0.012)   # box edges, any order
    dart: int = 1                                      # which of Table III's darts (models/dart.py)
    dart_hold_deg: float = 143.0                       # its heading in the tool's y-z plane, from +z towards -y

    @property
    def dart_model(self) -> Dart | None:
        return Dart.of(self.dart) if self.projectile_shape == "dart" else None

    @property
    def box_half_size(self) -> tuple[float, float, float]:
        """The box's half edges in its body (= tool) frame: longest across the fingers (x), shortest along the
        tool (z). A parallel gripper pinches a flat block by its ends and holds it flat; the arm's swing turns
        the tool mostly about its x axis, so the block spins mostly about its longest edge, its axis of least
        inertia, a stable spin (about the middle axis it would tumble); the rest of the tool's angular velocity
        (base and wrists, ~15 %) tilts it as well."""
        a, b, c = sorted((float(e) for e in self.projectile_size), reverse=True)
        return a / 2, b / 2, c / 2

    @property
    def drag_area(self) -> float:
        """Reference area of the drag coefficient: a ball's cross-section; for a box the mean projected area over
        all orientations, surface / 4 (Cauchy: exact for any convex body), since it turns in flight."""
        if self.projectile_shape == "box":
            a, b, c = self.box_half_size
            return 2.0 * (a * b + a * c + b * c)          # (8ab + 8ac + 8bc) / 4 in half edges
        if self.projectile_shape == "dart":
            return self.dart_model.front_area_m2           # head first (its own aerodynamics: models/dart.py)
        return float(np.pi * self.projectile_radius ** 2)

    def contact_distance(self, normal_in_body) -> float:
        """How far the object's centre is from a plane it touches, the plane's normal given in the body frame
        (the box's support distance; a ball's radius)."""
        if self.projectile_shape == "box":
            return float(np.abs(np.asarray(normal_in_body, float)) @ np.array(self.box_half_size))
        if self.projectile_shape == "dart":
            return HEAD_RADIUS_M                            # a dart lands where its head touches
        return self.projectile_radius

    def projectile_geom_xml(self) -> str:
        if self.projectile_shape == "dart":
            return self.dart_model.geoms_xml()
        if self.projectile_shape == "box":
            size, kind = " ".join(f"{h:.9g}" for h in self.box_half_size), "box"
        else:
            size, kind = f"{self.projectile_radius}", "sphere"
        return (f'<geom name="projectile" type="{kind}" size="{size}" mass="{self.projectile_mass}" contype="2" '
                f'conaffinity="1" condim="3" friction="0.8 0.01 0.001" rgba="0.8 0.9 0.1 1"/>')


def quat_z_to(normal) -> np.ndarray:
    """Unit quaternion (w, x, y, z) turning +z onto `normal`."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ n)
    if c < -1 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, n)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


def landing_cam_xyaxes(pos=LANDING_CAM_POS_M) -> str:
    """MuJoCo camera axes (x right, y up, looking along -z) from `pos` at the target centre, image up = +x."""
    z = np.asarray(pos, float) / np.linalg.norm(pos)          # MuJoCo camera z points back, out of the scene
    up = np.array([1.0, 0.0, 0.0])
    y = up - (up @ z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return " ".join(f"{v:.9g}" for v in (*x, *y))


def cell_xml(g: CellGeometry, robot: Twin) -> str:
    """The cell with `robot` standing in it (its base at g.base_position)."""
    from drivers.camera.markers import DEFAULT_LAYOUT, plate_texture_png
    texture = plate_texture_png(DEFAULT_LAYOUT)
    cam = " ".join(f"{v:.9g}" for v in LANDING_CAM_POS_M)
    bx, by, bz = g.base_position
    return f"""
<mujoco model="throwctl-cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{g.timestep}" integrator="implicitfast"/>
  <visual><global offwidth="1280" offheight="720"/><quality shadowsize="2048"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512" rgb1="0.82 0.82 0.8" rgb2="0.7 0.7 0.68"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <texture name="target_markers" type="2d" file="{texture}"/>
    <material name="target_markers" texture="target_markers"/>
  </asset>
  <worldbody>
    <light pos="1 0 4" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <light pos="-1 -2 3" dir="0.3 0.6 -1" diffuse="0.4 0.4 0.4"/>
    <geom name="floor" type="plane" size="10 10 0.1" pos="0 0 {g.floor_z}" material="floor"
          contype="1" conaffinity="1" solref="0.005 0.5"/>
    {robot.worldbody_xml(g.floor_z)}
    <body name="target" mocap="true" pos="1.7 0 {g.floor_z}">
      <geom name="target_plate" type="box" size="{PLATE_HALF_SIZE_M} {PLATE_HALF_SIZE_M} {PLATE_HALF_THICKNESS_M}"
            pos="0 0 {-PLATE_HALF_THICKNESS_M}" contype="1" conaffinity="1" rgba="0.95 0.95 0.92 1" solref="0.005 0.5"/>
      <geom name="target_disc" type="cylinder" size="0.15 0.0005" pos="0 0 0.0005" contype="0" conaffinity="0"
            rgba="0.85 0.15 0.15 1"/>
      <geom name="target_markers" type="box" size="{PLATE_HALF_SIZE_M} {PLATE_HALF_SIZE_M} {MARKERS_HALF_THICKNESS_M}"
            pos="0 0 {MARKERS_HALF_THICKNESS_M}" contype="0" conaffinity="0" mass="0" material="target_markers"/>
      <camera name="landing_cam" mode="fixed" pos="{cam}" xyaxes="{landing_cam_xyaxes()}"
              fovy="{LANDING_CAM_FOVY_DEG}"/>
    </body>
    <body name="projectile" pos="{bx} {by} {bz + 1.0}">
      <freejoint name="projectile"/>
      {g.projectile_geom_xml()}
    </body>
  </worldbody>
  <equality>
    <weld name="grip" body1="tool" body2="projectile" relpose="0 0 {robot.tcp_in_tool} 1 0 0 0" solref="0.002 1"/>
    <weld name="stick" body1="target" body2="projectile" relpose="0 0 0 1 0 0 0" active="false" solref="0.002 1"/>
    <connect name="pivot_a" body1="tool" body2="projectile" anchor="0 0 0" active="false" solref="0.002 1"/>
    <connect name="pivot_b" body1="tool" body2="projectile" anchor="0 0 0" active="false" solref="0.002 1"/>
    {robot.equality_xml(g.timestep)}
  </equality>
  {robot.actuators_xml()}
</mujoco>
"""
