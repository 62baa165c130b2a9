"""Ballistic flight of a ball (or a flat box, as a point mass) with quadratic air drag, and the release-velocity
solver.

Drag law (the same one the MuJoCo model integrates): a = -g e_z - drag_k * |v| * v.

Both drag and gravity lie in the vertical plane spanned by the velocity and e_z, so a flight
never leaves the vertical plane of its release velocity. `fly` therefore integrates a 2-D state
(distance u along the fixed horizontal heading, height z) with plain-float RK4 on a coarse step:
numpy call overhead would dominate on a 4-element state, and the planner budget is 1 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

G = 9.81  # m/s^2, along -z (world frame, z up)

# RK4 step. Gravity alone is integrated exactly by RK4 (the solution is a quadratic in t); only
# the drag term leaves an error: at 100 ms it is < 10 um in landing for speeds <= 8 m/s,
# drag_k <= 0.05 1/m and flights <= 1.5 s (tests/unit/test_flight.py checks <= 0.2 mm).
STEP_S = 0.1


@dataclass(frozen=True)
class Projectile:
    """The thrown object as the flight model sees it: a point mass with quadratic drag that touches down when
    its centre is `radius_m` from the plane (a ball's radius; for a box see `box`)."""

    mass_kg: float
    radius_m: float
    drag_coefficient: float
    air_density_kg_m3: float = 1.2
    drag_area_m2: float | None = None   # reference area of drag_coefficient; None: the ball's pi r^2

    @classmethod
    def box(cls, mass_kg: float, size_m: Sequence[float], drag_coefficient: float,
            air_density_kg_m3: float = 1.2) -> "Projectile":
        """A flat block gripped across its longest edge and held flat, as the simulated cell holds it.

        Drag area: the mean projected area over all orientations, surface / 4 (Cauchy's formula, exact for a
        convex body), since the block turns in flight. Touch-down distance (the centre's distance from the plane
        at first contact): the swing spins the block mostly about its longest edge (the grip axis), but the
        rest of the tool's angular velocity tumbles it too, and the plan does not predict its attitude at
        contact. That distance lies between half the thickness (flat) and half the diagonal (on a corner); the
        plan takes the middle of that range, which halves the worst case: +-(diagonal/2 - thickness/2)/2 in
        height (24 +- 18 mm for a 70 x 45 x 12 mm block), moving the landing by that times the cotangent of the
        arrival angle (~0.4 on a floor bin, 1-1.7 on the wall board).
        """
        long_, mid, thin = sorted((float(e) for e in size_m), reverse=True)
        surface = 2.0 * (long_ * mid + long_ * thin + mid * thin)
        touch = (thin + math.sqrt(long_ * long_ + mid * mid + thin * thin)) / 4.0
        return cls(mass_kg=mass_kg, radius_m=touch, drag_coefficient=drag_coefficient,
                   air_density_kg_m3=air_density_kg_m3, drag_area_m2=surface / 4.0)

    @property
    def area_m2(self) -> float:
        return math.pi * self.radius_m**2 if self.drag_area_m2 is None else self.drag_area_m2

    @property
    def drag_k(self) -> float:
        """1/m, such that a_drag = -drag_k * |v| * v."""
        return 0.5 * self.air_density_kg_m3 * self.drag_coefficient * self.area_m2 / self.mass_kg


@dataclass(frozen=True)
class Plane:
    """Target plane; `normal` points to the side the projectile comes from (normalised here)."""

    point: np.ndarray
    normal: np.ndarray

    def __post_init__(self) -> None:
        point = np.asarray(self.point, dtype=float).reshape(3)
        normal = np.asarray(self.normal, dtype=float).reshape(3)
        norm = float(np.linalg.norm(normal))
        if not norm > 0.0:
            raise ValueError("plane normal must be non-zero")
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "normal", normal / norm)
        # plain-float copies for fly's scalar inner loop (numpy element access is slow)
        object.__setattr__(self, "_point_f", tuple(point.tolist()))
        object.__setattr__(self, "_normal_f", tuple((normal / norm).tolist()))


@dataclass(frozen=True)
class Flight:
    landing: np.ndarray  # (3,) sphere centre at touch-down, projected onto the plane
    time_s: float  # release -> touch-down
    velocity: np.ndarray  # (3,) at touch-down
    apex_z: float  # highest centre height on the way


