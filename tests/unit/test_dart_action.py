"""DartBot's action (Table I), the paper's reward and episode rule, and the blended waypoint path the base throw
runs on."""
import math
import re

import numpy as np
import pytest

from throwctl.learn.env import EpisodeRule
from throwctl.plan.dart_throw import CENTRE, RANGES, DartAction
from throwctl.plan.trajectory import MotionLimits
from throwctl.plan.waypoints import pass_states, through

LIMITS = MotionLimits(np.full(6, 3.14), np.array([12.0, 12.0, 14.0, 20.0, 20.0, 20.0]),
                      np.array([300.0, 300.0, 300.0, 500.0, 500.0, 500.0]))


def test_the_policys_box_maps_onto_table_i_and_back():
    low, high = DartAction.from_unit(-np.ones(4)), DartAction.from_unit(np.ones(4))
    assert (math.degrees(low.psi_rad), low.height_m, math.degrees(low.angle_rad), low.release_s) == \
        pytest.approx((-2.0, -0.001, 0.0, 0.76))
    assert (math.degrees(high.psi_rad), high.height_m, math.degrees(high.angle_rad), high.release_s) == \
        pytest.approx((2.0, 0.001, 3.0, 0.84))
    assert CENTRE.release_s == pytest.approx(0.80) and CENTRE.psi_rad == 0.0
    a = np.array([0.3, -0.7, 0.1, 0.9])
    np.testing.assert_allclose(DartAction.from_unit(a).unit(), a, atol=1e-12)
    # outside the box: clipped onto the ranges, never beyond them
    far = DartAction.from_unit([5.0, -5.0, 2.0, -3.0])
    assert (far.psi_rad, far.height_m, far.angle_rad, far.release_s) == (RANGES[0][1], RANGES[1][0], RANGES[2][1],
                                                                          RANGES[3][0])


@pytest.mark.parametrize("rewards, over", [
    ([150.0, 140.0], False),              # never before the third throw
    ([-10.0, 60.0, 140.0], True),         # there: ≥ 135
    ([-10.0, 60.0, 10.0], True),          # refining failed: ≤ 20
    ([40.0, 60.0, 75.0], True),           # settled: changed by ≤ 20
    ([40.0, 60.0, 95.0], False),          # still improving by more than 20
    ([40.0, 60.0, 95.0, 110.0], True),
])
def test_the_episode_ends_by_the_papers_rule_from_the_third_throw(rewards, over):
    assert EpisodeRule().ends(rewards) is over


def _legs(traj):
    return [traj.start_of(n) for n in traj.names] + [traj.duration]



def test_an_action_written_in_table_is_units_reads_back_and_refuses_what_is_outside():
    a = DartAction.parse("0.5, -1, 0, 0.794")
    assert a.to_dict() == pytest.approx({"psi_deg": 0.5, "height_mm": -1.0, "angle_deg": 0.0, "release_s": 0.794})
    np.testing.assert_allclose(a.unit(), [0.25, -1.0, -1.0, -0.15], atol=1e-9)
    np.testing.assert_allclose(DartAction.parse("0,0,1.5,0.80").unit(), CENTRE.unit(), atol=1e-12)
    for text, why in (("0,0,1.5", "'0,0,1.5': four comma-separated values, psi_deg,height_mm,angle_deg,release_s"),
                      ("0,x,1.5,0.8", "height_mm 'x': not a number"),
                      ("0,-2,1.5,0.8", "height_mm -2: outside Table I's -1 to 1"),
                      ("0,0,1.5,0.9", "release_s 0.9: outside Table I's 0.76 to 0.84")):
        with pytest.raises(ValueError, match=f"^{re.escape(why)}$"):
            DartAction.parse(text)

def test_the_path_passes_every_waypoint_within_the_speed_and_rests_at_its_ends():
    w = np.array([[0.0, -1.0, 1.0, -1.2, 1.57, 0.0], [0.0, -1.3, 0.7, -1.1, 1.57, 0.0],
                  [0.0, -1.8, 0.2, -0.9, 1.57, 0.0], [0.0, -2.2, -0.4, -0.6, 1.57, 0.0]])
    traj = through(w, 3.14, LIMITS)
    for t, q in zip(_legs(traj), w):
        np.testing.assert_allclose(traj.sample(t)[0], q, atol=1e-9)
    ts = np.linspace(0.0, traj.duration, 2000)
    q, qd = traj.sample_many(ts)
    assert np.abs(qd).max() <= 3.14 + 1e-9
    np.testing.assert_allclose(qd[[0, -1]], 0.0, atol=1e-9)
    # smooth: no joint turns back between two waypoints it moves through one way (by more than Ruckig's
    # time-synchronised legs wiggle, µrad)
    for j in (1, 2):
        assert np.all(np.diff(q[:, j]) <= 1e-4)
    assert np.all(np.diff(q[:, 3]) >= -1e-4)


def test_waypoints_on_one_line_run_about_as_fast_as_the_single_leg():
    """The waypoints are passed at the speed a rest-to-rest motion along the whole path has there: seven points
    on a line take about as long as one leg from end to end (at full speed at every point, Ruckig would back up
    on the short legs; at rest at every point, it would stop six times)."""
    a, b = np.array([0.0, -0.7, 1.1, -1.2, 1.57, 0.0]), np.array([0.0, -2.3, -0.5, -0.6, 1.57, 0.0])
    one = through([a, b], 3.14, LIMITS).duration
    seven = through([a + k / 6 * (b - a) for k in range(7)], 3.14, LIMITS)
    assert seven.duration < 1.3 * one
    v, _ = pass_states(np.array([a + k / 6 * (b - a) for k in range(7)]), 3.14, LIMITS.acceleration, LIMITS.jerk)
    assert np.all(np.abs(v[1:-1, 1]) > 1.0)                          # moving through each inner waypoint
    q, _ = seven.sample_many(np.linspace(0.0, seven.duration, 1000))
    assert np.all(np.diff(q[:, 1]) <= 1e-4)                           # never backing up


def test_a_joint_that_turns_back_at_a_waypoint_passes_it_at_rest():
    w = np.array([[0.0] * 6, [0.5, 0.5, 0, 0, 0, 0], [0.0, 1.0, 0, 0, 0, 0]])
    v, _ = pass_states(w, 3.14, LIMITS.acceleration, LIMITS.jerk)
    assert v[1, 0] == 0.0 and v[1, 1] > 0.0
