"""Ruckig trajectories: reaching a state with velocity, braking, and vectorised sampling equal to Ruckig's own."""
import numpy as np
import pytest

from throwctl.plan.trajectory import JointTrajectory, MotionLimits, brake, reach

LIM = MotionLimits(np.full(3, 3.0), np.full(3, 12.0), np.full(3, 300.0))


def test_reach_hits_target_state_and_respects_limits():
    t = reach([0, 0.2, -0.1], [0.8, -0.3, 0.4], [2.0, -1.0, 0.5], [-3.0, 0.0, 1.0], LIM)
    q, qd, qdd = t.at_time(t.duration)
    assert np.allclose(q, [0.8, -0.3, 0.4]) and np.allclose(qd, [2.0, -1.0, 0.5]) and np.allclose(qdd, [-3, 0, 1])
    traj = JointTrajectory([("swing", t)])
    _, vel = traj.sample_many(np.linspace(0, traj.duration, 500))
    assert np.abs(vel).max() <= 3.0 + 1e-9


def test_brake_ends_at_rest():
    t = brake([0.5, 0.0, 0.0], [2.5, -2.0, 0.3], [4.0, 0.0, -2.0], LIM)
    _, qd, qdd = t.at_time(t.duration)
    assert np.allclose(qd, 0, atol=1e-9) and np.allclose(qdd, 0, atol=1e-9)


@pytest.mark.parametrize("hold", [0.0, 0.0013])
def test_vectorised_sampling_equals_ruckig(hold):
    a = reach([0, 0, 0], [1.0, -0.5, 0.2], [0, 0, 0], [0, 0, 0], LIM.scaled(0.5, 0.25))
    b = reach([1.0, -0.5, 0.2], [1.4, 0.0, 0.1], [2.0, 1.0, -0.5], [-2.0, 0.0, 0.0], LIM)
    c = brake([1.4, 0.0, 0.1], [2.0, 1.0, -0.5], [-2.0, 0.0, 0.0], LIM)
    traj = JointTrajectory([("approach", a), ("swing", b), ("brake", c)], hold_s=hold)
    ts = np.linspace(0, traj.duration, 777)
    q, qd = traj.sample_many(ts)
    for i, t in enumerate(ts):
        ref_q, ref_qd, _ = traj.sample(t)
        assert np.allclose(q[i], ref_q, atol=1e-9) and np.allclose(qd[i], ref_qd, atol=1e-9)
    assert traj.start_of("swing") == pytest.approx(hold + a.duration)
    lo, hi = traj.position_range()
    assert np.all(lo <= q.min(axis=0) + 1e-9) and np.all(hi >= q.max(axis=0) - 1e-9)


def test_segment_sampling_equals_sampling_by_time():
    a = reach([0, 0, 0], [1.0, -0.5, 0.2], [0, 0, 0], [0, 0, 0], LIM.scaled(0.5, 0.25))
    b = reach([1.0, -0.5, 0.2], [1.4, 0.0, 0.1], [2.0, 1.0, -0.5], [-2.0, 0.0, 0.0], LIM)
    traj = JointTrajectory([("approach", a), ("swing", b)], hold_s=0.003)
    ts, q, qd = traj.sample_segments({"approach": 0.03}, 0.01)
    assert ts[0] == 0.0 and ts[-1] == traj.duration and np.all(np.diff(ts) > 0)
    assert np.diff(ts[ts < traj.start_of("swing")][1:]).max() == pytest.approx(0.03)
    ref_q, ref_qd = traj.sample_many(ts)
    assert np.allclose(q, ref_q, atol=1e-9) and np.allclose(qd, ref_qd, atol=1e-9)