@dataclass(frozen=True)
class ReleaseVelocity:
    velocity: np.ndarray  # (3,)
    speed: float
    elevation_rad: float
    flight: Flight


def _rk4(u, z, vu, vz, h, k, g):
    """One RK4 step of the planar drag flight; returns the new (u, z, vu, vz)."""
    s1 = math.sqrt(vu * vu + vz * vz)
    au1 = -k * s1 * vu
    az1 = -k * s1 * vz - g
    vu2 = vu + 0.5 * h * au1
    vz2 = vz + 0.5 * h * az1
    s2 = math.sqrt(vu2 * vu2 + vz2 * vz2)
    au2 = -k * s2 * vu2
    az2 = -k * s2 * vz2 - g
    vu3 = vu + 0.5 * h * au2
    vz3 = vz + 0.5 * h * az2
    s3 = math.sqrt(vu3 * vu3 + vz3 * vz3)
    au3 = -k * s3 * vu3
    az3 = -k * s3 * vz3 - g
    vu4 = vu + h * au3
    vz4 = vz + h * az3
    s4 = math.sqrt(vu4 * vu4 + vz4 * vz4)
    au4 = -k * s4 * vu4
    az4 = -k * s4 * vz4 - g
    h6 = h / 6.0
    return (
        u + h6 * (vu + 2.0 * (vu2 + vu3) + vu4),
        z + h6 * (vz + 2.0 * (vz2 + vz3) + vz4),
        vu + h6 * (au1 + 2.0 * (au2 + au3) + au4),
        vz + h6 * (az1 + 2.0 * (az2 + az3) + az4),
    )


def _hermite(th, y0, m0, y1, m1):
    """Cubic Hermite on a step at fraction th, from end values y and end slopes m (per step)."""
    t2 = th * th
    t3 = t2 * th
    return ((2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + th) * m0
            + (3 * t2 - 2 * t3) * y1 + (t3 - t2) * m1)


def _hermite_max(y0, r0, y1, r1, h):
    """(fraction, value) of the maximum of the cubic Hermite through (y0, rate r0 > 0) and
    (y1, rate r1 <= 0) over a step h."""
    m0, m1 = h * r0, h * r1
    # The derivative in the step fraction is a th^2 + b th + c; its root with negative slope
    # is (-b - disc) / 2a, written as 2c / (disc - b) to stay well conditioned when a -> 0.
    a = 6 * (y0 - y1) + 3 * (m0 + m1)
    b = 6 * (y1 - y0) - 4 * m0 - 2 * m1
    disc = math.sqrt(max(b * b - 4 * a * m0, 0.0))
    th = 2 * m0 / (disc - b) if disc - b > 0.0 else 1.0
    th = min(max(th, 0.0), 1.0)
    return th, _hermite(th, y0, m0, y1, m1)


def _hermite_root(lo, d0, r0, d1, r1, h):
    """Fraction in [lo, 1] where the cubic Hermite of the gap (d, rate r at the step ends) falls
    through zero, given it is > 0 at lo and d1 <= 0. Safeguarded Newton: the cubic carries the
    step's own accuracy (error ~ h^4), far better than a chord."""
    m0, m1 = h * r0, h * r1
    hi = 1.0
    f_lo = _hermite(lo, d0, m0, d1, m1)
    th = lo + (hi - lo) * f_lo / (f_lo - d1)
    for _ in range(12):
        f = _hermite(th, d0, m0, d1, m1)
        if f > 0.0:
            lo = th
        else:
            hi = th
        t2 = th * th
        df = (6 * t2 - 6 * th) * (d0 - d1) + (3 * t2 - 4 * th + 1) * m0 + (3 * t2 - 2 * th) * m1
        if df < 0.0:
            step = f / df
            if abs(step) < 1e-12:
                return th - step
            nxt = th - step
            th = nxt if lo <= nxt <= hi else 0.5 * (lo + hi)
        else:
            th = 0.5 * (lo + hi)
    return th


