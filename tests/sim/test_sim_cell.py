"""The simulated cell (real MuJoCo): release timing and jitter, tracking lag, torque limits, free flight
against the planner's flight model, sticky targets, landing points, and the backend registry."""
import math

import numpy as np
import pytest

from drivers.base import BackendUnavailable, DeviceError
from drivers.sim.world import SimWorld
from drivers.ur5e import spec
from throwctl.plan.flight import Plane, Projectile, fly
from throwctl.rig import load_rig

FLOOR = ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
OUT_OF_THE_WAY = ((6.0, 6.0, 0.0), (0.0, 0.0, 1.0))   # the target plate, moved where no test ball goes


def projectile(rig):
    p = rig.projectile
    return Projectile(mass_kg=p.mass_kg, radius_m=p.radius_m, drag_coefficient=p.drag_coefficient,
                      air_density_kg_m3=rig.workspace.air_density_kg_m3)


def launch(world, position, velocity=(0.0, 0.0, 0.0)):
    world.launch_projectile(position, velocity)
    assert not world.holding


def ball_qpos(world):
    a = world.model.joint("projectile").qposadr[0]
    return world.data.qpos[a:a + 3].copy()


def ball_qvel(world):
    b = world.model.joint("projectile").dofadr[0]
    return world.data.qvel[b:b + 3].copy()


def step_to_landing(world, timeout=3.0):
    t_end = world.time + timeout
    while world.landing is None and world.time < t_end:
        world.step_until(world.time + 0.01)
    assert world.landing is not None, "no touch-down"
    return world.landing


# --------------------------------------------------------------------------------------------- release
@pytest.mark.parametrize("delay", [0.03, 0.0173])
def test_weld_releases_exactly_one_true_delay_after_open(make_cell, delay):
    dev = make_cell(release_jitter_s=0.0, release_delay_s=delay)
    world, clock = dev.truth, dev.clock
    clock.wait_until(0.1231)                          # command off the physics-step grid
    t = dev.gripper.release()
    assert t == pytest.approx(0.1231, abs=1e-12) and dev.gripper.state().t_command == t
    assert world.release_at == pytest.approx(t + delay, abs=1e-12)

    # step in control periods, like the loop; the release instant falls inside a 0.5 ms physics step
    tk = t
    while tk + 0.002 < t + delay - 1e-6:
        tk += 0.002
        clock.wait_until(tk)
    clock.wait_until(t + delay - 1e-6)
    assert world.holding and world.released_t is None and dev.gripper.state().holding
    assert np.linalg.norm(world.projectile_pose()[0] - world.tcp_position()) < 2e-3, "not held in the gripper"
    clock.wait_until(tk + 0.004)
    assert not world.holding and not dev.gripper.state().holding
    assert abs(world.released_t - (t + delay)) <= 1e-9
    clock.wait_until(world.time + 0.3)
    assert np.linalg.norm(world.projectile_pose()[0] - world.tcp_position()) > 0.2, "released ball did not fall"


def release_errors(world, n=200, delay=0.03, order=None):
    out = {}
    for i in (range(n) if order is None else order):
        t_command = 0.05 + 0.0137 * i
        world.begin_throw(i)
        out[i] = world.schedule_release(t_command) - t_command - delay
    return np.array([out[i] for i in sorted(out)])


def test_release_jitter_has_the_true_spread_and_repeats_per_seed(make_cell):
    sigma = 0.002
    errors = release_errors(make_cell(seed=7, release_jitter_s=sigma).truth)
    assert abs(np.std(errors, ddof=1) - sigma) <= 0.2 * sigma
    assert abs(np.mean(errors)) <= 0.0005
    np.testing.assert_array_equal(release_errors(make_cell(seed=7, release_jitter_s=sigma).truth), errors)
    other = release_errors(make_cell(seed=8, release_jitter_s=sigma).truth)
    assert not np.allclose(other, errors)
    assert abs(np.std(other, ddof=1) - sigma) <= 0.2 * sigma


