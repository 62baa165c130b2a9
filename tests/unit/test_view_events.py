"""The per-throw result line in the viewer's /events: a throw no camera scored is not shown as a miss."""
from throwctl.view.events import result_text


def test_a_throw_with_a_landing_says_hit_or_miss_where_and_how_far():
    r = {"landing": [1.7, 0.012, 0.75], "landing_source": "kinect.sim", "hit": True, "error_m": 0.0123}
    assert result_text(0, r) == "throw 0: hit, landing (1.700, 0.012, 0.750) (kinect.sim), 12.3 mm from the target"
    assert result_text(1, {**r, "hit": False}).startswith("throw 1: miss, landing")


def test_a_throw_no_camera_scored_says_no_landing_seen_and_why():
    r = {"landing": None, "landing_source": "kinect.sim", "hit": False, "error_m": None,
         "camera": {"found": False, "reason": "object still moving"}}
    assert result_text(2, r) == "throw 2: no landing seen (kinect.sim): object still moving"
    assert result_text(3, {"landing": None, "landing_source": "none"}) == "throw 3: no landing seen (none)"


def test_the_sessions_own_reason_comes_first():
    r = {"landing": None, "landing_source": "mujoco", "camera": None,
         "unseen_reason": "mujoco saw no release: the object stayed in the gripper"}
    assert result_text(4, r) == ("throw 4: no landing seen (mujoco): mujoco saw no release: the object stayed in "
                                 "the gripper")