def _fly(x0, y0, z0, vx, vy, vz, k, r, nx, ny, nz, px, py, pz, g, max_time, h):
    """Scalar core of `fly`: (centre x, y, z, time, vx, vy, vz, apex_z) at touch-down, or None."""
    # Fixed horizontal heading (drag is along v, gravity vertical: the heading never turns).
    vu = math.hypot(vx, vy)
    ex, ey = (vx / vu, vy / vu) if vu > 0.0 else (1.0, 0.0)
    cu = ex * nx + ey * ny  # d(gap)/du
    # State relative to release: u along the heading, z as height offset.
    u = z = 0.0
    d_rel = (x0 - px) * nx + (y0 - py) * ny + (z0 - pz) * nz - r  # gap to touch-down distance
    d = d_rel
    dd = cu * vu + nz * vz  # rate of the gap

    apex = z0
    t = 0.0
    half, sixth = 0.5 * h, h / 6.0
    sqrt = math.sqrt
    for _ in range(int(math.ceil(max_time / h))):
        # The gap rate obeys dd' = -k|v| dd - g nz, so its sign is sticky: with nz <= 0 a
        # non-negative rate stays so (never approaches again); with nz >= 0 a non-positive one
        # stays so, and once past the surface (d < 0) the ball only goes deeper.
        if (nz <= 0.0 and dd >= 0.0) or (nz >= 0.0 and dd <= 0.0 and d < 0.0):
            return None
        # One RK4 step, _rk4's arithmetic written out: the call would cost a fifth of the step.
        s1 = sqrt(vu * vu + vz * vz)
        au1 = -k * s1 * vu
        az1 = -k * s1 * vz - g
        vu2 = vu + half * au1
        vz2 = vz + half * az1
        s2 = sqrt(vu2 * vu2 + vz2 * vz2)
        au2 = -k * s2 * vu2
        az2 = -k * s2 * vz2 - g
        vu3 = vu + half * au2
        vz3 = vz + half * az2
        s3 = sqrt(vu3 * vu3 + vz3 * vz3)
        au3 = -k * s3 * vu3
        az3 = -k * s3 * vz3 - g
        vu4 = vu + h * au3
        vz4 = vz + h * az3
        s4 = sqrt(vu4 * vu4 + vz4 * vz4)
        au4 = -k * s4 * vu4
        az4 = -k * s4 * vz4 - g
        u1 = u + sixth * (vu + 2.0 * (vu2 + vu3) + vu4)
        z1 = z + sixth * (vz + 2.0 * (vz2 + vz3) + vz4)
        vu1 = vu + sixth * (au1 + 2.0 * (au2 + au3) + au4)
        vz1 = vz + sixth * (az1 + 2.0 * (az2 + az3) + az4)
        d1 = d_rel + cu * u1 + nz * z1
        dd1 = cu * vu1 + nz * vz1
        lo = -1.0  # step fraction where the gap is last known positive, if it falls in here
        if d1 <= 0.0:
            if dd > 0.0 >= dd1:  # gap peaks inside the step: a graze may clear the surface
                th_max, d_max = _hermite_max(d, dd, d1, dd1, h)
                if d_max > 0.0:
                    lo = th_max
            elif d > 0.0:
                lo = 0.0
        if lo >= 0.0:
            # Touch-down inside this step: locate it on the Hermite cubic of the gap, redo the
            # partial step with RK4 from the step start, then a Newton nudge onto the surface.
            tau = _hermite_root(lo, d, dd, d1, dd1, h) * h
            ut, zt, vut, vzt = _rk4(u, z, vu, vz, tau, k, g)
            rate = cu * vut + nz * vzt
            if rate < 0.0:
                dt = -(d_rel + cu * ut + nz * zt) / rate
                ut += vut * dt
                zt += vzt * dt
                speed = math.sqrt(vut * vut + vzt * vzt)
                vut -= k * speed * vut * dt
                vzt -= (k * speed * vzt + g) * dt
                tau += dt
            if t + tau > max_time:
                return None
            if vz > 0.0 >= vzt:
                apex = max(apex, z0 + _hermite_max(z, vz, zt, vzt, tau)[1])
            elif vzt > 0.0:
                apex = max(apex, z0 + zt)
            return (x0 + ut * ex, y0 + ut * ey, z0 + zt, t + tau, vut * ex, vut * ey, vzt, apex)
        if vz > 0.0 >= vz1:
            apex = max(apex, z0 + _hermite_max(z, vz, z1, vz1, h)[1])
        u, z, vu, vz, d, dd = u1, z1, vu1, vz1, d1, dd1
        t += h
    return None


