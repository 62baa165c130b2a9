"""The residual (throwctl.plan.residual): a Gaussian process over where throws were aimed, learning the miss the
flight model makes, and the aim that undoes it; the record it is kept in and when the planner uses it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from calibration import records
from calibration.identity import device_identity
from calibration.in_force import in_force
from throwctl.plan.planner import planner_for
from throwctl.plan.residual import Observation, Residual, ResidualError, fit
from throwctl.plan.throw import Target
from throwctl.rig import Rig, parse_rig

BASE = np.array([0.0, 0.0, 0.75])
UP = np.array([0.0, 0.0, 1.0])


def short_by(d: float) -> float:
    """A light object's miss: short by more the farther it is thrown (m)."""
    return -0.02 - 0.08 * (d - 1.2) ** 1.5


def observed(n: int, noise: float = 0.002, seed: int = 1) -> list[Observation]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        d, az = rng.uniform(1.2, 2.0), rng.uniform(-0.5, 0.5)
        along = np.array([math.cos(az), math.sin(az), 0.0])
        aim = np.array([0.0, 0.0, 0.0]) + d * along
        miss = short_by(d) * along + rng.normal(0.0, noise, 3) * np.array([1.0, 1.0, 0.0])
        out.append(Observation(aim=aim, normal=UP, landing=aim + miss))
    return out


def test_the_miss_is_learned_in_the_heading_frame_and_undone_by_the_aim():
    model = fit(observed(25), BASE)
    for d, az in ((1.35, 0.3), (1.8, -0.4), (1.6, 0.7)):          # 0.7 rad: beyond every heading thrown at
        along = np.array([math.cos(az), math.sin(az), 0.0])
        miss, sigma = model.predict(d * along, UP)
        np.testing.assert_allclose(miss, short_by(d) * along, atol=0.004)
        assert sigma < 0.01
        target = d * along
        aim, expected, _ = model.aim_for(target, UP)
        # where physics lands when aimed there: aim + its miss, which must be the target
        d_aim = float(np.hypot(*aim[:2]))
        landed = aim + short_by(d_aim) * aim / np.linalg.norm(aim)
        assert np.linalg.norm(landed - target) < 0.005
        assert aim[2] == 0.0                                        # the aim stays on the target's plane


def test_far_from_every_throw_the_residual_returns_to_physics_and_says_it_does_not_know():
    model = fit(observed(25), BASE)
    near, s_near = model.predict(np.array([1.6, 0.0, 0.0]), UP)
    far, s_far = model.predict(np.array([6.0, 0.0, 0.0]), UP)
    assert np.linalg.norm(far) < 0.1 * np.linalg.norm(near)
    assert s_far > 5 * s_near and s_far == pytest.approx(model.signal_m, rel=0.05)


def test_a_residual_needs_three_throws_and_round_trips_through_its_dict():
    with pytest.raises(ResidualError, match="2 throws with a landing: a residual needs at least 3"):
        fit(observed(2), BASE)
    model = fit(observed(8), BASE)
    again = Residual.from_dict(model.to_dict(), "a record")
    p = np.array([1.5, 0.2, 0.0])
    np.testing.assert_allclose(again.predict(p, UP)[0], model.predict(p, UP)[0])
    assert again.source == "a record"


def test_the_planner_aims_with_the_residual_in_force_and_calibration_throws_do_not(tmp_path):
    rig = parse_rig({"camera": {"type": "none"}, "calibration": {"records_dir": str(tmp_path)}}, "test")
    model = fit(observed(12), rig.arm.base_position_m)
    records.write(records.make("residual", rig=rig.name, gripper=rig.gripper, values={"model": model.to_dict()},
                               devices=device_identity(rig, "residual")), tmp_path)
    cal = in_force(rig)
    assert cal.residual is not None and cal.metadata()["residual"]["kind"] == "residual"
    planner = planner_for(rig, cal.values, Residual.from_dict(cal.residual.values["model"], str(cal.residual.path)))
    target = Target(np.array([1.7, 0.2, 0.0]), UP, 0.1, sticky=False)
    home = rig.arm.home_q_rad
    plan = planner.plan(target, home)
    assert plan.aim.source == f"residual {cal.residual.path}"
    np.testing.assert_allclose(plan.target.position, target.position)
    np.testing.assert_allclose(plan.aim.position, target.position - plan.aim.expected_miss_m)
    np.testing.assert_allclose(plan.predicted_landing, plan.aim.position, atol=1e-3)   # physics lands on the aim
    assert np.linalg.norm(plan.aim.expected_miss_m) > 0.03
    assert planner.plan(target, home, prefer="sensitive").aim.source == "physics alone"
    # made for another object: not in force, and the start-up warning says why
    other = parse_rig({"camera": {"type": "none"}, "calibration": {"records_dir": str(tmp_path)},
                       "projectile": {"mass_kg": 0.0027, "radius_m": 0.02}}, "test")
    cal = in_force(other)
    assert cal.residual is None
    assert any("projectile.mass_kg = 0.057, this rig has 0.0027;" in w and w.endswith("not used")
               for w in cal.warnings), cal.warnings


def test_a_residual_record_is_bound_to_the_object_and_the_simulated_drag():
    rig = Rig.model_validate({"sim": {"drag_coefficient": 0.5}})
    ident = device_identity(rig, "residual")
    assert ident["projectile.mass_kg"] == 0.057 and ident["sim.drag_coefficient"] == 0.5
    assert "projectile.mass_kg" not in device_identity(rig)          # a release delay does not depend on it
    assert isinstance(ident["projectile.size_m"], list)              # as the record holds it
