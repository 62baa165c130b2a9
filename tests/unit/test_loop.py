"""throwctl.control.loop.Loop on the real simulated cell (MuJoCo, lock-step): cadence, release timing, stops."""
import math

import numpy as np
import pytest

from drivers.base import Clock, SetpointRejected
from throwctl.control.loop import DeadlineMissed, Loop, RunRefused

MEASURED, COMMANDED, GRIPPER = "/arm/joint_state/measured", "/arm/joint_state/commanded", "/gripper/command"
AMPLITUDE = np.array([0.2, 0.15, 0.2, 0.25, 0.25, 0.3])   # rad
OMEGA = 2 * math.pi * 1.0                                  # rad/s: peak joint speed ≈ 1.9 rad/s < π


def swing(q0):
    """Smooth motion from rest at q0: q0 + A(1 − cos ωt); joint speeds peak a quarter period in."""
    q0 = np.asarray(q0, float)

    def sample(t):
        c, s = math.cos(OMEGA * t), math.sin(OMEGA * t)
        return (q0 + AMPLITUDE * (1 - c)).tolist(), (AMPLITUDE * OMEGA * s).tolist(), \
            (AMPLITUDE * OMEGA ** 2 * c).tolist()

    return sample


def recorder():
    records = []
    return records, lambda topic, t, msg: records.append((topic, t, msg))


def stamps(records, topic):
    return [t for name, t, _ in records if name == topic]


def spy_setpoints(monkeypatch, world):
    """Every setpoint that reaches the world, with the device time it arrived (the world itself still runs)."""
    pushed = []
    original = world.push_setpoint

    def push(q, qd, qdd):
        pushed.append((world.time, np.array(q, float)))
        original(q, qd, qdd)

    monkeypatch.setattr(world, "push_setpoint", push)
    return pushed


def hold_and_check_at_rest(dev, q_stop, settle_s=0.5):
    """Step the clock with nobody commanding; the joints must come to rest near where the stop caught them."""
    world = dev.truth
    assert len(world._ref) == 0, "pending setpoints survived the stop"
    dev.clock.wait_until(world.time + settle_s)
    _, q1, qd1 = world.arm_state()
    dev.clock.wait_until(world.time + 0.1)
    _, q2, qd2 = world.arm_state()
    assert np.abs(qd1).max() < 1e-3 and np.abs(qd2).max() < 1e-3, qd2
    # (the joints are still creeping onto the hold point by a few µrad; an arm still following its
    # setpoints would have moved tens of mrad in these 0.1 s)
    assert np.abs(q2 - q1).max() < 1e-4, "the arm kept moving after the stop"
    # A stopped arm ends within its braking distance of where it was (≤ |qd|²/20 ≈ 0.2 rad at 2 rad/s),
    # not wherever the trajectory, or the extrapolation of its last setpoint, would have taken it.
    assert np.abs(q2 - q_stop).max() < 0.25


class LateClock(Clock):
    """The simulation clock, reporting an injected lateness per cycle index (as a loaded host would)."""

    def __init__(self, clock, period, late):
        self.clock, self.period, self.late = clock, period, late
        self.t0 = clock.now() + period          # the loop's first cycle: the clock's next instant

    def now(self):
        return self.clock.now()

    def wait_until(self, t):
        self.clock.wait_until(t)

    def lateness(self, t):
        return self.late(round((t - self.t0) / self.period))


class StaleClock(Clock):
    """A device clock whose measurements lag the cycle grid: waiting for t only brings samples up to t − lag."""

    def __init__(self, world, lag):
        self.world, self.lag = world, lag

    def now(self):
        return self.world.time

    def wait_until(self, t):
        self.world.step_until(t - self.lag)

    def lateness(self, t):
        return 0.0


