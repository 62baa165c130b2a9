"""The throw planner: what it produces, and what it refuses before anything moves."""
import math

import numpy as np
import pytest
import ruckig

from throwctl.plan import envelope, throw
from throwctl.plan.flight import fly
from throwctl.plan.throw import PlanRefused
from throwctl.plan.trajectory import MotionLimits, TrajectoryError, arrival_problem, reach
from throwctl.rig import load_rig
from throwctl.execute import target_from
from throwctl.plan.planner import planner_for

RIG = load_rig()
HOME = np.array(RIG.arm.home_q_rad)


@pytest.fixture(scope="module")
def planner():
    return planner_for(RIG)


@pytest.mark.parametrize("pos,normal", [((1.2, 0.0, 0.0), None), ((2.2, -0.6, 0.0), None),
                                        ((1.7, 0.0, 0.75), (-1.0, 0.0, 0.0))])
def test_plan_reaches_release_state_with_velocity(planner, pos, normal):
    plan = planner.plan(target_from(RIG, pos, normal), HOME)
    r = plan.release
    q, qd, qdd = plan.trajectory.sample(plan.t_release)
    assert np.allclose(q, r.q, atol=1e-9) and np.allclose(qd, r.qd, atol=1e-9)
    assert np.allclose(qdd, r.qdd, atol=1e-6)
    # the arm's TCP then moves with the planned release velocity at the planned release point
    assert np.allclose(planner.arm.fk(r.q)[:3, 3], r.position, atol=1e-6)
    assert np.allclose(planner.arm.tcp_velocity(r.q, r.qd), r.velocity, atol=1e-9)
    # and that ballistic state lands on the target
    f = fly(r.position, r.velocity, planner.projectile, plan.target.plane)
    assert np.linalg.norm(f.landing - plan.target.position) < 1e-3
    # starts at rest where the arm is, ends at rest
    q0, qd0, _ = plan.trajectory.sample(0.0)
    assert np.allclose(q0, HOME) and np.allclose(qd0, 0)
    assert np.allclose(plan.trajectory.sample(plan.trajectory.duration)[1], 0, atol=1e-9)


def test_release_command_time_is_planned_release_minus_delay_on_the_cycle_grid(planner):
    plan = planner.plan(target_from(RIG, (1.7, 0.3, 0.0)), HOME)
    assert plan.t_release_measured == pytest.approx(plan.t_release + RIG.calibration.tracking_lag_s)
    assert plan.t_release_command == pytest.approx(plan.t_release_measured - RIG.calibration.release_delay_s)
    cycles = plan.t_release_command / RIG.arm.period_s
    assert abs(cycles - round(cycles)) < 1e-6


def test_whole_trajectory_within_joint_and_speed_limits(planner):
    plan = planner.plan(target_from(RIG, (2.2, 0.6, 0.0)), HOME)
    ts = np.arange(0, plan.trajectory.duration, 0.001)
    q, qd = plan.trajectory.sample_many(ts)
    assert np.all(np.abs(qd) <= planner.settings.motion.velocity + 1e-9)
    assert np.all(q >= planner.arm.lower) and np.all(q <= planner.arm.upper)
    pts = planner.arm.frames_batch(q)
    assert pts[:, 2:, 2].min() >= RIG.workspace.min_clearance_m


def test_release_is_chosen_for_low_timing_sensitivity(planner):
    plan = planner.plan(target_from(RIG, (2.0, 0.0, 0.0)), HOME)
    assert 0 < plan.release.timing_sensitivity_mm_per_ms < 2.5     # 1.6 chosen; the most sensitive candidate 10
    assert 0 < plan.release.accel_match <= 1.0


@pytest.mark.parametrize("pos,why", [
    ((10.0, 0.0, 0.0), "out of reach"),
    ((1.5, 0.0, -0.5), "below the floor"),
    ((0.05, 0.0, 0.3), "hit the robot itself"),
    ((-0.1, 0.05, 0.0), "hit the robot itself"),
])
def test_unreachable_or_unsafe_targets_are_refused(planner, pos, why):
    with pytest.raises(PlanRefused, match=why):
        planner.plan(target_from(RIG, pos), HOME)


