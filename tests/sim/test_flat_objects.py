"""Balls and flat boxes thrown on the simulated cell and scored by the simulated Kinect (issue 4's acceptance):
over floor bins and the wall board at 1.7 m, |camera − truth| mean ≤ 5 mm and max ≤ 15 mm with no missed
detection, counted and reported per shape; the landing error against the target within the throwing bar
(mean ≤ 2 cm, max ≤ 4 cm) for boxes as for balls. Plus the box's own physics in the cell: how it is held, its
drag, where it touches down and how a catching target holds it."""
import math

import mujoco
import numpy as np
import pytest

from drivers.registry import open_devices
from throwctl.plan.flight import G, Projectile
from throwctl.rig import load_rig
from throwctl.execute import plane_error, target_from
from throwctl.session import Session

BOX = {"shape": "box", "size_m": (0.07, 0.045, 0.012), "mass_kg": 0.05, "drag_coefficient": 1.0}
FLOOR = (0.0, 0.0, 1.0)
BOARD = (-1.0, 0.0, 0.0)


def rig_with(projectile: dict | None = None):
    rig = load_rig()
    if projectile:
        rig = rig.model_copy(update={"projectile": rig.projectile.model_copy(update=projectile)})
    return rig


def on_floor(dist, az_deg):
    a = math.radians(az_deg)
    return (dist * math.cos(a), dist * math.sin(a), 0.0), FLOOR


# 7 floor bins and 5 spots on the wall board at x = 1.7 m, per shape: 24 camera-scored throws in all
TARGETS = [on_floor(1.2, 0.0), on_floor(1.45, -30.0), on_floor(1.7, 0.0), on_floor(1.7, 30.0),
           on_floor(1.95, -30.0), on_floor(2.2, 0.0), on_floor(2.2, 30.0)] + \
          [((1.7, y, z), BOARD) for y, z in ((0.0, 0.75), (0.1, 0.65), (-0.1, 0.85), (0.2, 0.8), (-0.2, 0.7))]


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    results = {}
    for name, projectile in (("ball", None), ("box", BOX)):
        rig = rig_with(projectile)
        with Session(rig, out_dir=out, verb=f"flat-{name}") as s:
            for pos, normal in TARGETS:
                s.throw(target_from(rig, pos, normal))
        results[name] = s.throws
    return results


def camera_gaps(throws):
    gaps, misses = [], []
    for r in throws:
        if r.camera is None or not r.camera["found"]:
            misses.append((r.index, None if r.camera is None else r.camera["reason"]))
        else:
            gaps.append(float(np.linalg.norm(r.landing_camera - r.landing_truth)))
    return np.array(gaps), misses


@pytest.mark.timeout(240)
def test_camera_sees_balls_and_boxes_where_they_landed(sessions):
    lines, all_gaps, all_misses = [], [], []
    for name, throws in sessions.items():
        assert all(r.landing_source == "kinect.sim" and r.landing_truth is not None for r in throws)
        gaps, misses = camera_gaps(throws)
        all_gaps += list(gaps)
        all_misses += misses
        lines.append(f"{name}: {len(throws)} throws, camera−truth mean {1000 * gaps.mean():.2f} mm, "
                     f"max {1000 * gaps.max():.2f} mm, missed {len(misses)}")
    g = np.array(all_gaps)
    print("\n" + "\n".join(lines) + f"\nall: {len(g) + len(all_misses)} throws, mean {1000 * g.mean():.2f} mm, "
                                    f"max {1000 * g.max():.2f} mm, missed {len(all_misses)}")
    assert len(g) + len(all_misses) >= 20
    assert not all_misses, all_misses
    for name, throws in sessions.items():
        gaps, _ = camera_gaps(throws)
        assert gaps.mean() <= 0.005 and gaps.max() <= 0.015, (name, gaps)


def test_boxes_land_within_the_same_bar_as_balls(sessions):
    """Against the target, as the camera saw it and as it really was: mean ≤ 2 cm, max ≤ 4 cm, every one a hit.
    A box's attitude at touch-down is not planned (see Projectile.box): on the wall board, reached at 30–50° to
    its plane, that is most of its error."""
    lines = []
    for name, throws in sessions.items():
        seen = np.array([r.error_m for r in throws])
        truth = np.array([plane_error(r.landing_truth, r.target) for r in throws])
        board = truth[-5:]
        lines.append(f"{name}: landing error (camera) mean {1000 * seen.mean():.1f} mm, max {1000 * seen.max():.1f} mm;"
                     f" (truth) mean {1000 * truth.mean():.1f} mm, max {1000 * truth.max():.1f} mm; floor mean "
                     f"{1000 * truth[:-5].mean():.1f} mm, board mean {1000 * board.mean():.1f} mm")
        for errors in (seen, truth):
            assert errors.mean() <= 0.02 and errors.max() <= 0.04, (name, errors)
        assert all(r.hit for r in throws)
        assert all(abs(r.landing_truth[0] - 1.7) < 1e-6 for r in throws[-5:]), "board throws land on its plane"
    print("\n" + "\n".join(lines))


