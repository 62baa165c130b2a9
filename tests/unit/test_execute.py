"""The throw executor without a session (recording off) and the loop's streaming run, on the real simulated cell
(MuJoCo, lock-step)."""
import math

import numpy as np
import pytest

from throwctl.control.loop import Loop, SetpointRefused
from throwctl.execute import Executor, target_from
from throwctl.plan.planner import Timing, planner_for
from throwctl.rig import load_rig

RIG = load_rig()
MEASURED, COMMANDED = "/arm/joint_state/measured", "/arm/joint_state/commanded"


def spy_servo(monkeypatch, arm):
    sent = []
    original = arm.servo

    def servo(q, qd, qdd):
        sent.append(np.array(q, float))
        original(q, qd, qdd)
    monkeypatch.setattr(arm, "servo", servo)
    return sent


# --------------------------------------------------------------------------------------------- executor
@pytest.mark.timeout(120)
def test_the_executor_throws_with_recording_off(make_cell):
    """A plan executed on open devices with no session and no recorder: it lands on the target (within the
    accuracy the session's throws hold), the loop builds no journal, and the result says what happened."""
    dev = make_cell()
    planner = planner_for(RIG)
    ex = Executor(dev, RIG)                             # no camera, no record
    assert ex.loop.journal is None, "a loop that records nothing builds nothing to record"
    for k, aim in enumerate([(1.7, 0.0, 0.0), (1.45, 0.3, 0.0)]):
        target = target_from(RIG, aim)
        plan = planner.plan(target, dev.arm.state().q)
        r = ex.throw(k, target, plan)
        assert r.landing_source == "sim_truth" and r.landing is not None
        assert r.error_m < 0.02 and r.hit, r.error_m
        assert r.commanded_t is not None and r.actual_t > r.commanded_t      # opened, then the ball left
        assert r.loop.measured is None                                       # not asked to keep them
        dev.arm.move_to(RIG.arm.home_q_rad)


@pytest.mark.timeout(120)
def test_kept_states_are_the_run_s_measured_states(make_cell):
    """keep_states: every cycle's measured state, with or without a recorder (calibration fits them)."""
    dev = make_cell()
    plan = planner_for(RIG).plan(target_from(RIG, (1.7, 0.0, 0.0)), dev.arm.state().q)
    r = Executor(dev, RIG).throw(0, plan.target, plan, keep_states=True)
    m = r.loop.measured
    assert m.t.shape == (r.loop.cycles,) and m.q.shape == m.qd.shape == (r.loop.cycles, 6)
    np.testing.assert_allclose(np.diff(m.t), dev.arm.period_s, atol=1e-9)     # one per cycle, lock-step
    assert m.t[0] == pytest.approx(r.loop.t_start)
    # the measured arm passes the release state about the tracking lag after it was commanded
    k = int(round(plan.t_release_measured / dev.arm.period_s))
    np.testing.assert_allclose(m.q[k], plan.release.q, atol=0.02)


@pytest.mark.timeout(120)
def test_a_plan_timed_with_another_delay_commands_the_release_that_much_earlier(make_cell):
    """The calibration is an argument of the plan: 20 ms more delay, the open command 20 ms earlier (one grid
    cycle either way), and the planner's own timing unchanged."""
    planner = planner_for(RIG)
    target = target_from(RIG, (1.7, 0.0, 0.0))
    q = np.array(RIG.arm.home_q_rad)
    a = planner.plan(target, q)
    later = Timing(planner.timing.release_delay_s + 0.020, planner.timing.tracking_lag_s)
    b = planner.plan(target, q, later)
    assert b.release_delay_s == pytest.approx(a.release_delay_s + 0.020)
    assert (a.t_release + a.tracking_lag_s - a.release_delay_s) - (b.t_release + b.tracking_lag_s
                                                                    - b.release_delay_s) == pytest.approx(0.020)
    assert planner.plan(target, q).release_delay_s == a.release_delay_s


# --------------------------------------------------------------------------------------------- streaming run
def _hold_then_drift(q0, bad_cycle: int | None, period: float):
    """A controller that moves joint 1 slowly from q0, and at `bad_cycle` asks for joint 2 far past its limit."""
    q0 = np.asarray(q0, float)

    def controller(t, state):
        k = int(round(t / period))
        q = q0.copy()
        q[0] += 0.05 * math.sin(math.pi * t)
        if k == bad_cycle:
            q[1] = 7.0                                 # beyond ±2π
        return q.tolist(), [0.0] * 6, [0.0] * 6
    return controller


@pytest.mark.timeout(60)
def test_a_streaming_run_stops_on_a_bad_setpoint_before_sending_it(make_cell, monkeypatch):
    dev = make_cell()
    sent = spy_servo(monkeypatch, dev.arm)
    stopped = []
    stop = dev.arm.stop
    monkeypatch.setattr(dev.arm, "stop", lambda: (stopped.append(True), stop()))
    loop = Loop(dev.arm, dev.gripper, dev.clock)
    q0 = dev.arm.state().q
    with pytest.raises(SetpointRefused, match=r"setpoint for cycle 40 .* not sent; the arm was stopped: "
                                              r"joint 2 position 7.000"):
        loop.stream(_hold_then_drift(q0, 40, dev.arm.period_s), 1.0)
    assert len(sent) == 40, "cycles 0-39 sent, the bad one never"
    assert all(abs(q[1] - q0[1]) < 1e-9 for q in sent)
    assert stopped, "the arm was stopped"


@pytest.mark.timeout(60)
def test_a_streaming_run_is_recorded_like_a_planned_one(make_cell):
    """Each cycle's commanded message is the setpoint the controller decided, measured and commanded one per
    cycle; `until` ends the stream early."""
    dev = make_cell()
    records = []
    loop = Loop(dev.arm, dev.gripper, dev.clock, record=lambda topic, t, msg: records.append((topic, t, msg)))
    q0 = dev.arm.state().q
    controller = _hold_then_drift(q0, None, dev.arm.period_s)
    seen = []

    def until(state):
        seen.append(state.t)
        return len(seen) == 100
    res = loop.stream(controller, 2.0, until=until, tag=7)
    assert res.cycles == 100 and res.stopped_early
    commanded = [m for topic, _, m in records if topic == COMMANDED]
    measured = [m for topic, _, m in records if topic == MEASURED]
    assert len(commanded) == len(measured) == 100
    for k, m in enumerate(commanded):
        q, _, _ = controller(k * dev.arm.period_s, None)
        np.testing.assert_allclose(m["q"], q, atol=1e-12)
        assert m["throw"] == 7 and m["t"] == pytest.approx(res.t_start + k * dev.arm.period_s)
    assert [m["t"] for m in measured] == pytest.approx(seen)


@pytest.mark.timeout(60)
def test_a_streaming_run_releases_on_the_measured_clock(make_cell):
    dev = make_cell()
    dev.gripper.grasp()
    records = []
    loop = Loop(dev.arm, dev.gripper, dev.clock, record=lambda topic, t, msg: records.append((topic, t, msg)))
    res = loop.stream(_hold_then_drift(dev.arm.state().q, None, dev.arm.period_s), 0.2, t_open=0.1)
    assert res.t_open_command == pytest.approx(res.t_start + 0.1, abs=1e-9)
    assert [m["command"] for topic, _, m in records if topic == "/gripper/command"] == ["open"]