@pytest.mark.parametrize("pos, normal, why", [
    ((math.nan, 0.0, 0.0), None, r"target position \(nan, 0, 0\) m is not a point"),
    ((1.5, math.inf, 0.0), None, r"target position \(1.5, inf, 0\) m is not a point"),
    ((1.5, 0.0, 0.0), (0.0, 0.0, 0.0), r"target normal \(0, 0, 0\) is not a direction"),
    ((1.5, 0.0, 0.0), (0.0, math.nan, 1.0), r"target normal \(0, nan, 1\) is not a direction"),
])
def test_targets_that_are_not_numbers_are_refused_as_such(planner, pos, normal, why):
    with pytest.raises(PlanRefused, match=why):
        planner.plan(target_from(RIG, pos, normal), HOME)


def test_envelope_refuses_a_plan_that_would_dip_too_low():
    # every release candidate's throw dips below 0.7 m (at 0.6 m one does not: see the next test)
    low_floor = RIG.model_copy(update={"workspace": RIG.workspace.model_copy(update={"min_clearance_m": 0.7})})
    with pytest.raises(PlanRefused, match=r"no release candidate reachable \(\d+ tried\): unsafe: the arm would "
                                          r"come within [0-9.]+ m of the floor"):
        planner_for(low_floor).plan(target_from(low_floor, (1.7, 0.0, 0.0)), HOME)


def test_the_next_release_candidate_is_thrown_when_the_preferred_one_is_unsafe():
    low_floor = RIG.model_copy(update={"workspace": RIG.workspace.model_copy(update={"min_clearance_m": 0.6})})
    p = planner_for(low_floor)
    target = target_from(low_floor, (1.7, 0.0, 0.0))
    ranked = throw._candidates(p.arm, p.settings, target, p.projectile.radius_m, throw.CANDIDATES_SOLVED)
    preferred = next(throw._options(p.arm, p.settings, target, p.projectile, ranked))
    with pytest.raises(PlanRefused, match="unsafe: the arm would come within"):
        throw._plan_release(p.arm, target, HOME, p.settings, p.workspace, p.velocity_limit, preferred)
    plan = p.plan(target, HOME)
    assert not (np.array_equal(plan.release.position, preferred.candidate.p)
                and plan.release.elevation_rad == preferred.rv.elevation_rad)
    assert envelope.check(plan.trajectory, p.arm, p.velocity_limit, p.workspace).ok
    assert plan.envelope.min_height_m >= 0.6
    landing = fly(plan.release.position, plan.release.velocity, p.projectile, target.plane).landing
    assert np.linalg.norm(landing - target.position) < 1e-3


def test_envelope_refuses_a_plan_beyond_the_fence():
    tight = RIG.model_copy(update={"workspace": RIG.workspace.model_copy(update={"fence_radius_m": 0.7})})
    with pytest.raises(PlanRefused, match="fence radius"):
        planner_for(tight).plan(target_from(tight, (1.7, 0.0, 0.0)), HOME)


def test_slower_joints_refuse_far_targets():
    slow = RIG.model_copy(update={"arm": RIG.arm.model_copy(update={"speed_fraction": 0.4})})
    with pytest.raises(PlanRefused, match="of what the joints may give"):
        planner_for(slow).plan(target_from(slow, (2.2, 0.0, 0.0)), HOME)


def test_a_high_wall_board_gets_the_release_acceleration_the_swing_can_arrive_with(planner):
    # 1.15 m up, all of the ball's own acceleration at release would have joint 2 decelerate at 10.8 rad/s² into
    # 2.70 rad/s: jerk-limited, it would pass 2.89 rad/s (limit 2.83) just before, a swing Ruckig refuses
    plan = planner.plan(target_from(RIG, (1.7, 0.0, 1.15), (-1.0, 0.0, 0.0)), HOME)
    r, motion = plan.release, planner.settings.motion
    assert arrival_problem(r.qd, r.qdd, motion) is None
    assert 0 < r.accel_match < 0.2
    assert np.linalg.norm(plan.predicted_landing - plan.target.position) < 1e-3