# --------------------------------------------------------------------------------------------- cadence
def test_one_setpoint_per_period_on_the_device_clock(make_cell, monkeypatch):
    dev = make_cell()
    dev.clock.wait_until(0.0173)                      # start off the physics-step grid
    pushed = spy_setpoints(monkeypatch, dev.truth)
    records, record = recorder()
    period = dev.arm.period_s
    sample = swing(dev.arm.state().q)
    res = Loop(dev.arm, dev.gripper, dev.clock, record=record).run(sample, 0.2)

    assert res.cycles == 101 and not res.stopped_early and res.t_open_command is None
    commanded = stamps(records, COMMANDED)
    measured = stamps(records, MEASURED)
    assert len(commanded) == len(measured) == len(pushed) == res.cycles
    # the first cycle is the clock's next instant (the current one may have been served already)
    assert commanded[0] == res.t_start == pytest.approx(0.0173 + period, abs=1e-12)
    np.testing.assert_allclose(np.diff(commanded), period, rtol=0, atol=1e-12)
    # lock-step: each setpoint is sent at its cycle's instant, stamped with the measurement of that instant
    np.testing.assert_allclose([t for t, _ in pushed], commanded, rtol=0, atol=1e-9)
    np.testing.assert_allclose(measured, commanded, rtol=0, atol=1e-9)
    # and it is the trajectory sampled at that cycle's trajectory time
    for k in (0, 37, 100):
        np.testing.assert_allclose(pushed[k][1], sample(k * period)[0], rtol=0, atol=1e-12)
    assert dev.arm.state().t == pytest.approx(commanded[-1], abs=1e-9), "the loop ran the clock past its last cycle"


def test_back_to_back_runs_serve_each_instant_once(make_cell, monkeypatch):
    """A run starts at the clock's next instant: the cycle that ended the previous run served the current one
    (two setpoints for one instant reach a servo stream as two steps)."""
    dev = make_cell()
    pushed = spy_setpoints(monkeypatch, dev.truth)
    records, record = recorder()
    loop = Loop(dev.arm, dev.gripper, dev.clock, record=record)
    q0 = dev.arm.state().q
    for _ in range(3):
        loop.run(lambda _t: (q0, np.zeros(6), np.zeros(6)), 0.02)
    for topic in (MEASURED, COMMANDED):
        t = stamps(records, topic)
        assert len(t) == 3 * 11
        np.testing.assert_allclose(np.diff(t), dev.arm.period_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.diff([t for t, _ in pushed]), dev.arm.period_s, rtol=0, atol=1e-9)


def test_until_ends_the_run_early_and_counts_cycles(make_cell):
    dev = make_cell()
    records, record = recorder()
    t_start = dev.clock.now() + dev.arm.period_s          # the first cycle: the clock's next instant
    res = Loop(dev.arm, dev.gripper, dev.clock, record=record).run(
        swing(dev.arm.state().q), 1.0, until=lambda s: s.t >= t_start + 0.05 - 1e-9)
    assert res.stopped_early and res.cycles == 26
    assert len(stamps(records, COMMANDED)) == len(stamps(records, MEASURED)) == 26


# --------------------------------------------------------------------------------------------- release timing
@pytest.mark.parametrize("t_open, k_fire", [
    (0.0, 0),            # on the grid: fires at exactly that cycle
    (0.02, 10),
    (0.1, 50),
    (0.0201, 11),        # between two cycles: the next cycle, never the one before
    (0.0213, 11),
    (0.0219999, 11),
])
def test_gripper_fires_at_first_cycle_at_or_after_t_open(make_cell, t_open, k_fire):
    dev = make_cell(release_jitter_s=0.0)
    dev.clock.wait_until(0.0311)
    records, record = recorder()
    period = dev.arm.period_s
    res = Loop(dev.arm, dev.gripper, dev.clock, record=record).run(swing(dev.arm.state().q), 0.2, t_open=t_open)

    assert res.t_open_command == pytest.approx(res.t_start + k_fire * period, abs=1e-9)
    assert res.t_open_command >= res.t_start + t_open - 1e-9
    if k_fire * period == pytest.approx(t_open, abs=1e-12):
        assert abs(res.t_open_command - (res.t_start + t_open)) <= 1e-9
    opens = [(i, t, m) for i, (name, t, m) in enumerate(records) if name == GRIPPER]
    assert len(opens) == 1, "exactly one open command per run"
    i, t, msg = opens[0]
    assert msg["command"] == "open" and t == msg["t"] == res.t_open_command
    # in the cycle whose measured state first reached t_open (lock-step: the open is stamped with that state)
    measured = stamps(records, MEASURED)
    assert measured[k_fire] == pytest.approx(t, abs=1e-9), "opened in the wrong cycle"
    assert k_fire == 0 or measured[k_fire - 1] < res.t_start + t_open - 1e-9 <= measured[k_fire]
    # the gripper really was told then: the world's release is due one true delay later
    assert dev.gripper.state().t_command == res.t_open_command
    assert dev.truth.release_at == pytest.approx(res.t_open_command + 0.030, abs=1e-12)