def fly(p0, v0, projectile: Projectile, plane: Plane, g: float = G, max_time: float = 5.0,
        *, step_s: float = STEP_S) -> Flight | None:
    """Flight from release (p0, v0) to touch-down on `plane`, or None if none within max_time.

    Touch-down is the first instant, moving towards the plane, at which the sphere centre is at
    signed distance radius_m from it. Crossings from behind (moving away) are ignored, so a ball
    thrown from below a basket's plane rises through it and counts only when it comes down.
    """
    x0, y0, z0 = p0.tolist() if isinstance(p0, np.ndarray) else map(float, p0)
    vx, vy, vz = v0.tolist() if isinstance(v0, np.ndarray) else map(float, v0)
    nx, ny, nz = plane._normal_f
    px, py, pz = plane._point_f
    hit = _fly(x0, y0, z0, vx, vy, vz, projectile.drag_k, projectile.radius_m,
               nx, ny, nz, px, py, pz, g, max_time, step_s)
    if hit is None:
        return None
    cx, cy, cz, t, wx, wy, wz, apex = hit
    dist = (cx - px) * nx + (cy - py) * ny + (cz - pz) * nz  # = radius, up to rounding
    return Flight(landing=np.array([cx - dist * nx, cy - dist * ny, cz - dist * nz]),
                  time_s=t, velocity=np.array([wx, wy, wz]), apex_z=apex)


