"""DartBot's five magnetic darts (the seed paper's Table III) as rigid bodies, and their flight aerodynamics.

A dart is a ball head with a flat magnetic face at its front, a light mesh shaft, and a wider grasped end at its
tail, laid out along its body z axis (head at +z). Table III gives each dart's mass and length; how the mass
splits is not given, so it is decided here: the grasped end and the shaft are light (0.6 g and 10 g/m), the head
holds the rest (2.7–3.4 g). The centre of mass then sits 58–64 mm from the tail, and moves with both mass and
length: what the tactile probe has to tell apart. The body's frame sits at its centre of mass, so the free
joint's velocity is the centre of mass's.

Flight: drag on the dart's two faces of the air stream, evaluated at the centre of pressure (the centroid of its
side silhouette), which lies behind the centre of mass: axial drag on the head's cross-section (Cd 0.5) and
cross-flow drag on the side silhouette (Cd 1.2, a cylinder's). Taken at the centre of pressure's own velocity
(v + ω × r), the cross-flow force both turns the dart into the wind and damps the turning, so a dart released
askew weathervanes (its pitch a damped oscillation, as measured darts do) and a dart released tumbling stays
tumbling for a while. Pure: no MuJoCo here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# number: (mass kg, length m), Table III
TABLE_III = {1: (3.81e-3, 78.66e-3), 2: (4.39e-3, 82.01e-3), 3: (4.06e-3, 80.00e-3), 4: (4.14e-3, 82.00e-3),
             5: (4.53e-3, 83.04e-3)}
HEAD_RADIUS_M = 0.006
SHAFT_RADIUS_M = 0.002
GRIP_RADIUS_M = 0.0035           # the wider grasped end
GRIP_LENGTH_M = 0.015
GRIP_MASS_KG = 0.6e-3
SHAFT_KG_PER_M = 0.010
AXIAL_CD = 0.5                   # on the head's cross-section
CROSS_CD = 1.2                   # on the side silhouette
# The magnetic face holds when it meets the board nearly flush. A 12 mm ball head with a flat magnet face: past
# ~35° from square the ball's curve meets the board instead of the face (and a shaft-first hit never holds).
FACE_TOLERANCE_DEG = 35.0


@dataclass(frozen=True)
class Dart:
    number: int
    mass_kg: float
    length_m: float

    @classmethod
    def of(cls, number: int) -> "Dart":
        if number not in TABLE_III:
            raise ValueError(f"dart {number!r}: the darts are {', '.join(map(str, TABLE_III))} (Table III)")
        return cls(number, *TABLE_III[number])

    # ---------------------------------------------------------------- layout, from the tail (z = 0) forward
    @property
    def shaft_span(self) -> tuple[float, float]:
        return GRIP_LENGTH_M, self.length_m - 2 * HEAD_RADIUS_M

    @property
    def head_z(self) -> float:
        return self.length_m - HEAD_RADIUS_M

    @property
    def parts(self) -> list[tuple[str, float, float, float]]:
        """(name, mass kg, centre z from the tail, half length) of grip, shaft and head (half length = radius)."""
        s0, s1 = self.shaft_span
        shaft_mass = SHAFT_KG_PER_M * (s1 - s0)
        head_mass = self.mass_kg - GRIP_MASS_KG - shaft_mass
        return [("grip", GRIP_MASS_KG, GRIP_LENGTH_M / 2, GRIP_LENGTH_M / 2),
                ("shaft", shaft_mass, (s0 + s1) / 2, (s1 - s0) / 2),
                ("head", head_mass, self.head_z, HEAD_RADIUS_M)]

    @property
    def com_from_tail(self) -> float:
        return sum(m * z for _, m, z, _ in self.parts) / self.mass_kg

    @property
    def side_areas(self) -> list[tuple[float, float]]:
        """(area m², centre z from the tail) of the side silhouette's pieces."""
        (_, _, zg, hg), (_, _, zs, hs), (_, _, zh, _) = self.parts
        return [(2 * GRIP_RADIUS_M * 2 * hg, zg), (2 * SHAFT_RADIUS_M * 2 * hs, zs),
                (math.pi * HEAD_RADIUS_M ** 2, zh)]

    @property
    def side_area_m2(self) -> float:
        return sum(a for a, _ in self.side_areas)

    @property
    def cop_from_tail(self) -> float:
        """The centre of pressure: the side silhouette's centroid."""
        return sum(a * z for a, z in self.side_areas) / self.side_area_m2

    @property
    def front_area_m2(self) -> float:
        return math.pi * HEAD_RADIUS_M ** 2

    @property
    def head_offset(self) -> float:
        """Head centre ahead of the centre of mass, along the body z."""
        return self.head_z - self.com_from_tail

    def geoms_xml(self) -> str:
        """The dart's geoms in its body frame (origin at the centre of mass, head along +z); the head is the
        geom named `projectile` (what touches down), the others `projectile_shaft` and `projectile_grip`."""
        c = self.com_from_tail
        (_, mg, zg, hg), (_, ms, zs, hs), (_, mh, zh, _) = self.parts
        common = 'contype="2" conaffinity="1" condim="3" friction="0.8 0.01 0.001"'
        return (f'<geom name="projectile" type="sphere" size="{HEAD_RADIUS_M}" pos="0 0 {zh - c:.9g}" '
                f'mass="{mh:.9g}" {common} rgba="0.8 0.9 0.1 1"/>'
                f'<geom name="projectile_shaft" type="cylinder" size="{SHAFT_RADIUS_M} {hs:.9g}" '
                f'pos="0 0 {zs - c:.9g}" mass="{ms:.9g}" {common} rgba="0.3 0.3 0.35 1"/>'
                f'<geom name="projectile_grip" type="cylinder" size="{GRIP_RADIUS_M} {hg:.9g}" '
                f'pos="0 0 {zg - c:.9g}" mass="{mg:.9g}" {common} rgba="0.2 0.2 0.25 1"/>')


def aero_wrench(dart: Dart, rot: np.ndarray, v: np.ndarray, w: np.ndarray, air_density: float):
    """Force and torque (world, about the centre of mass) of the air on `dart` at attitude `rot` (body → world)
    moving at v with angular velocity w (both world)."""
    axis = rot[:, 2]
    r = axis * (dart.cop_from_tail - dart.com_from_tail)          # centre of mass → centre of pressure
    u = v + np.cross(w, r)
    ua = float(axis @ u)
    un = u - ua * axis
    half_rho = 0.5 * air_density
    force = (-half_rho * AXIAL_CD * dart.front_area_m2 * abs(ua) * ua) * axis \
        - (half_rho * CROSS_CD * dart.side_area_m2 * math.sqrt(float(un @ un))) * un
    return force, np.cross(r, force)


def face_angle_deg(rot: np.ndarray, surface_normal) -> float:
    """The angle between the dart's heading (body +z) and the way into the surface (−normal): 0 flush."""
    c = -float(rot[:, 2] @ np.asarray(surface_normal, float))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))