def test_arrival_share_is_the_bound_ruckig_applies():
    motion = MotionLimits(np.full(6, 2.83), np.full(6, 12.0), np.full(6, 300.0))
    qd = np.array([0.0, 2.7, -1.0, 0.5, 0.0, 0.0])
    qdd = np.array([1.0, -10.8, 4.0, 11.0, 0.0, 0.0])
    assert arrival_problem(qd, qdd, motion) == ("joint 2 would pass 2.89 rad/s, above its limit 2.83, on its way "
                                                "to 2.70 rad/s at 10.8 rad/s²")
    with pytest.raises(TrajectoryError, match="joint 2 would pass 2.89 rad/s"):
        reach(np.zeros(6), np.ones(6), qd, qdd, motion)
    s = throw.arrival_share(qd, qdd, motion)
    assert s == pytest.approx(math.sqrt(2 * 300.0 * (2.83 - 2.7)) / 10.8, rel=1e-5)     # joint 2's room
    assert arrival_problem(qd, s * qdd, motion) is None
    reach(np.zeros(6), np.ones(6), qd, s * qdd, motion)        # Ruckig takes it …
    inp = ruckig.InputParameter(6)                              # … and refuses a little more, by its own test
    inp.target_position, inp.target_velocity, inp.target_acceleration = [1.0] * 6, list(qd), list(s * 1.001 * qdd)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [2.83] * 6, [12.0] * 6, [300.0] * 6
    with pytest.raises(ruckig.RuckigError, match="DoF 1 will inevitably have reached a velocity"):
        ruckig.Ruckig(6).calculate(inp, ruckig.Trajectory(6))


def test_a_state_ruckig_refuses_outright_is_a_trajectory_error():
    with pytest.raises(TrajectoryError, match=r"no jerk-limited trajectory to the target state: current position nan "
                                              r"of DoF 0 should be a valid number\.$"):
        reach(np.array([math.nan, 0, 0, 0, 0, 0]), np.zeros(6), np.zeros(6), np.zeros(6),
              MotionLimits(np.ones(6), np.ones(6), np.ones(6)))


def test_an_arm_position_that_is_not_a_number_is_refused(planner):
    q = HOME.copy()
    q[2] = math.nan
    with pytest.raises(PlanRefused, match=r"the arm's joint positions \(0, -1.9, nan, -1.571, -1.571, 0\) rad are "
                                          r"not numbers"):
        planner.plan(target_from(RIG, (1.7, 0.0, 0.0)), q)


def test_plan_dict_is_json_ready(planner):
    import json
    d = planner.plan(target_from(RIG, (1.5, 0.2, 0.0)), HOME).to_dict()
    back = json.loads(json.dumps(d))
    assert back["t_release_command"] < back["t_release_measured"]
    assert [s["name"] for s in back["segments"]] == ["approach", "swing", "brake"]
    assert math.isfinite(back["release"]["speed"])


@pytest.mark.parametrize("field, i", [("q", 1), ("qd", 4), ("qdd", 0)])
def test_envelope_refuses_setpoints_that_are_not_numbers(planner, field, i):
    # NaN fails every comparison, so without its own test a NaN setpoint would pass every limit
    plan = planner.plan(target_from(RIG, (1.7, 0.0, 0.0)), HOME)
    ts = np.arange(0.0, plan.trajectory.duration, 0.002)
    q, qd, qdd = (np.array(a) for a in zip(*(plan.trajectory.sample(t) for t in ts)))
    samples = {"q": q, "qd": qd, "qdd": qdd}
    samples[field][50, i] = np.nan
    report = envelope.check_samples(ts, samples["q"], samples["qd"], planner.arm, planner.velocity_limit,
                                    planner.workspace, qdd=samples["qdd"],
                                    acceleration_limit=planner.settings.motion.acceleration)
    name = {"q": "position", "qd": "speed", "qdd": "acceleration"}[field]
    assert not report.ok
    assert report.reason == f"joint {i + 1} {name} at t=0.100 s is nan (a setpoint must be a finite number)"
