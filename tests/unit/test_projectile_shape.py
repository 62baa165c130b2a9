"""The projectile's shape: the rig's [projectile] keys, the planner's box model, and what the detector assumes."""
import math

import pytest

from throwctl.perception.landing import ObjectShape
from throwctl.plan.flight import Projectile
from throwctl.rig import Rig, RigError, load_rig, parse_rig


def test_box_rig_round_trips_and_ball_stays_the_default(tmp_path):
    assert Rig().projectile.shape == "ball"
    rig = parse_rig({"projectile": {"shape": "box", "size_m": [0.012, 0.07, 0.045], "mass_kg": 0.05}})
    assert rig.projectile.size_m == (0.012, 0.07, 0.045)
    p = tmp_path / "rig.toml"
    p.write_text(rig.to_toml())
    assert load_rig(p) == rig
    assert 'shape = "box"' in rig.to_toml() and "# box: its edges" in rig.to_toml()


@pytest.mark.parametrize("data,expected", [
    ({"shape": "cube"}, "projectile.shape: must be one of 'ball', 'box' or 'dart' (got 'cube')"),
    ({"shape": "box", "size_m": [0.07, 0.0, 0.012]}, "projectile.size_m: each edge must be > 0 and ≤ 0.3 m"),
    ({"size_m": [0.07, 0.045]}, "projectile.size_m"),
    ({"size": [0.07, 0.045, 0.012]}, "projectile.size: unknown key"),
])
def test_bad_projectile_keys_are_named(data, expected):
    with pytest.raises(RigError) as e:
        parse_rig({"projectile": data}, "lab.toml")
    assert expected in str(e.value)


def test_box_projectile_drag_area_and_touch_down_distance():
    box = Projectile.box(0.05, (0.045, 0.012, 0.07), 1.0, 1.2)       # edges in any order
    surface = 2 * (0.07 * 0.045 + 0.07 * 0.012 + 0.045 * 0.012)
    assert box.drag_area_m2 == pytest.approx(surface / 4)
    assert box.drag_k == pytest.approx(0.5 * 1.2 * 1.0 * surface / 4 / 0.05)
    flat, corner = 0.006, math.sqrt(0.07 ** 2 + 0.045 ** 2 + 0.012 ** 2) / 2
    assert box.radius_m == pytest.approx((flat + corner) / 2)
    ball = Projectile(mass_kg=0.057, radius_m=0.033, drag_coefficient=0.5)
    assert ball.area_m2 == pytest.approx(math.pi * 0.033 ** 2)


def test_detector_shape_from_the_rig_section():
    ball = ObjectShape.of(Rig().projectile)
    assert ball == ObjectShape.of(0.033) and ball.height == 0.033
    assert ball.projected_area(0.3) == pytest.approx(math.pi * 0.033 ** 2)
    box = ObjectShape.of(parse_rig({"projectile": {"shape": "box", "size_m": [0.012, 0.07, 0.045]}}).projectile)
    assert box.edges == (0.07, 0.045, 0.012) and box.height == pytest.approx(0.006)
    assert box.projected_area(1.0) == pytest.approx(0.07 * 0.045)                  # seen from straight above
    assert box.projected_area(0.0) == pytest.approx(2 / math.pi * 0.012 * (0.07 + 0.045))   # edge-on, yaw mean
    with pytest.raises(ValueError, match="unknown object"):
        ObjectShape.of("box")