def test_a_throws_release_draw_depends_on_seed_and_throw_index_only(make_cell):
    # Replaying throw N of a session in a fresh cell must see the release that throw saw.
    forward = release_errors(make_cell(seed=3).truth, n=10)
    backward = release_errors(make_cell(seed=3).truth, n=10, order=range(9, -1, -1))
    np.testing.assert_array_equal(forward, backward)


def test_zero_jitter_releases_at_the_delay_every_time(make_cell):
    errors = release_errors(make_cell(release_jitter_s=0.0).truth, n=20)
    np.testing.assert_allclose(errors, 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------------- tracking lag
SINE_A = np.array([0.15, 0.12, 0.15, 0.15, 0.15, 0.15])          # rad
SINE_W = 2 * math.pi * np.array([0.8, 0.7, 0.9, 1.0, 0.85, 0.75])  # rad/s


def stream_sine(dev, duration=1.0):
    """Stream q0 + A(1 − cos ωt) through arm.servo once per period; return t, commanded q, measured q."""
    arm, clock = dev.arm, dev.clock
    q0, t0, p = arm.state().q.copy(), clock.now(), arm.period_s
    ts, qc, qm = [], [], []
    for k in range(int(round(duration / p)) + 1):
        clock.wait_until(t0 + k * p)
        s = arm.state()
        t = k * p
        q = q0 + SINE_A * (1 - np.cos(SINE_W * t))
        arm.servo(q, SINE_A * SINE_W * np.sin(SINE_W * t), SINE_A * SINE_W ** 2 * np.cos(SINE_W * t))
        ts.append(s.t - t0)
        qc.append(q)
        qm.append(s.q)
    return np.array(ts), np.array(qc), np.array(qm), q0


def xcorr_delay(qc, qm, period, max_lag=60):
    """Delay of measured behind commanded: the lag maximising the correlation, parabola-refined, median of joints."""
    n = len(qc)
    out = []
    for j in range(qc.shape[1]):
        c = np.array([np.corrcoef(qc[:n - lag, j], qm[lag:, j])[0, 1] for lag in range(max_lag)])
        i = int(np.argmax(c))
        frac = 0.0
        if 0 < i < max_lag - 1:
            den = c[i - 1] - 2 * c[i] + c[i + 1]
            frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den < 0 else 0.0
        out.append((i + frac) * period)
    return float(np.median(out))


@pytest.mark.parametrize("lag", [0.0, 0.034, 0.05])
def test_measured_motion_is_the_command_delayed_by_the_servo_lag(make_cell, lag):
    dev = make_cell(servo_lag_s=lag)
    ts, qc, qm, q0 = stream_sine(dev)
    settled = ts >= 0.2
    t_ref = np.clip(ts[settled] - lag, 0.0, None)[:, None]
    expected = q0 + SINE_A * (1 - np.cos(SINE_W * t_ref))
    err = np.abs(qm[settled] - expected).max()
    assert err < 2e-3, f"tracking error {err * 1e3:.2f} mrad"
    # and it is not simply the undelayed command (so the check above can tell lags apart)
    if lag > 0:
        assert np.abs(qm[settled] - qc[settled]).max() > 5 * err


def test_cross_correlation_sees_the_lag_difference(make_cell):
    p = 0.002
    d0 = xcorr_delay(*stream_sine(make_cell(servo_lag_s=0.0))[1:3], p)
    d50 = xcorr_delay(*stream_sine(make_cell(servo_lag_s=0.05))[1:3], p)
    assert abs(d0) <= p
    assert abs((d50 - d0) - 0.05) <= p


def stream_and_throw(dev, steps_per_call: int, duration=0.6, release_at=0.3):
    """The sine streamed through the servo with the gripper opened mid-way, the world advanced by
    `steps_per_call` physics steps a call; the arm's measured q each period, and the landing."""
    world, arm = dev.truth, dev.arm
    q0, p = arm.state().q.copy(), arm.period_s
    h = p / steps_per_call
    qm = []
    for k in range(int(round(duration / p))):
        t = k * p
        qm.append(arm.state().q)
        q = q0 + SINE_A * (1 - np.cos(SINE_W * t))
        arm.servo(q, SINE_A * SINE_W * np.sin(SINE_W * t), SINE_A * SINE_W ** 2 * np.cos(SINE_W * t))
        if abs(t - release_at) < p / 2:
            dev.gripper.release()
        for j in range(1, steps_per_call + 1):
            world.step_until(t + j * h)
    return np.array(qm), step_to_landing(world)


@pytest.mark.parametrize("lag", [0.034, 0.0173])
def test_a_control_period_in_one_call_takes_the_same_steps_as_one_by_one(make_cell, lag):
    """The world ramps the servo's input over the physics steps between setpoints and takes them in one MuJoCo
    call while nothing per step intervenes (models/servo.py); stepping it one physics step a call sets the input
    at every step. Both must give the same motion, release and landing (a lag off the 2 ms grid puts a
    setpoint bend inside the periods)."""
    whole = make_cell(servo_lag_s=lag, release_jitter_s=0.0)
    single = make_cell(servo_lag_s=lag, release_jitter_s=0.0)
    q_whole, land_whole = stream_and_throw(whole, 1)
    steps = round(single.arm.period_s / single.truth.model.opt.timestep)
    assert steps >= 2
    q_single, land_single = stream_and_throw(single, steps)
    np.testing.assert_allclose(q_whole, q_single, rtol=0, atol=1e-9)
    assert whole.truth.released_t == pytest.approx(single.truth.released_t, abs=1e-12)
    np.testing.assert_allclose(land_whole.point, land_single.point, rtol=0, atol=1e-9)
    assert land_whole.t == pytest.approx(land_single.t, abs=1e-9)


# --------------------------------------------------------------------------------------------- torque limits
def test_actuator_force_never_exceeds_rated_torque(make_cell):
    """A 0.8 rad setpoint step on every joint (PD alone would ask for up to 3200 N·m): clipped to the ratings."""
    dev = make_cell(servo_lag_s=0.0)
    world, arm = dev.truth, dev.arm
    rated = spec.TORQUE_LIMIT_NM
    np.testing.assert_array_equal(rated, [150, 150, 150, 28, 28, 28])
    q_goal = arm.state().q + np.array([0.8, -0.8, 0.8, 0.8, -0.8, 0.8])
    forces = []
    dt = world.model.opt.timestep
    for _ in range(int(0.6 / dt)):
        arm.servo(q_goal, np.zeros(6), np.zeros(6))
        world.step_until(world.time + dt)
        forces.append(world.data.actuator_force[:6].copy())
        assert np.all(np.abs(world.data.qfrc_actuator[:6]) <= rated + 1e-9)
    peak = np.abs(np.array(forces)).max(axis=0)
    assert np.all(peak <= rated + 1e-9), peak
    assert np.all(peak >= 0.999 * rated), f"move not aggressive enough to test the limit: {peak}"


# --------------------------------------------------------------------------------------------- free flight
FLIGHTS = {
    # name: release point, release velocity, plane (point, normal); flights of 0.5–0.8 s
    "floor-lob": ((0.3, -0.2, 1.3), (0.5, -3.0, 2.5), FLOOR),
    "floor-flat": ((0.3, 0.2, 1.0), (-2.0, 1.5, 1.0), FLOOR),
    "board": ((0.3, 0.0, 1.2), (4.0, 0.3, 1.5), ((2.2, 0.0, 1.0), (-1.0, 0.0, 0.0))),
    "tilted-board": ((0.3, 0.0, 1.3), (3.0, 0.8, 2.0), ((1.7, 0.0, 0.3), (-0.5, 0.0, 0.866))),
}


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_free_flight_lands_where_the_planner_says(make_cell, name):
    """MuJoCo steps the ball with (semi-implicit) Euler at the cell's 1 ms, the planner with RK4: their landings
    agree to ~2 mm (measured 1.8–2.4 mm on these 0.48–0.83 s flights; 0.84–1.14 mm at 0.5 ms), MuJoCo's O(dt)
    error of ~g·dt·t/2 in height.
    (The landing time is also compared, to 1 ms only: see test_landing_time_is_the_touch_down_instant.)"""
    p0, v0, (plane_point, normal) = FLIGHTS[name]
    on_floor = (plane_point, normal) == FLOOR
    dev = make_cell()
    world = dev.truth
    world.set_target(*(OUT_OF_THE_WAY if on_floor else (plane_point, normal)), 0.15, False)
    launch(world, p0, v0)
    t0 = world.time
    landing = step_to_landing(world)
    rig = load_rig()
    planned = fly(np.array(p0), np.array(v0), projectile(rig), Plane(np.array(plane_point), np.array(normal)))
    assert planned is not None
    assert landing.surface == ("floor" if on_floor else "target")
    err = np.linalg.norm(landing.point - planned.landing)
    assert world.model.opt.timestep == 0.001
    assert err < 3e-3, f"sim {landing.point} vs planner {planned.landing}: {err * 1e3:.2f} mm"
    n = np.array(normal) / np.linalg.norm(normal)
    assert abs((landing.point - np.array(plane_point)) @ n) < 1e-9, "landing point not on the plane"
    assert landing.t - t0 == pytest.approx(planned.time_s, abs=1e-3)


def test_drag_matters_at_this_tolerance(make_cell):
    """The flight comparison above can fail: a drag-free planner misses the simulated landing by far more."""
    p0, v0, _ = FLIGHTS["floor-lob"]
    dev = make_cell()
    dev.truth.set_target(*OUT_OF_THE_WAY, 0.15, False)
    launch(dev.truth, p0, v0)
    landing = step_to_landing(dev.truth)
    no_drag = Projectile(mass_kg=0.057, radius_m=0.033, drag_coefficient=0.0)
    planned = fly(np.array(p0), np.array(v0), no_drag, Plane(np.zeros(3), np.array([0.0, 0.0, 1.0])))
    assert np.linalg.norm(landing.point - planned.landing) > 0.01


# --------------------------------------------------------------------------------------------- sticky target
BOARD = ((2.2, 0.0, 1.3), (-1.0, 0.0, 0.0))
NEAR_NORMAL = ((0.3, 0.0, 1.0), (6.0, 0.0, 3.1))     # arrives near its apex: little speed along the board
# Arrive 1.8–2.8 m/s along the board, at different phases of the 0.5 ms physics step.
OBLIQUE = [((0.3, 0.0, 1.2), (4.0, 0.3, vz)) for vz in (1.8, 2.0, 2.2, 2.4, 2.6)]


def stick(make_cell, release):
    p0, v0 = release
    dev = make_cell()
    world = dev.truth
    world.set_target(*BOARD, 0.15, True)
    launch(world, p0, v0)
    landing = step_to_landing(world)
    assert landing.surface == "target"
    world.step_until(landing.t + 0.05)
    early = ball_qpos(world)
    world.step_until(landing.t + 0.5)
    return landing, early, ball_qpos(world), ball_qvel(world)


@pytest.mark.parametrize("release", [NEAR_NORMAL, *OBLIQUE], ids=["near-normal", *(f"oblique{i}" for i in range(5))])
def test_sticky_board_holds_the_ball_where_it_hit(make_cell, release):
    _, early, late, v = stick(make_cell, release)
    assert np.linalg.norm(late - early) < 2e-4, "a stuck ball moved"
    assert np.linalg.norm(v) < 1e-3
    point, normal = map(np.array, BOARD)
    assert 0.0 < (late - point) @ normal < 0.034, "not resting against the board face"


def rest_gaps(make_cell, releases):
    point, normal = map(np.array, BOARD)
    gaps = []
    for release in releases:
        landing, _, late, _ = stick(make_cell, release)
        projected = late - ((late - point) @ normal) * normal
        gaps.append(np.linalg.norm(projected - landing.point))
    return np.array(gaps)


@pytest.mark.parametrize("releases", [
    pytest.param([NEAR_NORMAL], id="near-normal"),
    pytest.param(OBLIQUE, id="oblique"),
])
def test_stuck_ball_rests_at_the_touch_down_point(make_cell, releases):
    gaps = rest_gaps(make_cell, releases)
    assert gaps.max() < 1e-3, f"stuck {np.round(gaps * 1e3, 2)} mm from the landing point"


def test_a_stuck_ball_goes_with_its_target_when_the_target_moves(make_cell):
    """The next throw's target is set while the last ball is still stuck to this one (the emulator steps on
    between throws). Left behind on a bin's plate, the weld dragged the ball across the floor after the target:
    spun to thousands of rad/s, and seconds later MuJoCo went unstable and reset its whole state, the arm's too,
    re-simulated in one cycle of up to a second."""
    world = make_cell().truth
    bin_plate = np.array([1.7, 0.0, 0.0])
    world.set_target(tuple(bin_plate), (0.0, 0.0, 1.0), 0.15, True)
    launch(world, (1.75, 0.05, 0.5), (0.0, 0.0, -1.0))
    assert step_to_landing(world).surface == "target"
    world.step_until(world.time + 0.1)
    offset = ball_qpos(world) - bin_plate
    moved = bin_plate + np.array([0.5, -0.3, 0.0])
    world.set_target(tuple(moved), (0.0, 0.0, 1.0), 0.15, True)
    b = world.model.joint("projectile").dofadr[0]
    spin = 0.0
    for _ in range(500):
        world.step_until(world.time + 0.002)
        spin = max(spin, float(np.abs(world.data.qvel[b + 3:b + 6]).max()))
    assert np.linalg.norm(ball_qpos(world) - (moved + offset)) < 2e-4, "not where it stuck on the moved plate"
    assert spin < 1.0, f"spun up to {spin:.0f} rad/s"
    assert np.linalg.norm(ball_qvel(world)) < 1e-3


def test_a_simulation_gone_unstable_is_an_error_not_a_silent_restart(make_cell, tmp_path, monkeypatch):
    """MuJoCo resets a state whose velocity overflows and steps on from the model's start: the world raises."""
    monkeypatch.chdir(tmp_path)                                # where MuJoCo writes its MUJOCO_LOG.TXT
    world = make_cell().truth
    world.step_until(0.5)
    launch(world, (1.0, 0.0, 1.0), (1e160, 0.0, 0.0))          # its air drag overflows
    with pytest.raises(DeviceError, match=r"the simulation went unstable after 0\.50\d s \(a non-finite or huge "
                                          r"velocity of degree of freedom 6\) and MuJoCo reset its state"):
        with np.errstate(over="ignore", invalid="ignore"):
            world.step_until(0.6)


@pytest.mark.parametrize("surface, sticky", [("floor", False), ("floor", True), ("target", False)])
def test_non_sticky_surface_lets_the_ball_bounce_or_roll(make_cell, surface, sticky):
    """A sticky board holds only what hits the board; the floor, and a board that is not sticky, let go."""
    dev = make_cell()
    world = dev.truth
    if surface == "floor":
        world.set_target(*OUT_OF_THE_WAY, 0.15, sticky)
        launch(world, *FLIGHTS["floor-lob"][:2])
    else:
        world.set_target(*BOARD, 0.15, sticky)
        launch(world, *NEAR_NORMAL)
    landing = step_to_landing(world)
    assert landing.surface == surface
    world.step_until(landing.t + 0.5)
    assert np.linalg.norm(ball_qpos(world) - landing.point) > 0.05
    assert not world.data.eq_active[world.model.equality("stick").id]


# --------------------------------------------------------------------------------------------- landing point
@pytest.mark.parametrize("x, y, height, floor_z", [(0.5, 0.4, 1.0, 0.0), (-0.8, 0.9, 0.3, 0.0),
                                                    (0.6, -0.7, 0.8, -0.12)])
def test_landing_of_a_straight_drop_is_below_the_release(make_cell, x, y, height, floor_z):
    rig = load_rig()
    rig = rig.model_copy(update={"workspace": rig.workspace.model_copy(update={"floor_z_m": floor_z})})
    dev = make_cell(rig)
    world = dev.truth
    world.set_target(*OUT_OF_THE_WAY, 0.15, False)
    launch(world, (x, y, floor_z + rig.projectile.radius_m + height), (0.0, 0.0, 0.0))
    landing = step_to_landing(world)
    assert landing.surface == "floor"
    np.testing.assert_allclose(landing.point, (x, y, floor_z), rtol=0, atol=5e-4)


def test_landing_on_a_horizontal_target_is_on_its_plane(make_cell):
    dev = make_cell()
    world = dev.truth
    world.set_target((1.7, 0.0, 0.3), (0.0, 0.0, 1.0), 0.15, False)
    launch(world, (1.9, 0.25, 1.0), (0.0, 0.0, 0.0))
    landing = step_to_landing(world)
    assert landing.surface == "target"
    np.testing.assert_allclose(landing.point, (1.9, 0.25, 0.3), rtol=0, atol=5e-4)


def drop_and_trace(make_cell, height=1.0):
    """Drop from rest; return the landing and the sim's own touch-down instant and pre-contact velocity (from the
    ball's integrated state, step by step: where its centre crosses one radius above the floor)."""
    rig = load_rig()
    dev = make_cell()
    world = dev.truth
    world.set_target(*OUT_OF_THE_WAY, 0.15, False)
    r = rig.projectile.radius_m
    launch(world, (0.5, 0.4, r + height), (0.0, 0.0, 0.0))
    dt = world.model.opt.timestep
    trace = [(world.time, ball_qpos(world)[2], ball_qvel(world)[2])]
    while world.landing is None:
        world.step_until(world.time + dt)
        trace.append((world.time, ball_qpos(world)[2], ball_qvel(world)[2]))
    t, z, vz = np.array(trace).T
    i = int(np.flatnonzero(z <= r)[0])              # first integrated state at or below touch-down height
    t_touch = t[i - 1] + (t[i] - t[i - 1]) * (z[i - 1] - r) / (z[i - 1] - z[i])
    return world.landing, t_touch, vz[i - 1]


def test_landing_time_is_the_touch_down_instant(make_cell):
    landing, t_touch, _ = drop_and_trace(make_cell)
    assert abs(landing.t - t_touch) < 1e-4, f"landing.t {landing.t:.6f} vs touch-down {t_touch:.6f}"


def test_landing_velocity_is_the_arrival_velocity(make_cell):
    landing, _, vz_before = drop_and_trace(make_cell)
    assert landing.velocity[2] == pytest.approx(vz_before, rel=0.01)


# --------------------------------------------------------------------------------------------- registry
@pytest.mark.parametrize("kind, bad, allowed", [("arm", "ur10.sim", "delta.egm, delta.sim, ur5e.rtde, ur5e.sim"),
                                                 ("gripper", "robotiq", "gripper.egm, gripper.sim")])
def test_unknown_backend_type_is_refused_with_the_allowed_types(kind, bad, allowed):
    from drivers import registry
    with pytest.raises(BackendUnavailable) as info:
        registry.config_class(kind, bad)
    msg = str(info.value)
    assert repr(bad) in msg and f"[{kind}]" in msg
    assert f"allowed: {allowed}" in msg


def test_open_devices_builds_the_named_sim_backends_on_one_world(make_cell):
    dev = make_cell()
    assert dev.backends == {"arm": "ur5e.sim", "gripper": "gripper.sim", "camera": "kinect.sim"}
    assert isinstance(dev.truth, SimWorld)
    assert dev.arm.world is dev.truth and dev.gripper.world is dev.truth and dev.clock.world is dev.truth
    assert dev.arm.connected
    np.testing.assert_allclose(dev.arm.state().q, load_rig().arm.home_q_rad, atol=1e-12)
    assert dev.gripper.state().holding
