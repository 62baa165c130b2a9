"""DartBot's base throw on the simulated dart cell (real MuJoCo): the built-in seven waypoints stick darts face
first near the board's centre, the release time sets the height and ψ the side, and the regrasp moves the dart
in the fingers from where it was grasped."""
import dataclasses
import math

import numpy as np
import pytest

from drivers.base import DeviceError
from drivers.registry import open_devices
from throwctl.execute import Executor, target_from
from throwctl.plan.dart_throw import CENTRE
from throwctl.plan.planner import planner_for
from throwctl.plan.throw import PlanRefused
from throwctl.rig import load_rig, parse_rig
from throwctl.session import Session


def dart_cell(dart: int, seed: int, **sim):
    data = load_rig(cell="dartbot").model_dump()
    data["projectile"] = {"shape": "dart", "dart": dart}
    data["sim"].update(seed=seed, **sim)
    rig = parse_rig(data)
    return rig, open_devices(rig.device_set())


def throws(dart: int, actions, seed: int = 5, **sim):
    """Each action thrown once, each throw with a grasp of its own."""
    rig, devices = dart_cell(dart, seed, **sim)
    try:
        executor, planner, target = Executor(devices, rig), planner_for(rig), target_from(rig)
        out = []
        for i, action in enumerate(actions):
            plan = planner.dart_throw(target, action)
            executor.grip("close", i)                          # a new pick: its grasp drawn for throw i
            move = planner.move(devices.arm.state().q, plan.sample(0.0)[0])
            if move is not None:
                executor.move(move, i)
            out.append(executor.throw(i, target, plan))
        return out
    finally:
        devices.close()


@pytest.mark.parametrize("dart", [1, 2, 3, 4, 5])
def test_the_base_throw_sticks_every_dart_face_first_near_the_boards_centre(dart):
    results = throws(dart, [CENTRE] * 6)
    stuck = [r for r in results if r.impact is not None and r.impact.held]
    assert len(stuck) >= 4, [(r.impact.face_angle_deg, r.impact.surface) for r in results]
    assert all(r.impact.face_angle_deg < 35.0 for r in stuck)
    assert np.mean([r.error_m for r in stuck]) < 0.06


def test_the_landing_moves_little_with_the_release_instant_and_psi_aims_sideways():
    """At the window's centre the landing falls ~1.7 mm per ms later: that is what keeps the gripper's 2 ms jitter
    off a dart's error (the cell's own jitter is off here, so each throw is released where it was told)."""
    at = [dataclasses.replace(CENTRE, release_s=t) for t in (0.798, 0.802, 0.810, 0.840)]
    left, right = (dataclasses.replace(CENTRE, psi_rad=math.radians(s)) for s in (2.0, -2.0))
    r = throws(3, [*at, left, right], release_jitter_s=0.0)
    assert all(x.impact.held for x in r)
    z = [x.landing[2] for x in r[:4]]
    assert 0.0 < z[0] - z[1] < 0.012                   # 4 ms later: lower, by under 1.2 cm
    assert 0.01 < z[1] - z[2] < 0.04                   # 8 ms more: 1-4 cm lower
    assert 0.05 < z[2] - z[3] < 0.12                   # the window's late end: 5-12 cm lower still
    # ±2° of joint 1 at ~1.7 m: ~6 cm to each side
    assert 0.08 < r[4].landing[1] - r[5].landing[1] < 0.16


def test_a_regrasp_moves_the_dart_from_its_drawn_grasp_and_never_adds_up():
    rig, devices = dart_cell(2, 9)
    try:
        world, gripper = devices.truth, devices.gripper
        gripper.grasp()
        drawn = world.drawn_grasp
        assert drawn != (0.0, 0.0) and world.dart_grasp == drawn
        for _ in range(2):
            gripper.regrasp(0.001, math.radians(3.0))
            assert world.dart_grasp == pytest.approx((drawn[0] + 0.001, drawn[1] + 3.0))
        assert world.holding
    finally:
        devices.close()


def test_only_a_dart_in_the_simulated_gripper_can_be_regrasped(make_cell):
    devices = make_cell()                                          # the ball
    with pytest.raises(DeviceError, match="gripper.sim: a regrasp moves a dart's grasp along its shaft"):
        devices.gripper.regrasp(0.001, 0.0)
    from drivers.ur5e.rtde import UrIoGripper
    with pytest.raises(DeviceError, match="gripper.ur_io cannot regrasp"):
        UrIoGripper.__new__(UrIoGripper).regrasp(0.001, 0.0)      # refused before any I/O: no controller needed


def test_dart_throws_are_refused_in_one_line_where_they_cannot_run(tmp_path):
    firm = load_rig(cell="dartbot").model_dump()
    firm["gripper"]["loosen_at_start"] = False
    with Session(parse_rig(firm), out_dir=tmp_path, verb="test") as s:
        with pytest.raises(PlanRefused, match="set \\[gripper\\] loosen_at_start = true"):
            s.dart_throw(CENTRE)
        assert s.next_index == 0                                    # nothing began
    with pytest.raises(PlanRefused, match="a delta has none"):
        planner_for(load_rig(cell="delta")).dart_throw(target_from(load_rig(cell="delta")), CENTRE)
    rig = load_rig(cell="dartbot")
    with pytest.raises(PlanRefused, match="release at 2.000 s: the base throw lasts"):
        planner_for(rig).dart_throw(target_from(rig), dataclasses.replace(CENTRE, release_s=2.0))
    slower = rig.model_dump()
    slower["arm"]["speed_fraction"] = 0.9                         # the UR5e cell's: 2.83 rad/s
    with pytest.raises(PlanRefused, match=r"the base throw's 3.14 rad/s is above the 2.83 rad/s throws may use"):
        planner_for(parse_rig(slower)).dart_throw(target_from(rig), CENTRE)


def test_the_plan_releases_at_its_t_moving_forward_and_is_checked_whole():
    rig = load_rig(cell="dartbot")
    plan = planner_for(rig).dart_throw(target_from(rig), CENTRE)
    assert plan.t_release_command == pytest.approx(0.80) and plan.envelope.ok
    assert plan.t_release_measured == pytest.approx(0.80 + rig.calibration.release_delay_s)
    v = plan.release_velocity
    assert 3.0 < np.linalg.norm(v) < 6.0 and v[0] > 0.0            # forward, at a dart's pace
    d = plan.to_dict()
    assert d["kind"] == "dart_throw" and d["action"]["release_s"] == pytest.approx(0.80)
    assert [s["name"] for s in d["segments"]] == [f"leg {i}" for i in range(1, 7)]
    assert d["hold_s"] == pytest.approx(rig.dart_throw.settle_s)


def test_a_plan_whose_hands_flight_misses_the_targets_plane_predicts_no_landing_and_records_as_json():
    import json
    rig = load_rig(cell="dartbot")
    behind = target_from(rig, (-3.0, 0.0, 1.73), (1.0, 0.0, 0.0))
    plan = planner_for(rig).dart_throw(behind, CENTRE)
    assert plan.predicted_landing is None and plan.flight_time_s > 0.0
    assert json.loads(json.dumps(plan.to_dict(), allow_nan=False))["predicted_landing"] is None