# --------------------------------------------------------------------------------------------- the box in the cell
@pytest.fixture
def box_cell():
    dev = open_devices(rig_with(BOX).device_set())
    yield dev.truth
    dev.close()


def test_box_is_held_flat_long_edge_across_the_fingers(box_cell):
    world = box_cell
    m = world.model
    g = m.geom("projectile")
    assert g.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(g.size, (0.035, 0.0225, 0.006))
    assert m.body_mass[m.body("projectile").id] == pytest.approx(0.05)
    # in the gripper: body frame = tool frame at the grasp point (x across the fingers, z along the tool)
    pos, quat = world.projectile_pose()
    tool = world.data.xquat[m.body("tool").id]
    assert np.linalg.norm(pos - world.tcp_position()) < 1e-9
    assert abs(abs(float(quat @ tool)) - 1.0) < 1e-9


def test_box_drag_uses_a_quarter_of_its_surface_like_the_plan(box_cell):
    """Free flight (no spin, nothing to touch): the cell's velocity after 0.5 s matches a = −g − k|v|v with the
    plan's k, k = ½ ρ Cd (surface / 4) / m."""
    world = box_cell
    plan = Projectile.box(0.05, (0.012, 0.07, 0.045), 1.0, 1.2)
    assert plan.drag_area_m2 == pytest.approx(2 * (0.07 * 0.045 + 0.07 * 0.012 + 0.045 * 0.012) / 4)
    world.set_target((6.0, 6.0, 0.0), FLOOR, 0.15, False)            # the plate out of the way
    v0 = np.array([4.0, 0.0, 3.0])
    world.launch_projectile((0.0, 0.0, 3.0), v0)
    t0 = world.time
    world.step_until(t0 + 0.5)
    assert world.landing is None
    v, h = v0.copy(), 1e-4
    for _ in range(5000):
        v = v + h * (np.array([0.0, 0.0, -G]) - plan.drag_k * np.linalg.norm(v) * v)
    b = world.model.joint("projectile").dofadr[0]
    sim_v = world.data.qvel[b:b + 3]
    assert np.linalg.norm(sim_v - v) < 2e-3, (sim_v, v)
    drag_free = v0 + np.array([0.0, 0.0, -G * 0.5])
    assert np.linalg.norm(sim_v - drag_free) > 0.05, "no drag at all"


@pytest.mark.parametrize("tilt_deg", [0.0, 35.0, 70.0])
def test_a_tilted_box_touches_down_by_its_geometry_and_sticks_lying_flat(box_cell, tilt_deg):
    """Dropped on a catching floor bin with its long edge tilted: the touch-down is when its lowest corner
    reaches the plate, the landing its centre's projection then; the bin holds it flat on its large face with its
    centre half its thickness above that point (what the camera sees and corrects for)."""
    world = box_cell
    world.set_target((1.7, 0.2, 0.0), FLOOR, 0.15, True)
    half = np.array(world.geometry.box_half_size)
    a = math.radians(tilt_deg)
    quat = np.array([math.cos(a / 2), 0.0, math.sin(a / 2), 0.0])        # about world y: the long edge tilts
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    reach = float(np.abs(rot.reshape(3, 3)[2]) @ half)                    # the lowest point's depth below the centre
    start = np.array([1.75, 0.15, reach + 0.05])
    v0 = np.array([0.3, 0.0, -1.0])
    world.launch_projectile(start, v0)
    adr = world.model.joint("projectile").qposadr[0]
    world.data.qpos[adr + 3:adr + 7] = quat
    mujoco.mj_forward(world.model, world.data)
    t0 = world.time
    while world.landing is None and world.time < t0 + 1.0:
        world.step_until(world.time + 0.002)
    landing = world.landing
    assert landing is not None and landing.surface == "target"
    # ballistic (+ tiny drag) fall to the instant the centre is `reach` above the floor
    t_fall = (v0[2] + math.sqrt(v0[2] ** 2 + 2 * G * (start[2] - reach))) / G
    assert landing.t - t0 == pytest.approx(t_fall, abs=2e-4)
    expected = start + v0 * t_fall
    assert np.linalg.norm(landing.point[:2] - expected[:2]) < 1e-3 and abs(landing.point[2]) < 1e-12
    world.step_until(world.time + 0.3)
    pos, q = world.projectile_pose()
    mujoco.mju_quat2Mat(rot, q)
    assert abs(abs(rot.reshape(3, 3)[2, 2]) - 1.0) < 1e-4, "lying flat on its large face"
    np.testing.assert_allclose(pos, landing.point + [0.0, 0.0, half[2]], atol=5e-4)
