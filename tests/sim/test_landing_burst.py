"""The landing camera's burst on the simulated cell: real throws (Session.throw: plan, loop, release, MuJoCo's
flight and bounce), real renders (colour and depth), the touch-down found from the frames round the predicted
landing on floor bins that do not hold the ball (it sinks into the soft plate, hops and rolls on), against the
simulation's touch-down; a sticky board still scored where the ball stays. Renders are the cost: a reference
and seven burst frames per floor throw."""
import math

import numpy as np
import pytest

from throwctl.execute import target_from
from throwctl.record.reader import open_session
from throwctl.record.topics import IMAGE_TOPIC
from throwctl.replay import ReplayError, replay_perception
from throwctl.rig import load_rig
from throwctl.session import Session

FLOOR = (0.0, 0.0, 1.0)
BINS = [(1.2, 0.0, 0.0), (1.7, 0.5, 0.0), (2.2 * math.cos(math.radians(-30)), 2.2 * math.sin(math.radians(-30)), 0.0),
        (1.5, -0.2, 0.0)]


@pytest.fixture(scope="module")
def rig():
    return load_rig()                     # its camera: kinect.sim, colour and depth, a 7-frame burst at 30 fps


@pytest.fixture(scope="module")
def floor_throws(rig, tmp_path_factory):
    out = []
    with Session(rig, out_dir=tmp_path_factory.mktemp("burst"), verb="test", seed=3) as s:
        for position in BINS:
            r = s.throw(target_from(rig, position, FLOOR, sticky=False))
            rest, _ = s.devices.truth.projectile_pose()
            out.append((r, rest.copy(), s.path))
    return out


@pytest.mark.timeout(300)
def test_touch_down_on_bins_that_do_not_hold_the_ball(floor_throws):
    """Four throws at floor bins 1.2–2.2 m out: every one seen by its touch-down, within 5 mm of the
    simulation's on average and 1 cm at worst, while the ball ended centimetres away from where it touched."""
    errors, moved = [], []
    for r, rest, _ in floor_throws:
        assert r.camera["method"] == "impact", r.camera["reason"]
        assert r.landing is not None and r.landing_truth is not None
        errors.append(float(np.linalg.norm(r.landing_camera - r.landing_truth)))
        moved.append(float(np.linalg.norm((rest - r.landing_truth)[:2])))
        fit = r.camera["impact"]
        assert fit["source"] == "depth" and fit["before"] >= 2 and fit["after"] >= 1 and fit["rms_m"] < 0.002
        assert abs(fit["t"] - (r.actual_t + r.plan["flight_time_s"])) < 0.05       # the touch near the plan's
        assert r.hit == (r.error_m <= r.target.radius)
    e = np.array(errors)
    print(f"\ncamera vs touch-down over {len(e)} floor throws: mean {1e3 * e.mean():.2f} mm, "
          f"max {1e3 * e.max():.2f} mm; the ball moved on {1e2 * min(moved):.0f}–{1e2 * max(moved):.0f} cm")
    assert e.mean() <= 0.005 and e.max() <= 0.010
    assert min(moved) > 0.03              # the resting place is not the landing: the test means something


def test_the_burst_is_recorded_and_frames_after_are_not_needed(floor_throws):
    r, _, path = floor_throws[0]
    assert r.camera["frames"] == 7 and len(r.camera["impact"]["track"]) >= 5
    assert r.camera["timing_ms"]["fit_ms"] < 1000
    log = open_session(path)
    roles = [m["role"] for m in log.messages(IMAGE_TOPIC) if m["throw"] == r.index]
    assert roles.count("burst") == 7 and "after" not in roles
    # its perception cannot be re-run from the colour frames the recording keeps: said, not guessed
    with pytest.raises(ReplayError, match="seen in a burst of frames round its touch-down"):
        replay_perception(log, r.index, load_rig())


@pytest.mark.timeout(120)
def test_a_sticky_board_is_still_scored_where_the_ball_stays(rig, tmp_path):
    """A board that holds the ball: no burst, the frames after the landing, the camera on the truth."""
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        r = s.throw(target_from(rig, (1.7, 0.1, 0.8), (-1.0, 0.0, 0.0), sticky=True))
    assert r.camera["method"] == "rest" and r.camera["impact"] is None and r.camera["frames"] == 3
    assert np.linalg.norm(r.landing_camera - r.landing_truth) < 0.001
