"""Release windows (throwctl.plan.release_window), the robust map (throwctl.plan.robust_map) and the planner that
rides them: the flight model's landings over −30…+70 ms of release-time error, the trajectory's window segment,
the map file and the planner's choice."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from throwctl.plan.planner import planner_for
from throwctl.plan.release_window import ReleaseWindow, method_one, score
from throwctl.plan.robust_map import GridSpec, MapError, RobustMap
from throwctl.plan.throw import Target
from throwctl.plan.trajectory import ConstantJerk, JointTrajectory, MotionLimits, reach
from throwctl.rig import Rig, RigError, parse_rig

FLOOR = Target(np.array([1.55, 0.3, 0.0]), np.array([0.0, 0.0, 1.0]), 0.1, sticky=False)    # off the grid below
BOARD = Target(np.array([1.66, 0.05, 0.64]), np.array([-1.0, 0.0, 0.0]), 0.15)
SMALL = GridSpec(distances_m=(1.5, 1.7), board_heights_m=(0.6, 0.7), step_m=0.1)


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.model_validate({"camera": {"type": "none"}})


@pytest.fixture(scope="module")
def home(rig):
    return np.array(rig.arm.home_q_rad)


@pytest.fixture(scope="module")
def map_file(rig, home, tmp_path_factory):
    path = tmp_path_factory.mktemp("map") / "robust.json"
    planner_for(rig).build_robust_map(SMALL, home).write(path)
    return path


@pytest.fixture(scope="module")
def mapped(rig, map_file):
    data = rig.model_dump()
    data["throw"]["robust_map"] = str(map_file)
    return planner_for(parse_rig(data, "test"))


def around_release(plan):
    return lambda tau: plan.sample(plan.t_release + tau)[:2]


def test_a_constant_jerk_segment_samples_as_its_closed_form():
    q0, qd0, qdd0, jerk = np.array([0.1, -0.2]), np.array([1.0, -2.0]), np.array([-8.0, 3.0]), np.array([0.0, 60.0])
    seg = ConstantJerk(q0, qd0, qdd0, jerk, 0.2)
    limits = MotionLimits(np.full(2, 3.0), np.full(2, 20.0), np.full(2, 500.0))
    lead = reach([0.0, 0.0], q0, qd0, qdd0, limits)
    traj = JointTrajectory([("swing", lead), ("window", seg)])
    local = np.array([0.0, 0.05, 0.125, 0.2])
    ts = traj.start_of("window") + local
    want = [q0 + t * (qd0 + t * (qdd0 / 2 + t * jerk / 6)) for t in local]
    q, qd = traj.sample_many(ts)
    np.testing.assert_allclose(q, want, atol=1e-9)
    np.testing.assert_allclose(qd[1], qd0 + 0.05 * (qdd0 + 0.05 * jerk / 2), atol=1e-9)
    np.testing.assert_allclose(traj.sample(ts[2])[0], want[2], atol=1e-12)
    np.testing.assert_allclose(traj.sample(ts[2])[2], qdd0 + 0.125 * jerk, atol=1e-12)
    lo, hi = traj.position_range()
    assert hi[0] == pytest.approx(0.1 + 1.0 ** 2 / 16.0)           # joint 1 turns back at t = 1/8 s inside
    # joint 2: -2 + 3t + 30t² = 0 at t ≈ 0.211 s, past the end: its lowest is at the end
    assert lo[1] == pytest.approx(float(want[-1][1]))


def test_a_fitted_window_lands_within_millimetres_where_todays_release_moves_by_decimetres(rig, home, mapped):
    today = planner_for(rig)
    plain = today.plan(FLOOR, home)
    before = score(today.arm, around_release(plain), FLOOR.position, FLOOR.plane, today.projectile, mapped.window)
    plan = mapped.plan(FLOOR, home)
    assert plan.robustness.source.startswith("robust map") and plan.robustness.window is not None
    after = score(mapped.arm, around_release(plan), FLOOR.position, FLOOR.plane, mapped.projectile, mapped.window)
    assert after.worst_m < 0.003 and after.sensitivity_mm_per_ms < 0.3, after
    assert before.worst_m > 0.1 and before.sensitivity_mm_per_ms > 10 * after.sensitivity_mm_per_ms, before
    # what the plan says of itself is what its trajectory does
    assert plan.robustness.score.worst_m == pytest.approx(after.worst_m, abs=2e-4)
    assert plan.release.timing_sensitivity_mm_per_ms == pytest.approx(plan.robustness.score.sensitivity_mm_per_ms)


def test_the_window_is_a_segment_of_the_checked_trajectory_and_within_the_limits(mapped, home):
    plan = mapped.plan(BOARD, home)
    traj = plan.trajectory
    assert traj.names == ["approach", "swing", "window", "brake"] and plan.envelope.ok
    w = plan.robustness.window
    assert traj.start_of("window") == pytest.approx(plan.t_release - w.early_s - w.pad_s)
    assert traj.end_of("window") == pytest.approx(plan.t_release + w.late_s + w.pad_s)
    state = plan.robustness.state
    np.testing.assert_array_equal(state.qdd, plan.release.qdd)
    for tau in (-0.03, 0.0, 0.07):
        for got, want in zip(plan.sample(plan.t_release + tau), state.state(tau)):
            np.testing.assert_allclose(got, want, atol=1e-9)
    ts = np.arange(0.0, plan.duration, 0.002)
    _, qd = traj.sample_many(ts)
    assert np.all(np.abs(qd) <= mapped.settings.motion.velocity * 1.0001)
    assert np.all(np.abs(plan.release.qdd) <= mapped.settings.motion.acceleration)
    assert plan.to_dict()["robustness"]["window_ms"] == [-30.0, 70.0]


def test_method_one_keeps_the_joint_speeds_constant_and_forgives_more_than_todays_release(rig, home):
    today = planner_for(rig)
    plain = today.plan(FLOOR, home)
    window = ReleaseWindow()
    r = plain.release
    m1 = method_one(today.arm, r.q + r.qd * window.start, FLOOR.position, FLOOR.plane, today.projectile,
                    r.elevation_rad, window, today.settings.motion.velocity)
    assert m1 is not None and not np.any(m1.qdd) and not np.any(m1.jerk)
    got = score(today.arm, m1.at, FLOOR.position, FLOOR.plane, today.projectile, window)
    was = score(today.arm, around_release(plain), FLOOR.position, FLOOR.plane, today.projectile, window)
    assert got.worst_m < 0.5 * was.worst_m, (got, was)


def test_the_map_seeds_a_grid_point_with_its_own_window_and_turns_it_to_other_headings(map_file, rig):
    m = RobustMap.read(map_file)
    assert len(m.entries) == len(SMALL.points(0.0)) == 3 + 3 * 2
    entry = next(e for e in m.solved("floor") if e.distance_m == 1.6)
    base = np.array(rig.arm.base_position_m)
    seed, where = m.seed(np.array([1.6, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), base)
    np.testing.assert_array_equal(seed.vector(), entry.state.vector())
    yaw = math.radians(25.0)
    turned, _ = m.seed(1.6 * np.array([math.cos(yaw), math.sin(yaw), 0.0]), np.array([0.0, 0.0, 1.0]), base)
    assert turned.q[0] == pytest.approx(entry.state.q[0] + yaw)
    np.testing.assert_allclose(turned.q[1:], entry.state.q[1:])
    none, why = m.seed(np.array([2.4, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), base)
    assert none is None and "from the map's nearest floor window" in why
    none, why = m.seed(np.array([1.6, 0.0, 0.0]), np.array([0.0, -0.7, 0.7]), base)
    assert none is None and "faces neither" in why


def test_a_target_off_the_map_is_thrown_without_a_window_and_the_plan_says_why(mapped, home):
    far = Target(np.array([1.2, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.1, sticky=False)
    plan = mapped.plan(far, home)
    assert plan.robustness.window is None and plan.robustness.source == "release candidate"
    assert plan.robustness.note.startswith("robust map not used: the target (1.20 m out")
    sensitive = mapped.plan(FLOOR, home, prefer="sensitive")     # calibration throws keep their own release
    assert sensitive.robustness.window is None and sensitive.robustness.note == ""


def test_an_altered_or_foreign_map_is_refused_in_one_line(map_file, rig, tmp_path):
    doc = json.loads(map_file.read_text())
    doc["map"]["entries"][0]["distance_m"] = 9.0
    altered = tmp_path / "altered.json"
    altered.write_text(json.dumps(doc))
    with pytest.raises(MapError, match="no longer matches its sha256"):
        RobustMap.read(altered)
    with pytest.raises(MapError, match="No such file"):
        RobustMap.read(tmp_path / "missing.json")
    (tmp_path / "junk.json").write_text("{}")
    with pytest.raises(MapError, match="not a robust map"):
        RobustMap.read(tmp_path / "junk.json")
    data = rig.model_dump()
    data["throw"]["robust_map"] = str(map_file)
    data["projectile"]["mass_kg"] = 0.0027
    with pytest.raises(MapError, match=r"was solved for projectile .* run throwctl robust-map for this rig"):
        planner_for(parse_rig(data, "test"))


def test_the_window_setting_is_validated_and_the_rig_file_round_trips(rig, map_file):
    data = rig.model_dump()
    data["throw"]["release_window_ms"] = [10.0, 70.0]
    with pytest.raises(RigError, match=r"release_window_ms.*-200 ≤ early ≤ 0 ≤ late ≤ 200"):
        parse_rig(data, "test")
    assert "# robust_map = (not set)" in rig.to_toml()
    data = rig.model_dump()
    data["throw"]["robust_map"] = str(map_file)
    text = parse_rig(data, "test").to_toml()
    assert f'robust_map = "{map_file}"' in text


@pytest.mark.parametrize("position, normal", [
    ((1.52, -0.35, 0.0), (0.0, 0.0, 1.0)), ((1.30, 0.95, 0.0), (0.0, 0.0, 1.0)), ((1.64, 0.05, 0.0), (0.0, 0.0, 1.0)),
    ((1.56, -0.12, 0.62), (-1.0, 0.0, 0.0)), ((1.68, 0.2, 0.69), (-1.0, 0.0, 0.0)), ((1.61, 0.0, 0.66), (-0.96, -0.28, 0.0)),
])
def test_held_out_targets_land_within_2_cm_anywhere_in_the_window(mapped, home, position, normal):
    """Targets between the grid's points, at other headings, one on a board turned off the radial: each rides a
    window, and by the flight model every release from 30 ms early to 70 ms late lands within 2 cm."""
    n = np.array(normal) / np.linalg.norm(normal)
    target = Target(np.array(position), n, 0.1, sticky=n[2] == 0.0)
    plan = mapped.plan(target, home)
    assert plan.robustness.window is not None, plan.robustness.note
    got = score(mapped.arm, around_release(plan), target.position, target.plane, mapped.projectile, mapped.window)
    assert got.worst_m <= 0.02 and got.sensitivity_mm_per_ms <= 0.3, got