def test_gripper_never_fires_when_t_open_is_past_the_run(make_cell):
    dev = make_cell()
    records, record = recorder()
    res = Loop(dev.arm, dev.gripper, dev.clock, record=record).run(swing(dev.arm.state().q), 0.1, t_open=0.103)
    assert res.t_open_command is None and not stamps(records, GRIPPER)
    assert dev.truth.release_at is None and dev.truth.holding


def test_release_follows_the_measured_timestamp_not_the_cycle_grid(make_cell):
    """Samples that arrive 1.4 ms behind the grid: t_open = 20 ms on the grid is first *measured* a cycle later."""
    dev = make_cell(release_jitter_s=0.0)
    dev.clock.wait_until(0.05)
    lag = 0.0014
    records, record = recorder()
    loop = Loop(dev.arm, dev.gripper, StaleClock(dev.truth, lag), record=record)
    res = loop.run(swing(dev.arm.state().q), 0.1, t_open=0.02)
    assert res.t_open_command == pytest.approx(res.t_start + 11 * 0.002 - lag, abs=1e-9)
    assert res.t_open_command >= res.t_start + 0.02
    (opened,) = stamps(records, GRIPPER)
    assert stamps(records, MEASURED)[11] == opened, "the open goes out in the cycle that first measured t_open"


