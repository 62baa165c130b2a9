"""Tests for throwctl.plan.flight: drag flight model and release-velocity solver."""

import math

import numpy as np
import pytest

from throwctl.plan.flight import (
    G,
    Plane,
    Projectile,
    fly,
    solve_release,
    solve_velocity,
)

TENNIS = Projectile(mass_kg=0.057, radius_m=0.033, drag_coefficient=0.5)
FLOOR = Plane(point=np.array([0.0, 0.0, 0.0]), normal=np.array([0.0, 0.0, 1.0]))
P0 = np.array([0.0, 0.0, 1.0])


def projectile_with_k(k: float, radius: float = 0.033) -> Projectile:
    """A projectile of the given drag_k (1/m), Cd 0.5, rho 1.2."""
    mass = 0.5 * 1.2 * 0.5 * math.pi * radius**2 / k if k > 0 else 1e12
    return Projectile(mass_kg=mass, radius_m=radius, drag_coefficient=0.5)


def direction(elevation_deg: float, azimuth_deg: float = 0.0) -> np.ndarray:
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def reference_flights(p0, v0, k, radius, points, normals, dt=1e-4, t_max=1.6):
    """Independent reference: full 3-D RK4 at 0.1 ms on all cases at once (numpy), touch-down at
    the first step where the centre's signed distance falls through `radius`, linearly
    interpolated inside that 0.1 ms step (chord error ~ a dt^2 / 8 ~ 1e-8 m).

    Returns landing (N, 3) projected on the plane, time (N,), with NaN where none by t_max."""
    p, v = np.array(p0, float), np.array(v0, float)
    k = np.asarray(k, float)[:, None]
    gravity = np.array([0.0, 0.0, -G])

    def acc(vel):
        return -k * np.linalg.norm(vel, axis=1, keepdims=True) * vel + gravity

    def gap(pos):
        return np.einsum("ij,ij->i", pos - points, normals) - radius

    n = len(p)
    landing = np.full((n, 3), np.nan)
    time = np.full(n, np.nan)
    done = np.zeros(n, bool)
    d = gap(p)
    for i in range(int(round(t_max / dt))):
        a1 = acc(v)
        v2 = v + 0.5 * dt * a1
        a2 = acc(v2)
        v3 = v + 0.5 * dt * a2
        a3 = acc(v3)
        v4 = v + dt * a3
        a4 = acc(v4)
        p_new = p + dt / 6 * (v + 2 * v2 + 2 * v3 + v4)
        v = v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        d_new = gap(p_new)
        hit = ~done & (d > 0) & (d_new <= 0)
        if hit.any():
            frac = (d[hit] / (d[hit] - d_new[hit]))[:, None]
            c = p[hit] + frac * (p_new[hit] - p[hit])
            dist = np.einsum("ij,ij->i", c - points[hit], normals[hit])[:, None]
            landing[hit] = c - dist * normals[hit]
            time[hit] = (i + frac[:, 0]) * dt
            done |= hit
            if done.all():
                break
        p, d = p_new, d_new
    return landing, time


# --------------------------------------------------------------------------------- fly


def test_drag_k_of_a_tennis_ball():
    expected = 0.5 * 1.2 * 0.5 * math.pi * 0.033**2 / 0.057
    assert TENNIS.drag_k == pytest.approx(expected, rel=1e-12)
    assert 0.017 < TENNIS.drag_k < 0.019


@pytest.mark.parametrize("speed, elev, azim", [(2.0, -10, 0), (4.0, 30, 40), (6.0, 60, -120),
                                                 (8.0, 75, 200), (3.0, 0, 90)])
def test_drag_free_flight_is_the_closed_form_parabola(speed, elev, azim):
    ball = projectile_with_k(0.0)
    v0 = speed * direction(elev, azim)
    flight = fly(P0, v0, ball, FLOOR)
    # centre reaches z = r on the way down: z0 + vz t - g t^2 / 2 = r
    vz = v0[2]
    t = (vz + math.sqrt(vz * vz + 2 * G * (P0[2] - ball.radius_m))) / G
    expected = np.array([P0[0] + v0[0] * t, P0[1] + v0[1] * t, 0.0])
    assert flight.time_s == pytest.approx(t, abs=1e-12)
    np.testing.assert_allclose(flight.landing, expected, atol=1e-9)
    np.testing.assert_allclose(flight.velocity, [v0[0], v0[1], vz - G * t], atol=1e-9)
    assert flight.apex_z == pytest.approx(P0[2] + max(vz, 0.0) ** 2 / (2 * G), abs=1e-9)


