"""No traceback from the planner, ever: for any target, from any arm position, on any rig parse_rig accepts, the
plan is one the envelope check accepts or a refusal (PlanRefused) in one line; no other exception escapes."""
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from throwctl.execute import target_from
from throwctl.plan import envelope
from throwctl.plan.planner import planner_for
from throwctl.plan.throw import PlanRefused, Target
from throwctl.rig import Rig, RigError, parse_rig

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
RIG = Rig()
HOME = np.array(RIG.arm.home_q_rad)
DEFAULT = RIG.model_dump()

# A few hundred plans of a few milliseconds each (a refusal that tries every candidate costs more): seconds in
# all. Derandomized, so every run draws the same examples, and with no example database to keep.
PROFILE = settings(max_examples=300, deadline=None, derandomize=True, database=None,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def _floats(lo: float, hi: float) -> st.SearchStrategy:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def _six(lo: float, hi: float) -> st.SearchStrategy:
    return st.tuples(*[_floats(lo, hi)] * 6)


# (section, key, values): the rig's limits and the shape of its throws, mostly values parse_rig accepts
RIG_VALUES = [
    ("arm", "speed_fraction", _floats(0.05, 1.0)),
    ("arm", "max_acceleration_rad_s2", _six(0.1, 100.0)),
    ("arm", "max_jerk_rad_s3", _six(1.0, 20000.0)),
    ("arm", "tool_length_m", _floats(0.0, 0.5)),
    ("arm", "period_s", _floats(0.0005, 0.02)),
    ("arm", "base_position_m", st.tuples(_floats(-0.5, 0.5), _floats(-0.5, 0.5), _floats(0.0, 1.5))),
    ("throw", "elevation_range_deg", st.tuples(_floats(-90.0, 90.0), _floats(-90.0, 90.0)).map(sorted).map(tuple)),
    ("throw", "elevation_step_deg", _floats(0.5, 30.0)),
    ("throw", "release_points_m", st.lists(st.tuples(_floats(-0.4, 1.2), _floats(-0.8, 1.0)), min_size=1,
                                           max_size=3).map(tuple)),
    ("throw", "seed_q_rad", _six(-3.2, 3.2)),
    ("throw", "approach_speed", _floats(0.05, 1.0)),
    ("throw", "windup_margin", _floats(1.0, 3.0)),
    ("workspace", "floor_z_m", _floats(-0.5, 1.0)),
    ("workspace", "min_clearance_m", _floats(0.0, 0.6)),
    ("workspace", "fence_radius_m", _floats(0.3, 3.0)),
    ("workspace", "base_keepout_radius_m", _floats(0.0, 0.5)),
    ("workspace", "air_density_kg_m3", _floats(0.01, 2.0)),
    ("target", "radius_m", _floats(0.01, 2.0)),
    ("projectile", "shape", st.just("box")),
    ("projectile", "mass_kg", _floats(0.005, 2.0)),
    ("projectile", "drag_coefficient", _floats(0.0, 2.0)),
    ("calibration", "release_delay_s", _floats(0.0, 1.0)),
    ("calibration", "tracking_lag_s", _floats(0.0, 0.5)),
]


@st.composite
def rigs(draw) -> Rig:
    """The built-in rig with up to three values changed (a rig that changes everything at once refuses nearly
    every target for the first reason it meets, and the later stages would go untested)."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in DEFAULT.items()}
    for i in draw(st.lists(st.integers(0, len(RIG_VALUES) - 1), max_size=3, unique=True)):
        section, key, values = RIG_VALUES[i]
        data[section][key] = draw(values)
    try:
        return parse_rig(data, "hypothesis")
    except RigError:
        assume(False)


_any = st.floats(allow_nan=True, allow_infinity=True)
# every direction, normalised as the CLI does; None: the rig's (a floor bin's, facing up)
_directions = st.one_of(
    st.none(),
    st.sampled_from([(-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]),
    st.tuples(_floats(-1, 1), _floats(-1, 1), _floats(-1, 1)).filter(lambda n: math.hypot(*n) > 1e-3),
)
# what is not a direction, given to the planner as it is
_not_directions = st.one_of(
    st.sampled_from([(0.0, 0.0, 0.0), (1e-300, 0.0, 0.0), (2.0, 0.0, 0.0), (1e300, 1e300, 0.0)]),
    st.tuples(_any, _any, _any),
)


def _weighted(*choices: tuple[int, st.SearchStrategy]) -> st.SearchStrategy:
    """One of `choices`, each drawn in proportion to its weight."""
    table = [values for weight, values in choices for _ in range(weight)]
    return st.integers(0, len(table) - 1).flatmap(lambda i: table[i])


@st.composite
def _floor_bin(draw, reach=(1.0, 2.6)):
    r, a = draw(_floats(*reach)), draw(_floats(-0.8, 0.8))
    return (r * math.cos(a), r * math.sin(a), draw(st.sampled_from([0.0, 0.0, -1e-3, 0.3]))), draw(_directions)


@st.composite
def _wall_board(draw):
    """A board at 1.2–2.2 m, up to 1.6 m high (the built-in rig reaches 1.2 m up at 1.7 m), mostly facing the
    robot."""
    x, y, z = draw(_floats(1.2, 2.2)), draw(_floats(-0.6, 0.6)), draw(_floats(0.0, 1.6))
    facing = (-x, -y, 0.0)
    return (x, y, z), draw(st.one_of(st.just(facing), st.just((-1.0, 0.0, 0.0)), _directions))


_far = st.tuples(_floats(-1e7, 1e7), _floats(-1e7, 1e7), _floats(-1e4, 1e7))
_near_base = st.tuples(_floats(-0.5, 0.5), _floats(-0.5, 0.5), _floats(-0.5, 1.5))   # inside and below it too
aims = _weighted(
    (3, _floor_bin()), (3, _wall_board()),
    (1, _floor_bin(reach=(0.0, 4.0))),                                    # behind, beside, at the edges of reach
    (1, st.tuples(st.tuples(_floats(-4, 4), _floats(-4, 4), _floats(-1, 3)), _directions)),
    (1, st.tuples(_far, _directions)), (1, st.tuples(_near_base, _directions)),
    (1, st.tuples(st.tuples(_any, _any, _any), _directions)),            # nan, inf
    (1, st.tuples(_wall_board().map(lambda aim: aim[0]), _not_directions)),
)
arm_positions = _weighted(
    (6, st.just(tuple(HOME))),
    (2, st.tuples(*[_floats(-0.3, 0.3)] * 6).map(lambda d: tuple(HOME + d))),    # near home, as measured
    (1, _six(-2 * math.pi, 2 * math.pi)),                                          # anywhere, even out of range
    (1, st.just((math.nan, -1.9, 1.9, -1.571, -1.571, 0.0))),
)


def _target(rig: Rig, position, normal) -> Target:
    """A direction goes through target_from, as the CLI's does; anything else reaches the planner as it is."""
    if normal is None or all(map(math.isfinite, normal)) and 1e-3 < math.hypot(*normal) < 10.0:
        return target_from(rig, position, normal)
    return Target(position=np.array(position, float), normal=np.array(normal, float), radius=rig.target.radius_m)


def outcome(planner, target: Target, q_now, prefer: str = "robust") -> str:
    """'planned' (and the envelope check, done again here, accepts the plan) or 'refused: …' (one line)."""
    try:
        plan = planner.plan(target, q_now, prefer=prefer)
    except PlanRefused as e:
        assert str(e) and "\n" not in str(e), repr(str(e))
        return f"refused: {e}"
    report = envelope.check(plan.trajectory, planner.arm, planner.velocity_limit, planner.workspace)
    assert report.ok, report.reason
    assert np.all(np.abs(plan.release.qd) <= planner.settings.motion.velocity)
    return "planned"


@PROFILE
@given(rig=rigs(), aim=aims, q_now=arm_positions, prefer=st.sampled_from(["robust", "sensitive"]))
def test_any_target_on_any_rig_is_planned_inside_the_envelope_or_refused(rig, aim, q_now, prefer):
    event(outcome(planner_for(rig), _target(rig, *aim), np.array(q_now), prefer).split(":")[0])


@pytest.mark.parametrize("position", [(1.7, 0.0, 1.15), (1.7, 0.0, 1.1)])
def test_a_high_wall_board_is_planned_on_target_or_refused(position):
    # the reproducers of "no traceback from the planner": a swing Ruckig refuses (joint 2, decelerating into its
    # release speed as the ball's own acceleration asks, would pass its speed limit just before) must not be the
    # end of the plan, nor escape it
    planner = planner_for(RIG)
    target = target_from(RIG, position, (-1.0, 0.0, 0.0))
    if outcome(planner, target, HOME) == "planned":
        plan = planner.plan(target, HOME)
        assert np.linalg.norm(plan.predicted_landing - target.position) < 1e-3


def test_cli_plan_at_a_high_wall_board_exits_cleanly():
    p = subprocess.run(EXE + ["plan", "--target", "1.7", "0", "1.15", "--normal", "-1", "0", "0"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode in (0, 2), p.stderr
    assert "Traceback" not in p.stderr
    if p.returncode == 2:
        lines = [line for line in p.stderr.strip().splitlines() if not line.startswith("warning: ")]
        assert len(lines) == 1 and lines[0].startswith("throwctl: refused: "), p.stderr
