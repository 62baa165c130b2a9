"""End-to-end throws on the simulated cell: accuracy, determinism, and what a throw records."""
import math

import numpy as np
import pytest

from throwctl.record.reader import open_session
from throwctl.rig import load_rig
from throwctl.execute import target_from
from throwctl.session import Session


def floor_targets():
    out = []
    for dist in (1.2, 1.45, 1.7, 1.95, 2.2):
        for az in (-30.0, 0.0, 30.0):
            a = math.radians(az)
            out.append(((dist * math.cos(a), dist * math.sin(a), 0.0), (0.0, 0.0, 1.0)))
    return out


BOARD_TARGETS = [((1.7, y, z), (-1.0, 0.0, 0.0))
                 for y, z in ((0.0, 0.75), (0.1, 0.65), (-0.1, 0.85), (0.2, 0.8), (-0.2, 0.7))]


@pytest.fixture(scope="module")
def accuracy_session(tmp_path_factory):
    rig = load_rig()
    out = tmp_path_factory.mktemp("logs")
    with Session(rig, out_dir=out, verb="test") as s:
        for pos, normal in floor_targets() + BOARD_TARGETS:
            s.throw(target_from(rig, pos, normal))
    return s


@pytest.mark.timeout(300)
def test_landing_error_within_bar_over_floor_and_board(accuracy_session):
    """Built-in rig (true delay 30 ms, 2 ms jitter, calibrated = true mean), landings as the camera saw them:
    mean ≤ 2 cm, none worse than 4 cm, over 15 floor bins and 5 spots on the board."""
    errors = [r.error_m for r in accuracy_session.throws]
    assert len(errors) == 20 and None not in errors
    assert np.mean(errors) <= 0.02, errors
    assert max(errors) <= 0.04, errors
    assert all(r.hit for r in accuracy_session.throws)
    board = accuracy_session.throws[-len(BOARD_TARGETS):]
    assert all(abs(r.landing[0] - 1.7) < 1e-3 for r in board), "board throws land on the board plane"


def test_camera_sees_every_landing_where_it_really_was(accuracy_session):
    """The built-in rig has the simulated Kinect: `landing` is what the camera saw, `landing_truth` the sim's."""
    gaps = []
    for r in accuracy_session.throws:
        assert r.landing_source == "kinect.sim" and r.camera["found"], r.camera
        assert np.array_equal(r.landing, r.landing_camera)
        gaps.append(np.linalg.norm(r.landing_camera - r.landing_truth))
    assert np.mean(gaps) <= 0.005 and max(gaps) <= 0.015, gaps


def test_release_times_are_consistent(accuracy_session):
    for r in accuracy_session.throws:
        # the command goes out the calibrated delay before the planned release, on the control grid
        assert r.commanded_t == pytest.approx(r.planned_t - 0.030, abs=1e-9)
    # the true release scatters by the rig's 2 ms jitter (std) around the plan, with no bias: a delay left
    # uncompensated, or compensated twice, would move the mean by milliseconds
    off = np.array([r.actual_t - r.planned_t for r in accuracy_session.throws])
    assert abs(off.mean()) < 1.5e-3 and 1.2e-3 < off.std(ddof=1) < 3e-3, off


def test_session_mcap_has_channels_and_500hz_state(accuracy_session):
    log = open_session(accuracy_session.path)
    counts = log.summary
    for topic in ("/arm/joint_state/measured", "/arm/joint_state/commanded", "/gripper/command",
                  "/gripper/release", "/projectile/pose", "/throw/plan", "/throw/result", "/loop/stats",
                  "/camera/landing/image", "/camera/landing/calibration", "/camera/landing/detection"):
        assert counts.get(topic, 0) > 0, topic
    n = len(accuracy_session.throws)
    assert counts["/camera/landing/detection"] == n and counts["/camera/landing/image"] >= 4 * n
    assert counts["/throw/plan"] == n and counts["/throw/result"] == n and counts["/gripper/release"] == n
    assert log.metadata["backends"] == {"arm": "ur5e.sim", "gripper": "gripper.sim", "camera": "kinect.sim"}
    assert "mujoco" in log.metadata["versions"] and "rig.toml" in log.attachments
    states = log.messages("/arm/joint_state/measured")
    assert np.allclose(np.diff([m["t"] for m in states]), 0.002, rtol=0, atol=1e-9)   # every cycle, once
    assert accuracy_session.stats.dropped_total == 0
    opens = [m for m in log.messages("/gripper/command") if m["command"] == "open"]
    assert len(opens) == n


def test_same_seed_same_landing(tmp_path):
    rig = load_rig()
    target = target_from(rig, (1.9, 0.4, 0.0))
    landings = []
    for seed in (7, 7, 8):
        with Session(rig, out_dir=tmp_path, verb="seed", seed=seed) as s:
            landings.append(s.throw(target).landing)
    assert np.array_equal(landings[0], landings[1])               # the simulation is deterministic, bit for bit
    assert np.linalg.norm(landings[0] - landings[2]) > 1e-3, "a different seed draws a different jitter"


@pytest.mark.timeout(120)
def test_a_run_the_arm_cannot_follow_is_refused_before_it_moves_and_logged_as_refused(tmp_path):
    """The arm's own limits (here, as if its maker's speed limit were 1.5 rad/s) below what the planner allowed:
    the loop's check of the whole run refuses it, nothing moves, and the log says refused, not aborted."""
    from drivers.base import JointLimits
    from throwctl.control.loop import RunRefused
    rig = load_rig()
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        arm = s.devices.arm
        arm.limits = JointLimits(arm.limits.lower, arm.limits.upper, np.full(6, 1.5), arm.limits.torque)
        q_before = arm.state().q
        with pytest.raises(RunRefused, match=r"setpoint \d+ of \d+ .* breaks the arm's limits, nothing sent: "
                                             r"joint \d speed"):
            s.throw(target_from(rig, (1.7, 0.0, 0.0), (0.0, 0.0, 1.0)))
        np.testing.assert_allclose(arm.state().q, q_before, atol=1e-3)
    logs = [m["text"] for m in open_session(s.path).messages("/log")]
    assert any(t.startswith("throw 0 refused: setpoint") for t in logs), logs
    assert not any("aborted" in t for t in logs), logs


@pytest.mark.timeout(120)
def test_the_summary_counts_hits_among_the_landings_seen(tmp_path, capsys):
    """One throw at a board that holds the ball, one at a floor that does not, the camera's burst round the
    touch-down turned off (it sees the ball rolling after): the summary says 1 of the 1 landing seen, and why the
    other was not."""
    from throwctl.cli import _summary
    from throwctl.rig import parse_rig
    data = load_rig().model_dump()
    data["camera"]["burst_frames"] = 0
    rig = parse_rig(data, "test")
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        s.throw(target_from(rig, (1.7, 0.0, 0.75), (-1.0, 0.0, 0.0)))
        s.throw(target_from(rig, (1.7, 0.5, 0.0), (0.0, 0.0, 1.0), sticky=False))
    assert [r.landing is None for r in s.throws] == [False, True], [r.camera for r in s.throws]
    _summary(s.throws, s.path)
    err = capsys.readouterr().err
    assert "hits 1/1 (landings seen by kinect.sim; 1 not seen)" in err, err
    assert "throw 1: no landing seen: object still moving" in err, err
    reasons = [r.to_dict()["unseen_reason"] for r in s.throws]       # what --json and the viewer show
    assert reasons[0] is None and reasons[1].startswith("object still moving"), reasons