def solve_velocity(p0, target, plane: Plane, projectile: Projectile, elevation_rad: float,
                   g: float = G, tol_m: float = 1e-4, max_speed: float = 15.0
                   ) -> ReleaseVelocity | None:
    """Release velocity at a fixed elevation whose flight lands on `target` (on `plane`).

    The heading points from p0 towards c = target + r n, where the centre must be at touch-down
    (the target's azimuth when the plane faces the thrower), so the flight stays in one vertical
    plane and only the speed is unknown. The root-find is on the height at which the centre
    passes c's horizontal distance: continuous and increasing in speed, unlike the landing
    itself, which jumps where a graze switches the touch-down between the rising and falling
    crossings of a plane above the release (a basket). Drag-free closed form, one Newton step,
    then bracketed secant steps, each one flight onto a virtual vertical plane through c. The
    final flight passes c; it touches down there if it arrives moving towards the real plane.
    """
    x0, y0, z0 = (float(v) for v in p0)
    nx, ny, nz = plane._normal_f
    px, py, pz = plane._point_f
    tx, ty, tz = (float(v) for v in target)
    off = (tx - px) * nx + (ty - py) * ny + (tz - pz) * nz  # tolerate a target off the plane
    tx, ty, tz = tx - off * nx, ty - off * ny, tz - off * nz
    k, r = projectile.drag_k, projectile.radius_m
    cx, cy, cz = tx + r * nx, ty + r * ny, tz + r * nz
    horiz = math.hypot(cx - x0, cy - y0)
    cos_e, sin_e = math.cos(elevation_rad), math.sin(elevation_rad)
    if horiz < 1e-9 or cos_e < 1e-9:
        return None
    ex, ey = (cx - x0) / horiz, (cy - y0) / horiz
    ux, uy, uz = ex * cos_e, ey * cos_e, sin_e  # unit release direction
    # Never approaching the plane (e.g. a wall behind the thrower): see the gap-rate rule in fly.
    if nz <= 0.0 and ux * nx + uy * ny + uz * nz >= 0.0:
        return None
    # w = n x (throw-plane normal): the line along which landings can move; if the target plane
    # contains the throw direction the miss is not 1-D.
    wx, wy, wz = -nz * ex, -nz * ey, nx * ex + ny * ey
    w_norm = math.sqrt(wx * wx + wy * wy + wz * wz)
    if w_norm < 1e-9:
        return None
    wx, wy, wz = wx / w_norm, wy / w_norm, wz / w_norm

    # Drag-free speed through c. A drag path is concave, below its release tangent, so a point
    # on or above that line (horiz * tan(e) <= dz) is out of reach with drag too; and drag only
    # costs range, so a drag-free speed above max_speed is hopeless as well.
    denom = horiz * sin_e / cos_e - (cz - z0)
    if denom <= 0.0:
        return None
    speed = horiz / cos_e * math.sqrt(g / (2.0 * denom))
    if speed > max_speed:
        return None

    # Virtual plane: normal -e_h, placed so that "touch-down" means horizontal distance = horiz.
    vpx, vpy = cx + r * ex, cy + r * ey
    lo, hi, hi_seen = 0.0, max_speed, False  # speed bracket: height error < 0 at lo, > 0 at hi
    prev = None  # (1/speed^2, error) of the previous flight, for the secant
    for _ in range(30):
        hit = _fly(x0, y0, z0, speed * ux, speed * uy, speed * uz, k, r,
                   -ex, -ey, 0.0, vpx, vpy, cz, g, 5.0, STEP_S)
        if hit is None:  # too slow to get there within the time limit
            lo = speed
            nxt = 1.5 * speed
        else:
            err = hit[2] - cz
            t, vh, vz = hit[3], math.hypot(hit[4], hit[5]), hit[6]
            # Raising the path by err moves its crossing of the real plane along w by
            # err * gain (sliding along v back onto the plane); converge on that, not on err.
            vn = hit[4] * nx + hit[5] * ny + vz * nz
            vw = hit[4] * wx + hit[5] * wy + vz * wz
            gain = abs(wz - vw * nz / vn) if vn < 0.0 else 1.0
            if abs(err) * gain <= 0.25 * tol_m:
                break
            if err < 0.0:
                lo = speed
            else:
                hi, hi_seen = speed, True
            # Steps in q = 1/s^2: the drag-free height at c's distance is linear in q, so
            # the secant (and Newton) on q converges in very few flights even with drag.
            q = 1.0 / (speed * speed)
            if prev is not None and err != prev[1]:
                q_next = q - err * (q - prev[0]) / (err - prev[1])
            else:
                # Newton, with the slope from this flight: at fixed time dp/ds ~ 2X/s - u t,
                # X = p - p0 + g t^2/2 e_z (exact drag-free and to first order in drag, whose
                # displacement grows as s^2), then slide along v back to c's distance.
                dh = 2.0 * horiz / speed - cos_e * t
                dz = 2.0 * (hit[2] - z0 + 0.5 * g * t * t) / speed - sin_e * t
                q_next = q + err / ((dz - vz * dh / vh) * 0.5 * speed**3)
            nxt = 1.0 / math.sqrt(q_next) if q_next > 0.0 else math.inf
            prev = (q, err)
        if lo >= max_speed:  # even max_speed falls short
            return None
        if not lo < nxt < hi:
            # Out of the bracket: try max_speed once if nothing has overshot yet, else bisect.
            nxt = max_speed if not hi_seen and nxt >= hi else 0.5 * (lo + hi)
        speed = nxt
    else:
        return None

    # The path is concave and the gap to a plane is linear in position, so the path crosses the
    # plane at most twice and a crossing made moving towards it is the first touch-down. Hence
    # the flight that passes c with v.n < 0 touches down there: slide it along v onto the plane
    # (a shift of ~err, so the linearisation is exact to far below tol_m).
    hx, hy, hz, t, vx, vy, vz, apex = hit
    vn = vx * nx + vy * ny + vz * nz
    if not vn < 0.0:
        return None  # reaches c moving away from the plane: from the wrong side
    dt = -((hx - px) * nx + (hy - py) * ny + (hz - pz) * nz - r) / vn
    hx, hy, hz = hx + vx * dt, hy + vy * dt, hz + vz * dt
    drag = k * math.sqrt(vx * vx + vy * vy + vz * vz)
    vx, vy, vz = vx - drag * vx * dt, vy - drag * vy * dt, vz - (drag * vz + g) * dt
    dist = (hx - px) * nx + (hy - py) * ny + (hz - pz) * nz
    lx, ly, lz = hx - dist * nx, hy - dist * ny, hz - dist * nz
    if math.sqrt((lx - tx) ** 2 + (ly - ty) ** 2 + (lz - tz) ** 2) > tol_m:
        return None
    flight = Flight(landing=np.array([lx, ly, lz]), time_s=t + dt,
                    velocity=np.array([vx, vy, vz]), apex_z=max(apex, hz))
    return ReleaseVelocity(velocity=np.array([speed * ux, speed * uy, speed * uz]), speed=speed,
                           elevation_rad=float(elevation_rad), flight=flight)


def solve_release(p0, target, plane: Plane, projectile: Projectile,
                  elevations_rad: Sequence[float], g: float = G, max_speed: float = 15.0
                  ) -> list[ReleaseVelocity]:
    """Feasible release velocities over the given elevations, slowest first."""
    found = []
    for elevation in elevations_rad:
        rv = solve_velocity(p0, target, plane, projectile, elevation, g=g, max_speed=max_speed)
        if rv is not None:
            found.append(rv)
    found.sort(key=lambda rv: rv.speed)
    return found
