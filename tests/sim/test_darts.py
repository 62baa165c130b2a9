"""DartBot's darts in the simulated cell (real MuJoCo): Table III's masses and lengths, the rig's dart, a dart
turning into the wind, and the magnetic board that holds a dart only by its face."""
import dataclasses
import math

import numpy as np
import pytest

from drivers.sim.factories import new_world
from drivers.sim.models.dart import FACE_TOLERANCE_DEG, HEAD_RADIUS_M, TABLE_III
from throwctl.rig import Rig, RigError, parse_rig

BOARD = {"position_m": [1.7, 0.0, 0.9], "normal": [-1.0, 0.0, 0.0], "sticky": True}


def dart_world(number=3, target=BOARD, air_density=None):
    rig = Rig.model_validate({"camera": {"type": "none"}, "projectile": {"shape": "dart", "dart": number},
                              "target": target})
    cell = rig.cell()
    if air_density is not None:                  # (the rig asks for air; the world can be built without)
        cell = dataclasses.replace(cell, air_density=air_density)
    return new_world(cell)


def heading_quat(pitch_deg: float) -> tuple:
    """The attitude whose body z (the dart's heading) points along (cos p, 0, sin p)."""
    a = math.radians(90.0 - pitch_deg) / 2
    return (math.cos(a), 0.0, math.sin(a), 0.0)


def heading_error_deg(world) -> float:
    b = world.model.body("projectile").id
    z = world.data.xmat[b].reshape(3, 3)[:, 2]
    v = world.data.qvel[world.model.joint("projectile").dofadr[0]:][:3]
    return math.degrees(math.acos(z @ v / np.linalg.norm(v)))


@pytest.mark.parametrize("number", sorted(TABLE_III))
def test_each_dart_has_its_table_iii_mass_and_length_and_its_frame_at_its_centre_of_mass(number):
    m = dart_world(number).model
    body = m.body("projectile").id
    mass, length = TABLE_III[number]
    assert m.body_mass[body] == pytest.approx(mass, rel=1e-6)
    np.testing.assert_allclose(m.body_ipos[body], 0.0, atol=1e-9)
    head, grip = m.geom("projectile"), m.geom("projectile_grip")
    tip, tail = head.pos[2] + head.size[0], grip.pos[2] - grip.size[1]
    assert tip - tail == pytest.approx(length, abs=1e-9)
    assert head.size[0] == HEAD_RADIUS_M


def test_the_darts_centres_of_mass_differ_with_mass_and_length():
    """What the probe must tell apart: no two darts share a centre of mass."""
    from drivers.sim.models.dart import Dart
    com = sorted(Dart.of(n).com_from_tail for n in TABLE_III)
    assert min(np.diff(com)) > 5e-4


def test_a_dart_rig_takes_the_darts_own_mass_and_refuses_another():
    rig = Rig.model_validate({"projectile": {"shape": "dart", "dart": 4}})
    assert (rig.projectile.mass_kg, rig.projectile.radius_m) == (TABLE_III[4][0], HEAD_RADIUS_M)
    with pytest.raises(RigError) as e:
        parse_rig({"projectile": {"shape": "dart", "dart": 4, "mass_kg": 0.05}}, "lab.toml")
    assert "mass_kg = 0.05: dart 4's is 0.00414, its own; leave mass_kg out" in str(e.value)
    with pytest.raises(RigError) as e:
        parse_rig({"projectile": {"shape": "dart", "dart": 6}}, "lab.toml")
    assert "projectile.dart" in str(e.value)


@pytest.mark.parametrize("air", [True, False])
def test_a_dart_released_askew_turns_into_the_wind_and_only_through_the_air(air):
    """Gravity off, so the flight path stays straight: 45° off its path, the dart swings through it (the centre
    of pressure behind the centre of mass); in still air nothing turns it."""
    world = dart_world(target={**BOARD, "position_m": [9.0, 0.0, 0.9]}, air_density=1.2 if air else 0.0)
    world.model.opt.gravity[:] = 0.0
    world.launch_projectile((0.0, 0.0, 1.2), (3.0, 0.0, 0.0), quat=heading_quat(45.0))
    errors = []
    for _ in range(12):
        world.step_until(world.time + 0.05)
        errors.append(heading_error_deg(world))
    if air:
        assert min(errors) < 10.0
    else:
        np.testing.assert_allclose(errors, 45.0, atol=1e-6)


def fly_at_board(pitch_offset_deg: float, spin=(0.0, 0.0, 0.0)):
    world = dart_world()
    v = np.array([3.0, 0.0, 1.0])
    world.launch_projectile((0.5, 0.0, 1.2), v, quat=heading_quat(math.degrees(math.atan2(v[2], v[0]))
                                                                  + pitch_offset_deg), spin=spin)
    t_end = world.time + 1.5
    while world.landing is None and world.time < t_end:
        world.step_until(world.time + 0.01)
    assert world.landing is not None and world.landing.surface == "target"
    return world


def head_centre(world):
    m, d = world.model, world.data
    return d.geom_xpos[m.geom("projectile").id].copy()