# --------------------------------------------------------------------------------------------- stops
@pytest.mark.timeout(60)
def test_ctrl_c_mid_motion_stops_the_arm_and_keeps_the_samples(make_cell, monkeypatch):
    dev = make_cell()
    pushed = spy_setpoints(monkeypatch, dev.truth)
    records, record = recorder()
    period, k_stop = dev.arm.period_s, 80
    t_start = dev.clock.now() + period                    # the first cycle: the clock's next instant

    def on_cycle(t):
        if t >= t_start + k_stop * period - 1e-9:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Loop(dev.arm, dev.gripper, dev.clock, record=record).run(swing(dev.arm.state().q), 1.0, on_cycle=on_cycle)

    _, q_stop, qd_stop = dev.truth.arm_state()
    assert np.abs(qd_stop).max() > 0.5, "not interrupted mid-motion"
    n_pushed = len(pushed)
    assert n_pushed == k_stop + 1
    hold_and_check_at_rest(dev, q_stop)
    assert len(pushed) == n_pushed, "setpoints were sent after the interrupt"
    expected = t_start + period * np.arange(k_stop + 1)
    np.testing.assert_allclose(stamps(records, MEASURED), expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(stamps(records, COMMANDED), expected, rtol=0, atol=1e-9)


@pytest.mark.timeout(60)
def test_a_sampler_that_fails_anywhere_is_refused_before_anything_moves(make_cell, monkeypatch):
    """The loop samples the whole run before its first setpoint: a sampler that breaks 0.15 s in moves nothing."""
    dev = make_cell()
    pushed = spy_setpoints(monkeypatch, dev.truth)
    records, record = recorder()
    smooth = swing(dev.arm.state().q)

    def sample(t):
        if t >= 0.15 - 1e-9:
            raise RuntimeError("trajectory sampler broke")
        return smooth(t)

    with pytest.raises(RuntimeError, match="sampler broke"):
        Loop(dev.arm, dev.gripper, dev.clock, record=record).run(sample, 1.0)
    assert pushed == [] and records == []


def breaks_at(n: int):
    """An on_cycle observer that raises at the n-th cycle."""
    cycles = []

    def on_cycle(t):
        cycles.append(t)
        if len(cycles) == n:
            raise RuntimeError("the observer broke")
    return on_cycle


def test_an_exception_mid_run_stops_the_arm_and_propagates(make_cell):
    dev = make_cell()
    records, record = recorder()
    with pytest.raises(RuntimeError, match="observer broke"):
        Loop(dev.arm, dev.gripper, dev.clock, record=record).run(swing(dev.arm.state().q), 1.0,
                                                                 on_cycle=breaks_at(75))
    _, q_stop, qd_stop = dev.truth.arm_state()
    assert np.abs(qd_stop).max() > 0.5
    hold_and_check_at_rest(dev, q_stop)
    assert len(stamps(records, COMMANDED)) == 75


@pytest.mark.parametrize("bad_t", [float("nan"), -0.5, float("inf")])
def test_a_measured_time_that_cannot_be_true_stops_the_arm(make_cell, monkeypatch, bad_t):
    """The release timing and the record both need the measured time: a device that reports NaN, a negative or
    an infinite one is stopped at that cycle, and the cycles before it are recorded."""
    from drivers.base import BadMeasurement
    dev = make_cell()
    records, record = recorder()
    calls = []
    original = dev.arm.state_into

    def state_into(q, qd):
        s = original(q, qd)
        calls.append(s.t)
        return type(s)(bad_t, s.q, s.qd) if len(calls) == 60 else s

    monkeypatch.setattr(dev.arm, "state_into", state_into)
    with pytest.raises(BadMeasurement, match=r"measured state has time .* \(cycle 59\): the arm was stopped"):
        Loop(dev.arm, dev.gripper, dev.clock, record=record).run(swing(dev.arm.state().q), 1.0)
    _, q_stop, qd_stop = dev.truth.arm_state()
    hold_and_check_at_rest(dev, q_stop)
    assert stamps(records, MEASURED) == calls[:59]
    assert len(stamps(records, COMMANDED)) == 59


def test_a_record_callable_gets_the_run_after_the_stream_has_ended(make_cell, monkeypatch):
    """A record callable that is not a Recorder gets a run's joint states when the run closes: after the arm's
    finish_servo, so that delivering thousands of messages never delays the end of the stream; an error in it
    never hides the run's own."""
    dev = make_cell()
    events = []
    monkeypatch.setattr(dev.arm, "finish_servo", lambda: events.append("finish_servo"))

    def record(topic, t, msg):
        if topic == MEASURED and (not events or events[-1] != MEASURED):
            events.append(MEASURED)
    loop = Loop(dev.arm, dev.gripper, dev.clock, record=record)
    loop.run(swing(dev.arm.state().q), 0.2)
    assert events == ["finish_servo", MEASURED]

    def broken(topic, t, msg):
        raise OSError("the record is broken")
    with pytest.raises(RuntimeError, match="observer broke"):
        Loop(dev.arm, dev.gripper, dev.clock, record=broken).run(swing(dev.arm.state().q), 0.5,
                                                                 on_cycle=breaks_at(20))


@pytest.mark.timeout(60)
@pytest.mark.parametrize("max_streak", [3, 5])
def test_streak_of_missed_deadlines_raises_and_stops_the_arm(make_cell, monkeypatch, max_streak):
    dev = make_cell()
    dev.clock.wait_until(0.01)
    period = dev.arm.period_s
    pushed = spy_setpoints(monkeypatch, dev.truth)
    # from cycle 60 on (mid-motion), every wall reading is 3 periods later than the one before
    clock = LateClock(dev.clock, period, lambda k: 3 * period * max(0, k - 59))
    records, record = recorder()
    loop = Loop(dev.arm, dev.gripper, clock, record=record, max_missed_streak=max_streak)
    with pytest.raises(DeadlineMissed, match=f"missed {max_streak} control periods in a row"):
        loop.run(swing(dev.arm.state().q), 1.0)
    # cycles 0..59 on time, 60.. late: the streak completes at cycle 59 + max_streak, before its setpoint
    assert len(pushed) == len(stamps(records, COMMANDED)) == 59 + max_streak
    _, q_stop, qd_stop = dev.truth.arm_state()
    assert np.abs(qd_stop).max() > 0.5
    hold_and_check_at_rest(dev, q_stop)


def test_isolated_late_cycles_are_counted_but_do_not_stop(make_cell):
    dev = make_cell()
    period = dev.arm.period_s
    late = {5: 3 * period, 20: 3 * period, 21: 2.5 * period, 40: 3 * period, 41: 3 * period, 42: 1.5 * period,
            43: 4 * period,             # four in a row: one short of the default streak of 5
            60: 0.5 * period, 61: 0.9 * period}    # late, but within a period: not a missed deadline
    clock = LateClock(dev.clock, period, lambda k: late.get(k, 0.0))
    loop = Loop(dev.arm, dev.gripper, clock)
    res = loop.run(swing(dev.arm.state().q), 0.2)
    assert res.cycles == 101 and not res.stopped_early
    assert res.missed_deadlines == 7
    assert res.max_late_s == pytest.approx(4 * period, abs=1e-9)


def test_a_slow_host_is_never_late_in_lock_step(make_cell):
    import time as _time
    dev = make_cell()
    res = Loop(dev.arm, dev.gripper, dev.clock).run(swing(dev.arm.state().q), 0.1,
                                                     on_cycle=lambda t: _time.sleep(0.003))
    assert res.cycles == 51 and res.missed_deadlines == 0 and res.max_late_s == 0.0


def test_paced_clock_reports_wall_lateness(make_cell):
    import time as _time
    from drivers.sim.backends import SimClock
    dev = make_cell()
    clock = SimClock(dev.truth, paced=True)
    t0 = clock.now()

    def stall(t):                       # the host stalls for 5 ms in five cycles from cycle 20 on
        if 20 <= round((t - t0) / 0.002) < 25:
            _time.sleep(0.005)

    res = Loop(dev.arm, dev.gripper, clock, max_missed_streak=1000).run(swing(dev.arm.state().q), 0.1,
                                                                         on_cycle=stall)
    assert res.missed_deadlines >= 5 and res.max_late_s >= 0.005


@pytest.mark.timeout(60)
@pytest.mark.parametrize("bad, value, why", [
    ("position", 3.3, "joint 3 position 3.300 rad outside"),       # the elbow's limit is ±π
    ("velocity", 4.0, "joint 1 speed 4.000 rad/s above"),           # the speed limit is π rad/s
    ("position", float("nan"), "joint 3 position is not a number"),
    ("velocity", float("nan"), "joint 1 speed is not a number"),
])
def test_a_stream_with_a_setpoint_outside_the_limits_is_refused_before_its_first(make_cell, monkeypatch, bad, value,
                                                                                   why):
    """Setpoint 40 of the run breaks a limit: the loop names it and sends none of the run, not the 40 before it."""
    dev = make_cell()
    world, arm = dev.truth, dev.arm
    pushed = spy_setpoints(monkeypatch, world)
    smooth = swing(arm.state().q)
    k_bad = 40

    def sample(t):
        q, qd, qdd = smooth(t)
        if t >= k_bad * arm.period_s - 1e-9:
            if bad == "position":
                q[2] = value
            else:
                qd[0] = value
        return q, qd, qdd

    q_before = world.arm_state()[1]
    prepared = []
    monkeypatch.setattr(arm, "prepare_servo", lambda: prepared.append(True))
    with pytest.raises(RunRefused, match=f"setpoint {k_bad} of 501 \\(t = 0.080 s\\) breaks the arm's limits, "
                                         "nothing sent: " + why):
        Loop(arm, dev.gripper, dev.clock).run(sample, 1.0)
    assert pushed == []
    assert prepared == [], "refused after prepare_servo (over RTDE: with the controller's watchdog armed)"
    dev.clock.wait_until(world.time + 0.1)
    np.testing.assert_allclose(world.arm_state()[1], q_before, atol=1e-3)     # (it settles a few 1e-5 rad)


def test_the_driver_refuses_a_setpoint_outside_the_limits_itself(make_cell, monkeypatch):
    """Below the loop's check of a whole run: a setpoint sent to the sim arm directly is checked too."""
    dev = make_cell()
    pushed = spy_setpoints(monkeypatch, dev.truth)
    q = dev.arm.state().q.copy()
    q[2] = 3.3
    with pytest.raises(SetpointRejected, match="joint 3 position 3.300 rad outside"):
        dev.arm.servo(q, np.zeros(6), np.zeros(6))
    with pytest.raises(SetpointRejected, match="joint 1 speed 4.000 rad/s above"):
        dev.arm.servo(dev.arm.state().q, np.array([4.0, 0, 0, 0, 0, 0]), np.zeros(6))
    assert pushed == []


def test_paced_clock_does_not_race_after_a_pause():
    """Between throws the simulation stands still; a paced clock then resumes at wall speed, not flat out."""
    import time as _time
    from drivers.registry import open_devices
    from throwctl.rig import load_rig
    rig = load_rig()
    rig = rig.model_copy(update={"sim": rig.sim.model_copy(update={"paced": True})})
    clock = open_devices(rig.device_set()).clock
    t = clock.now()
    for _ in range(10):
        t += 0.002
        clock.wait_until(t)
    _time.sleep(0.3)                    # the operator thinks
    w0 = _time.perf_counter()
    clock.begin_run()                   # a new run starts (as Loop.run says)
    for _ in range(100):                # 0.2 s of simulation
        t += 0.002
        clock.wait_until(t)
    assert _time.perf_counter() - w0 > 0.15


def test_joint_limits_refuse_what_is_not_one_finite_number_per_joint():
    from drivers.ur5e import spec
    limits, nan, inf = spec.limits(), float("nan"), float("inf")
    zero = [0.0] * 6
    assert limits.check(zero, zero) is None and limits.check(np.zeros(6), np.ones(6)) is None
    assert limits.check([0, nan, 0, 0, 0, 0]) == "joint 2 position is not a number"
    assert limits.check(zero, [0, 0, 0, 0, 0, nan]) == "joint 6 speed is not a number"
    assert limits.check([inf, 0, 0, 0, 0, 0]).startswith("joint 1 position inf rad outside")
    assert limits.check(zero, [0, 0, -inf, 0, 0, 0]).startswith("joint 3 speed inf rad/s above")
    assert limits.check(zero[:5]) == "5 joint positions for a 6-joint arm"
    assert limits.check(zero, zero + [0.0]) == "6 joint positions and 7 speeds for a 6-joint arm"


def test_the_first_broken_of_many_setpoints_is_the_one_check_would_name():
    from drivers.ur5e import spec
    limits, zero = spec.limits(), [0.0] * 6
    good = (zero, zero, zero)
    assert limits.first_broken([good] * 10) is None
    fast = (zero, [0, 0, 0, 0, 4.0, 0], zero)
    assert limits.first_broken([good] * 3 + [fast] + [good] + [fast]) == (3, limits.check(*fast[:2]))
    assert limits.first_broken([good, good, (zero, [float("-inf")] + zero[1:], zero)])[0] == 2
    # not the same shape every time (the vectorised test cannot run): still found, one by one
    assert limits.first_broken([good, (zero[:5], zero, zero), good]) == (1, "5 joint positions and 6 speeds for a "
                                                                            "6-joint arm")
