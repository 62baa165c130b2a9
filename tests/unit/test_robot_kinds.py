"""Nothing below the application assumes six joints or the UR5e: arms of 3 and 4 joints are recorded (the cycle
journal, /tf) from their RobotModel, and a second arm kind (tests/unit/planar_arm.py, a test double registered
from outside) runs through Session, the recorder and the viewer with no edit of UR5e code."""
import json
import math

import numpy as np
import pytest

import planar_arm
from tf_chain import chained
from drivers.base import build_model
from drivers.serial_model import serial_arm
from throwctl.control.loop import Loop
from throwctl.execute import target_from
from throwctl.record.reader import open_session
from throwctl.record.writer import Recorder
from throwctl.rig import RigError, parse_rig
from throwctl.session import Session



@pytest.fixture(autouse=True)
def planar_kind():
    """The planar kind known for these tests only (the registries are the process's)."""
    with planar_arm.registered():
        yield


def arm_of(n: int):
    """An n-joint serial arm (alternating vertical and horizontal axes), and a double that tracks it exactly."""
    dh = [(0.1, 0.3, math.pi / 2 if i % 2 == 0 else 0.0) for i in range(n)]
    model = serial_arm(f"arm{n}", dh=dh, lower=[-3.0] * n, upper=[3.0] * n, velocity=[2.0] * n, torque=[5.0] * n,
                       base_position=(0.0, 0.0, 0.5), tool_length=0.1)
    return model, planar_arm.ToyArm(model, np.zeros(n))


def sweep(n: int):
    def sample(t):
        q = [0.3 * math.sin(2.0 * t + j) for j in range(n)]
        qd = [0.6 * math.cos(2.0 * t + j) for j in range(n)]
        return q, qd, [0.0] * n
    return sample


@pytest.mark.parametrize("n", [3, 4])
def test_the_journal_and_tf_record_an_arm_of_n_joints(tmp_path, n):
    model, arm = arm_of(n)
    path = tmp_path / f"arm{n}.mcap"
    with Recorder(path, {}, robot=model) as rec:
        loop = Loop(arm, planar_arm.PlanarGripper(arm), arm.clock, record=rec.write)
        res = loop.run(sweep(n), 0.5, tag=2)
    log = open_session(path)
    measured = log.messages("/arm/joint_state/measured")
    commanded = log.messages("/arm/joint_state/commanded")
    assert len(measured) == len(commanded) == res.cycles == 251
    assert all(len(m["q"]) == len(m["qd"]) == n for m in measured)
    for k in (0, 100, 250):                                  # each cycle's setpoint, as sent
        q, qd, qdd = sweep(n)(k * arm.period_s)
        np.testing.assert_allclose(commanded[k]["q"], q, atol=1e-12)
        assert len(commanded[k]["qdd"]) == n and commanded[k]["throw"] == 2
    # each cycle reads the state before it sends: the double is where the cycle before told it to be
    np.testing.assert_allclose([m["q"] for m in measured], [[0.0] * n] + arm.sent[:-1], atol=1e-12)
    tf = log.messages("/tf")
    assert len(tf) == 26                                     # 50 Hz over 0.5 s
    names = [(f["parent"], f["child"]) for f in tf[0]["transforms"]]
    assert names == list(zip(("world",) + model.frames, model.frames)) and len(names) == n + 2
    # chained from the world, the transforms are the model's forward kinematics of the measured q
    np.testing.assert_allclose(chained(tf[0]["transforms"]), model.poses(measured[0]["q"]), atol=1e-9)


def test_a_model_is_built_again_from_its_spec():
    model, _ = arm_of(4)
    again = build_model(json.loads(json.dumps(list(model.spec))))       # as the writer process gets it
    q = [0.1, -0.4, 0.7, 1.2]
    np.testing.assert_allclose(again.poses(q), model.poses(q), atol=0)
    assert again.frames == model.frames and again.joint_names == model.joint_names


# --------------------------------------------------------------------------------------------- a second kind
PLANAR = {"name": "planar-cell", "arm": {"type": "planar.toy", "base_position_m": [0.0, 0.0, 1.0]},
          "gripper": {"type": "planar.gripper"}}


def test_the_rig_takes_a_registered_arm_kind_and_sizes_it_from_its_model():
    rig = parse_rig(PLANAR)
    assert rig.arm.home_q_rad == (-0.6, 0.3) and rig.camera.type == "none" and not rig.simulated
    with pytest.raises(RigError, match="arm.home_q_rad: Tuple should have at most 2 items"):
        parse_rig({**PLANAR, "arm": {**PLANAR["arm"], "home_q_rad": [0.0] * 6}})
    with pytest.raises(RigError, match="gripper.type 'gripper.sim' does not work with arm.type 'planar.toy' "
                                       r"\(use 'planar.gripper'\)"):
        parse_rig({**PLANAR, "gripper": {"type": "gripper.sim"}})
    with pytest.raises(RigError, match=r"camera.type 'kinect.sim' needs a simulated arm"):
        parse_rig({**PLANAR, "camera": {"type": "kinect.sim"}})


@pytest.mark.timeout(120)
def test_a_second_arm_kind_runs_through_the_session_the_recorder_and_the_viewer(tmp_path):
    from throwctl.view import convert
    rig = parse_rig(PLANAR)
    target = target_from(rig, (2.0, 1.0, 0.0))
    with Session(rig, out_dir=tmp_path, verb="throw") as s:
        assert s.planner.kind == "planar" and s.devices.arm.dof == 2
        s.move_to((0.2, -0.4))                             # a checked move first (it carries throw 0's tag)
        r = s.throw(target)
    assert r.commanded_t is not None and r.landing is None
    assert r.unseen_reason() == "the rig has no landing camera and no simulation to say where it fell"
    log = open_session(s.path)
    assert log.metadata["backends"] == {"arm": "planar.toy", "gripper": "planar.gripper"}
    assert json.loads(log.metadata["robot"]["joint_names"]) == ["shoulder", "elbow"]
    measured = log.messages("/arm/joint_state/measured")
    assert measured and all(len(m["q"]) == 2 for m in measured)
    (result,) = log.messages("/throw/result")
    assert result["result"]["release"]["q"] == pytest.approx(r.plan["release"]["q"])
    children = [f["child"] for f in log.messages("/tf")[0]["transforms"]]
    assert children == ["base", "upper_link", "fore_link", "tcp"]
    report = convert(s.path, tmp_path / "planar.rrd")
    assert report.robot == "tf" and report.throws == 1
    entities = set(report.rows)
    assert {"/arm/q/shoulder/measured", "/arm/q/elbow/commanded", "/world/robot/links"} <= entities, entities
    assert not any("wrist" in e for e in entities)
