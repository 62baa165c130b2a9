"""The planner's shortcuts give what the long way gives: release poses turned from heading 0 (instead of an IK
solve per plan) and the envelope's heights and radii from the UR's planar chain (instead of world coordinates)."""
import dataclasses
import math

import numpy as np
import pytest

from throwctl.plan import throw
from throwctl.plan.kinematics import SerialArm
from throwctl.plan.planner import planner_for
from throwctl.rig import load_rig

RIG = load_rig()
YAWS = np.linspace(-math.pi, math.pi, 37)


@pytest.fixture(scope="module")
def planner():
    return planner_for(RIG)


def _same_poses(got, want):
    assert [p is None for p in got] == [p is None for p in want]
    for g, w in zip(got, want):
        if w is not None:
            for field in ("q", "p", "J", "map"):
                np.testing.assert_allclose(np.array(getattr(g, field)), np.array(getattr(w, field)),
                                           rtol=0, atol=1e-12, err_msg=field)


@pytest.mark.parametrize("seed_1", [0.0, 2.5, -2.5])
def test_turned_poses_are_the_solved_ones(planner, seed_1):
    """At every heading, whether turned from heading 0 or (near joint 1's limits) solved there."""
    seed = planner.settings.seed_q.copy()
    seed[0] = seed_1
    settings = dataclasses.replace(planner.settings, seed_q=seed)
    turned = 0
    for yaw in YAWS:
        turned += throw._turns_with_joint_1(planner.arm, seed_1, yaw)
        _same_poses(throw._poses_towards(planner.arm, settings, yaw), throw._solved_poses(planner.arm, settings, yaw))
    # the rig's seed turns at every heading; ±2.5 rad only where joint 1's π-band stays inside its limits
    assert turned == len(YAWS) if seed_1 == 0.0 else 0 < turned < len(YAWS)


def test_no_turning_from_heading_zero_near_the_limits_or_on_a_turned_base(planner):
    seed = planner.settings.seed_q.copy()
    seed[0] = 4.0                                      # joint 1 within π of its limit at heading 0 already
    assert throw._heading_zero_poses(planner.arm, dataclasses.replace(planner.settings, seed_q=seed)) is None
    base = planner.arm.base.copy()
    base[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]   # turned about z: still upright
    tilted = base.copy()
    tilted[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    settings = dataclasses.replace(planner.settings)
    turned = dataclasses.replace(planner.arm, base=base)
    assert throw._heading_zero_poses(turned, settings) is not None
    for yaw in YAWS[::4]:
        _same_poses(throw._poses_towards(turned, settings, yaw), throw._solved_poses(turned, settings, yaw))
    assert throw._heading_zero_poses(dataclasses.replace(planner.arm, base=tilted), settings) is None


def test_settings_replaced_start_their_own_poses(planner):
    settings = dataclasses.replace(planner.settings, release_points=planner.settings.release_points + [0.05, 0.0])
    throw._heading_zero_poses(planner.arm, planner.settings)
    assert planner.arm not in settings._poses
    _same_poses(throw._poses_towards(planner.arm, settings, 0.4), throw._solved_poses(planner.arm, settings, 0.4))


def _heights_radii_reference(arm, Q, axis_xy):
    pts = arm.frame_coordinates(Q)
    return pts[:, 2], (pts[:, 0] - axis_xy[0]) ** 2 + (pts[:, 1] - axis_xy[1]) ** 2


def test_heights_and_radii(planner):
    arm = planner.arm
    Q = np.random.default_rng(7).uniform(arm.lower, arm.upper, size=(50, 6))
    base_xy = arm.base[:2, 3]
    turned = arm.base.copy()
    turned[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    cases = [(arm, base_xy), (arm, base_xy + [0.3, -0.2]), (dataclasses.replace(arm, base=turned), base_xy),
             (SerialArm.ur5e(base_position=(0.4, -0.3, 0.8)), (0.4, -0.3))]
    for a, axis in cases:
        z, r2 = a.heights_and_radii(Q, axis)
        want_z, want_r2 = _heights_radii_reference(a, Q, axis)
        np.testing.assert_allclose(z, want_z, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r2, want_r2, rtol=0, atol=1e-12)
    assert arm.heights_and_radii(np.empty((0, 6)), base_xy)[0].shape == (8, 0)
    with pytest.raises(ValueError):
        arm.heights_and_radii(np.zeros((3, 5)), base_xy)