def test_a_dart_that_meets_the_board_face_first_sticks_where_its_head_touched():
    world = fly_at_board(20.0)
    landing = world.landing
    assert landing.held and landing.face_angle_deg < FACE_TOLERANCE_DEG
    assert landing.point[0] == pytest.approx(1.7, abs=1e-9)          # on the board's plane
    world.step_until(world.time + 0.5)
    # held there: the head rests on the board, one radius out, at the landing point
    np.testing.assert_allclose(head_centre(world), landing.point + HEAD_RADIUS_M * np.array([-1.0, 0.0, 0.0]),
                               atol=1e-3)


def test_a_dart_that_arrives_tail_first_does_not_stick_and_falls():
    world = fly_at_board(150.0)
    landing = world.landing
    assert not landing.held and landing.face_angle_deg > 90.0
    world.step_until(world.time + 1.0)
    assert head_centre(world)[2] < 0.2                                # down by the floor, not on the board


def test_a_thrown_dart_reports_its_attitude_at_impact_and_is_a_hit_only_when_it_stuck(tmp_path):
    """The analytic planner's throw at the 1.7 m board, a firm grasp: the swing pitches the hand at ~6 rad/s as
    it lets go and the lob is steep, so the dart meets the board tumbled and does not stick (DartBot's firm-grasp
    baseline: 0 of 10). throw --json carries the impact."""
    from throwctl.execute import target_from
    from throwctl.session import Session
    rig = Rig.model_validate({"camera": {"type": "none"}, "projectile": {"shape": "dart", "dart": 3},
                              "target": BOARD})
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        r = s.throw(target_from(rig, BOARD["position_m"], BOARD["normal"], True))
    impact = r.to_dict()["impact"]
    assert set(impact) == {"face_angle_deg", "stuck", "surface"}
    assert impact["surface"] == "target" and 0.0 <= impact["face_angle_deg"] <= 180.0
    assert not impact["stuck"] or impact["face_angle_deg"] <= FACE_TOLERANCE_DEG
    assert r.error_m is not None and r.hit == (impact["stuck"] and r.error_m <= r.target.radius)


@pytest.mark.parametrize("number", [1, 5])
def test_the_grip_carries_the_held_darts_weight_and_its_moment(number):
    """At rest, what the dart does to the gripper (SimWorld.grip_wrench, the grip constraint's force) is its
    weight, and the moment of its weight about the grasp point: what the simulated GelSight is loaded with."""
    world = dart_world(number)
    world.step_until(world.time + 0.5)
    force, torque = world.grip_wrench()                      # tool frame
    d = world.data
    tool = d.xmat[world.model.body("tool").id].reshape(3, 3)
    weight = TABLE_III[number][0] * np.array([0.0, 0.0, -9.81])
    np.testing.assert_allclose(tool @ force, weight, atol=1e-5)
    lever = d.xpos[world.model.body("projectile").id] - d.site_xpos[world.model.site("tcp").id]
    np.testing.assert_allclose(tool @ torque, np.cross(lever, weight), atol=1e-6)
    world.launch_projectile((0.0, 0.0, 2.0))
    assert [v.tolist() for v in world.grip_wrench()] == [[0.0] * 3, [0.0] * 3]


def test_a_loosened_grip_lets_the_dart_hang_from_the_fingers_and_a_firm_one_holds_it():
    """At rest with the fingers eased (gripper.sim's loosen), the dart turns on the closing axis until its centre
    of mass hangs below the grasp (the fingers' friction makes it creep: from nearly upright, ~5 s); held firmly
    it keeps the heading it was given."""
    for loose in (False, True):
        world = dart_world(2)
        if loose:
            world.loosen()
        world.step_until(world.time + 6.0)
        assert world.holding
        d = world.data
        lever = d.xpos[world.model.body("projectile").id] - d.site_xpos[world.model.site("tcp").id]
        tool_x = d.xmat[world.model.body("tool").id].reshape(3, 3)[:, 0]
        hanging = lever - (lever @ tool_x) * tool_x                   # in the plane the hinge lets it swing
        down = math.degrees(math.acos(-hanging[2] / np.linalg.norm(hanging)))
        if loose:
            assert down < 2.0, f"{down:.1f}° from hanging straight down"
        else:
            assert down > 20.0, f"a firm grip let it swing to {down:.1f}° from down"


def test_only_the_simulated_gripper_can_loosen(tmp_path):
    with pytest.raises(RigError, match=r"loosen_at_start: gripper.ur_io only opens and closes"):
        parse_rig({"arm": {"type": "ur5e.rtde", "host": "10.0.0.5"},
                   "gripper": {"type": "gripper.ur_io", "loosen_at_start": True}}, "lab.toml")


def test_a_throw_with_the_grip_loosened_at_its_start_records_it_and_reports_the_impact(tmp_path):
    from throwctl.execute import target_from
    from throwctl.record.reader import open_session
    from throwctl.session import Session
    rig = Rig.model_validate({"camera": {"type": "none"}, "projectile": {"shape": "dart", "dart": 3},
                              "gripper": {"loosen_at_start": True}, "target": BOARD})
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        r = s.throw(target_from(rig, BOARD["position_m"], BOARD["normal"], True))
    commands = [m["command"] for m in open_session(s.path).messages("/gripper/command")]
    assert commands == ["loosen", "open"]             # (the cell starts with the dart in the fingers)
    assert r.to_dict()["impact"]["surface"] in ("target", "floor") and r.landing is not None