def test_matches_a_fine_reference_integration_within_0p2_mm():
    floor = (np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    wall = (np.array([2.5, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]))
    slope_normal = np.array([-0.3, -0.1, 1.0]) / np.linalg.norm([-0.3, -0.1, 1.0])
    slope = (np.array([1.0, 0.5, 0.2]), slope_normal)
    p0 = np.array([0.1, -0.2, 1.0])
    cases = []
    for speed in (2.0, 4.0, 6.0, 8.0):
        for elev in (-10, 15, 45, 75):
            for k in (0.0, 0.02, 0.05):
                for point, normal in (floor, wall, slope):
                    cases.append((speed * direction(elev, 12.0), k, point, normal))
    v0 = np.array([c[0] for c in cases])
    ks = np.array([c[1] for c in cases])
    points = np.array([c[2] for c in cases])
    normals = np.array([c[3] for c in cases])
    r = 0.033
    ref_landing, ref_time = reference_flights(np.tile(p0, (len(cases), 1)), v0, ks, r,
                                              points, normals)
    checked = 0
    worst = 0.0
    for i, (vel, k, point, normal) in enumerate(cases):
        flight = fly(p0, vel, projectile_with_k(k, r), Plane(point, normal))
        if np.isnan(ref_time[i]) or ref_time[i] > 1.5:
            continue  # beyond the accuracy envelope (flights up to 1.5 s)
        assert flight is not None
        worst = max(worst, float(np.linalg.norm(flight.landing - ref_landing[i])))
        assert flight.time_s == pytest.approx(ref_time[i], abs=1e-5)
        checked += 1
    assert checked >= 100  # the grid really exercised floor, wall and slope landings
    assert worst <= 2e-4


def test_tennis_ball_drag_shortens_a_1p7_m_level_throw_by_a_few_cm():
    # Drag-free, level landing 1.7 m away at 45 deg needs sqrt(g D) ~ 4.08 m/s.
    level = Plane(point=np.array([0.0, 0.0, P0[2] - TENNIS.radius_m]), normal=[0.0, 0.0, 1.0])
    speed = math.sqrt(G * 1.7)
    assert speed == pytest.approx(4.08, abs=0.01)
    v0 = speed * direction(45)
    no_drag = fly(P0, v0, projectile_with_k(0.0, TENNIS.radius_m), level)
    assert no_drag.landing[0] == pytest.approx(1.7, abs=1e-9)
    with_drag = fly(P0, v0, TENNIS, level)
    shortfall = 1.7 - with_drag.landing[0]
    assert 0.03 < shortfall < 0.06  # throwing.md: ~4.4 cm
    assert with_drag.apex_z < no_drag.apex_z


def test_apex_is_the_landing_height_when_a_wall_is_hit_on_the_way_up():
    wall = Plane(point=np.array([1.0, 0.0, 0.0]), normal=np.array([-1.0, 0.0, 0.0]))
    flight = fly(P0, 6.0 * direction(60), TENNIS, wall)
    assert flight.velocity[2] > 0.0
    assert flight.apex_z == pytest.approx(flight.landing[2], abs=1e-9)
    assert flight.landing[0] == pytest.approx(1.0, abs=1e-12)


def test_no_landing_when_moving_away_or_out_of_time():
    wall = Plane(point=np.array([2.0, 0.0, 0.0]), normal=np.array([-1.0, 0.0, 0.0]))
    assert fly(P0, 4.0 * direction(30, 180), TENNIS, wall) is None  # thrown away from it
    assert fly(P0, 4.0 * direction(60), TENNIS, FLOOR, max_time=0.3) is None
    ceiling = Plane(point=np.array([0.0, 0.0, 3.0]), normal=np.array([0.0, 0.0, -1.0]))
    assert fly(P0, 4.0 * direction(60), TENNIS, ceiling) is None  # never gets up there


def test_a_basket_plane_counts_only_the_downward_crossing():
    basket = Plane(point=np.array([0.0, 0.0, 1.5]), normal=np.array([0.0, 0.0, 1.0]))
    flight = fly(P0, 5.0 * direction(60), TENNIS, basket)
    assert flight.velocity[2] < 0.0
    assert flight.apex_z > 1.5 + TENNIS.radius_m
    # too slow to rise above it: never lands
    assert fly(P0, 2.0 * direction(60), TENNIS, basket) is None


# ----------------------------------------------------------------------- solve_velocity


WALL = Plane(point=np.array([2.0, 0.0, 0.0]), normal=np.array([-1.0, 0.0, 0.0]))
BASKET_TARGET = np.array([1.5, -0.4, 1.8])
BASKET = Plane(point=BASKET_TARGET, normal=np.array([0.0, 0.0, 1.0]))
# (name, target, plane, elevation in degrees): the scenarios every solver test runs
SCENARIOS = (
    [("floor below", np.array([1.7, 0.4, 0.0]), FLOOR, e) for e in (-5, 20, 45, 70)]
    + [("basket above", BASKET_TARGET, BASKET, e) for e in (55, 65, 75)]
    # off-axis wall targets below, level with and above the release: hit obliquely
    + [("wall", np.array([2.0, 0.5, h]), WALL, e) for h in (0.6, 1.0, 1.4) for e in (25, 45)]
)


@pytest.mark.parametrize("name, target, plane, elev_deg", SCENARIOS)
def test_solve_lands_on_the_target(name, target, plane, elev_deg):
    e = math.radians(elev_deg)
    rv = solve_velocity(P0, target, plane, TENNIS, e)
    assert rv is not None
    flight = fly(P0, rv.velocity, TENNIS, plane)  # independent of the solver's own flight
    assert np.linalg.norm(flight.landing - target) <= 1e-4
    np.testing.assert_allclose(rv.flight.landing, flight.landing, atol=1e-6)
    assert rv.flight.time_s == pytest.approx(flight.time_s, abs=1e-6)
    assert rv.speed == pytest.approx(float(np.linalg.norm(rv.velocity)), rel=1e-12)
    assert rv.elevation_rad == e
    assert math.asin(rv.velocity[2] / rv.speed) == pytest.approx(e, abs=1e-12)
    # heading: the target's azimuth (these planes face the thrower squarely or the wall is
    # vertical, so the centre's touch-down point has the target's azimuth)
    heading = rv.velocity[:2] / np.linalg.norm(rv.velocity[:2])
    to_target = (target - P0)[:2] + TENNIS.radius_m * plane.normal[:2]
    np.testing.assert_allclose(heading, to_target / np.linalg.norm(to_target), atol=1e-12)
    if plane is BASKET:
        assert rv.flight.velocity[2] < 0.0  # dropping in from above


def test_solutions_land_on_target_per_the_fine_reference():
    sols = [(solve_velocity(P0, tgt, pl, TENNIS, math.radians(e)), tgt, pl)
            for _, tgt, pl, e in SCENARIOS]
    n = len(sols)
    ref, _ = reference_flights(np.tile(P0, (n, 1)), np.array([rv.velocity for rv, _, _ in sols]),
                               np.full(n, TENNIS.drag_k), TENNIS.radius_m,
                               np.array([pl.point for *_, pl in sols]),
                               np.array([pl.normal for *_, pl in sols]),
                               t_max=max(rv.flight.time_s for rv, _, _ in sols) + 0.01)
    misses = np.linalg.norm(ref - np.array([tgt for _, tgt, _ in sols]), axis=1)
    assert misses.max() <= 1e-4 + 2e-4


def test_solve_with_heavy_drag_still_converges():
    ping_pong = Projectile(mass_kg=0.0027, radius_m=0.02, drag_coefficient=0.5)
    target = np.array([1.7, 0.0, 0.0])
    e = math.radians(45)
    rv = solve_velocity(P0, target, FLOOR, ping_pong, e)
    assert np.linalg.norm(fly(P0, rv.velocity, ping_pong, FLOOR).landing - target) <= 1e-4
    # aiming without drag lands well short for such a light ball
    drag_free = solve_velocity(P0, target, FLOOR, projectile_with_k(0.0, 0.02), e)
    assert np.linalg.norm(fly(P0, drag_free.velocity, ping_pong, FLOOR).landing - target) > 0.1


def test_unreachable_targets_give_none():
    far = np.array([30.0, 0.0, 0.0])
    assert solve_velocity(P0, far, FLOOR, TENNIS, math.radians(45), max_speed=8.0) is None
    # a wall facing away, i.e. its target is behind the thrower relative to the wall
    wall = Plane(point=np.array([-2.0, 0.0, 0.0]), normal=np.array([-1.0, 0.0, 0.0]))
    assert solve_velocity(P0, np.array([-2.0, 0.0, 1.0]), wall, TENNIS, math.radians(30)) is None
    # a basket above the release tangent at this elevation
    basket = Plane(point=np.array([0.0, 0.0, 3.0]), normal=np.array([0.0, 0.0, 1.0]))
    assert solve_velocity(P0, np.array([1.0, 0.0, 3.0]), basket, TENNIS, math.radians(30)) is None
    # straight above the release: no heading
    assert solve_velocity(P0, np.array([0.0, 0.0, 0.0]), FLOOR, TENNIS, 0.5) is None


def test_basket_only_reachable_rising_gives_none():
    # At 45 deg the path through this basket centre is still rising there: it would come up
    # through the plane from below, so no speed drops it in.
    target, basket = BASKET_TARGET, BASKET
    e = math.radians(45)
    assert solve_velocity(P0, target, basket, TENNIS, e) is None
    heading = np.array([1.5, -0.4, 0.0]) / np.hypot(1.5, 0.4)
    u = heading * math.cos(e) + np.array([0.0, 0.0, math.sin(e)])
    misses = [np.linalg.norm(f.landing - target)
              for f in (fly(P0, s * u, TENNIS, basket) for s in np.linspace(4.0, 9.0, 1001))
              if f is not None]
    assert min(misses) > 1e-3


def test_solve_release_keeps_feasible_elevations_sorted_by_speed():
    target, basket = BASKET_TARGET, BASKET
    elevations = [math.radians(d) for d in (80, 20, 45, 60, 70, 55)]
    results = solve_release(P0, target, basket, TENNIS, elevations)
    speeds = [rv.speed for rv in results]
    assert speeds == sorted(speeds)
    got = {round(math.degrees(rv.elevation_rad)) for rv in results}
    assert {55, 60, 70, 80} <= got and 20 not in got and 45 not in got
    for rv in results:
        assert np.linalg.norm(fly(P0, rv.velocity, TENNIS, basket).landing - target) <= 1e-4
    assert solve_release(P0, np.array([30.0, 0, 0]), FLOOR, TENNIS, elevations, max_speed=8) == []
