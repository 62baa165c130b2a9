"""throwctl.plan.kinematics against the MuJoCo model built from the same DH table, and against itself."""
import dataclasses
import math

import mujoco
import numpy as np
import pytest

from drivers.sim.models.ur5e import standalone_xml
from throwctl.plan.kinematics import SerialArm

BASE = (0.4, -0.25, 0.8)
TOOL = 0.17


def _rot(axis, ang):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(ang) * k + (1 - math.cos(ang)) * k @ k


def _dh_reference(arm, q):
    """Plain 4x4 product world <- frame i for i = 0..6, and world <- TCP."""
    out = [arm.base.copy()]
    t = arm.base.copy()
    for qi, d, a, al in zip(q, arm.d, arm.a, arm.alpha):
        c, s, ca, sa = math.cos(qi), math.sin(qi), math.cos(al), math.sin(al)
        t = t @ np.array([[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]])
        out.append(t)
    return out, t @ arm.tool


def _rot_err(ra, rb):
    r = ra @ rb.T
    return math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))


@pytest.fixture(scope="module")
def arm():
    return SerialArm.ur5e(base_position=BASE, tool_length=TOOL)


@pytest.fixture(scope="module")
def mj():
    model = mujoco.MjModel.from_xml_string(standalone_xml(BASE, TOOL))
    return model, mujoco.MjData(model)


@pytest.fixture(scope="module")
def configs(arm):
    return np.random.default_rng(7).uniform(arm.lower, arm.upper, size=(50, 6))


def _well_conditioned(arm, rng, n):
    """Random configurations within limits away from wrist, elbow and shoulder singularities."""
    out = []
    while len(out) < n:
        q = rng.uniform(arm.lower, arm.upper)
        if abs(math.sin(q[4])) < 0.2 or abs(math.sin(q[2])) < 0.2:
            continue
        if np.linalg.svd(arm.jacobian(q), compute_uv=False)[-1] < 0.05:
            continue
        out.append(q)
    return out


# ---------------------------------------------------------------------------- forward kinematics
def test_fk_and_frames_match_mujoco_sites(arm, mj, configs):
    model, data = mj
    for q in configs:
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        frames = arm.frames(q)
        assert frames.shape == (8, 3)
        ref, _ = _dh_reference(arm, q)
        for i in range(7):
            site = data.site(f"frame{i}")
            np.testing.assert_allclose(frames[i], site.xpos, rtol=0, atol=1e-9)
            # orientation of every DH frame: MuJoCo site vs the reference product (fk's chain is checked below)
            np.testing.assert_allclose(ref[i][:3, :3], site.xmat.reshape(3, 3), rtol=0, atol=1e-9)
        tcp = data.site("tcp")
        np.testing.assert_allclose(frames[7], tcp.xpos, rtol=0, atol=1e-9)
        t = arm.fk(q)
        assert t.shape == (4, 4)
        np.testing.assert_allclose(t[:3, 3], tcp.xpos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(t[:3, :3], tcp.xmat.reshape(3, 3), rtol=0, atol=1e-9)
        np.testing.assert_array_equal(t[3], [0, 0, 0, 1])


def test_fk_matches_dh_product_with_rotated_base_and_offset_tool(arm):
    base = np.eye(4)
    base[:3, :3] = _rot([1, 2, 0.5], 2.1)
    base[:3, 3] = [-1.0, 0.5, 2.0]
    tool = np.eye(4)
    tool[:3, :3] = _rot([0.3, -1, 0.2], 0.7)
    tool[:3, 3] = [0.02, -0.03, 0.12]
    mounted = dataclasses.replace(arm, base=base, tool=tool)
    for q in np.random.default_rng(3).uniform(arm.lower, arm.upper, size=(30, 6)):
        ref, ref_tcp = _dh_reference(mounted, q)
        np.testing.assert_allclose(mounted.fk(q), ref_tcp, rtol=0, atol=1e-12)
        want = np.array([t[:3, 3] for t in ref] + [ref_tcp[:3, 3]])
        np.testing.assert_allclose(mounted.frames(q), want, rtol=0, atol=1e-12)


def test_general_dh_twists(arm):
    """Twists other than 0 and +-pi/2 take the general path; check it against the plain product too."""
    odd = SerialArm(d=[0.1, 0.02, -0.05, 0.12, 0.09, 0.08], a=[0.05, -0.4, -0.35, 0.01, 0.02, 0.0],
                    alpha=[1.2, -0.3, 0.0, 2.0, -1.0, 0.4], base=arm.base, tool=arm.tool,
                    lower=arm.lower, upper=arm.upper)
    qs = np.random.default_rng(4).uniform(-3, 3, size=(20, 6))
    for q in qs:
        ref, ref_tcp = _dh_reference(odd, q)
        np.testing.assert_allclose(odd.fk(q), ref_tcp, rtol=0, atol=1e-12)
        np.testing.assert_allclose(odd.frames(q)[:7], [t[:3, 3] for t in ref], rtol=0, atol=1e-12)
    np.testing.assert_allclose(odd.frames_batch(qs), np.stack([odd.frames(q) for q in qs]), rtol=0, atol=1e-12)
    with pytest.raises(NotImplementedError):
        odd.ik(odd.fk(qs[0]), qs[0])


def test_frames_batch_equals_frames(arm, configs):
    batch = arm.frames_batch(configs)
    assert batch.shape == (len(configs), 8, 3)
    np.testing.assert_allclose(batch, np.stack([arm.frames(q) for q in configs]), rtol=0, atol=1e-12)
    assert arm.frames_batch(np.empty((0, 6))).shape == (0, 8, 3)


def test_accepts_lists_and_is_immutable(arm, configs):
    q = configs[0]
    np.testing.assert_array_equal(arm.fk(list(q)), arm.fk(q))
    with pytest.raises(dataclasses.FrozenInstanceError):
        arm.d = np.zeros(6)
    with pytest.raises(ValueError):
        arm.d[0] = 1.0


# ---------------------------------------------------------------------------- differential kinematics
def test_jacobian_matches_mujoco(arm, mj, configs):
    model, data = mj
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    jp = np.zeros((3, model.nv))
    jr = np.zeros((3, model.nv))
    for q in configs:
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, site)
        j = arm.jacobian(q)
        assert j.shape == (6, 6)
        np.testing.assert_allclose(j[:3], jp[:, :6], rtol=0, atol=1e-9)
        np.testing.assert_allclose(j[3:], jr[:, :6], rtol=0, atol=1e-9)


def test_jacobian_matches_finite_differences_of_fk(arm, configs):
    h = 1e-6
    for q in configs[:20]:
        j = arm.jacobian(q)
        t0 = arm.fk(q)
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            tp, tm = arm.fk(q + dq), arm.fk(q - dq)
            np.testing.assert_allclose((tp[:3, 3] - tm[:3, 3]) / (2 * h), j[:3, i], rtol=0, atol=1e-8)
            w = ((tp[:3, :3] - tm[:3, :3]) / (2 * h)) @ t0[:3, :3].T      # skew(omega)
            np.testing.assert_allclose([w[2, 1], w[0, 2], w[1, 0]], j[3:, i], rtol=0, atol=1e-8)


def test_tcp_velocity_is_jacobian_times_qd(arm, configs):
    rng = np.random.default_rng(5)
    for q in configs[:20]:
        qd = rng.uniform(-3, 3, 6)
        np.testing.assert_allclose(arm.tcp_velocity(q, qd), arm.jacobian(q)[:3] @ qd, rtol=0, atol=1e-13)


def test_tcp_acceleration_matches_finite_difference_of_velocity_along_path(arm):
    """q(t) smooth and non-polynomial: a(t) should equal d/dt tcp_velocity(q(t), qd(t))."""
    rng = np.random.default_rng(6)
    amp, freq, phase = rng.uniform(0.5, 1.5, 6), rng.uniform(0.5, 3.0, 6), rng.uniform(0, 6, 6)
    q0 = rng.uniform(-1, 1, 6)

    def path(t):
        arg = freq * t + phase
        return q0 + amp * np.sin(arg), amp * freq * np.cos(arg), -amp * freq ** 2 * np.sin(arg)

    h = 1e-5
    for t in np.linspace(0.0, 2.0, 25):
        q, qd, qdd = path(t)
        fd = (arm.tcp_velocity(*path(t + h)[:2]) - arm.tcp_velocity(*path(t - h)[:2])) / (2 * h)
        np.testing.assert_allclose(arm.tcp_acceleration(q, qd, qdd), fd, rtol=0, atol=1e-7)


def test_jdot_qd_matches_finite_difference_of_jacobian(arm, configs):
    rng = np.random.default_rng(8)
    h = 1e-6
    for q in configs[:20]:
        qd = rng.uniform(-3, 3, 6)
        fd = (arm.jacobian(q + h * qd) - arm.jacobian(q - h * qd)) / (2 * h) @ qd
        np.testing.assert_allclose(arm.jdot_qd(q, qd), fd, rtol=0, atol=1e-7)
        qdd = rng.uniform(-5, 5, 6)
        np.testing.assert_allclose(arm.tcp_acceleration(q, qd, qdd),
                                   arm.jacobian(q)[:3] @ qdd + arm.jdot_qd(q, qd)[:3], rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------- inverse kinematics
def _check_solution(arm, sol, target):
    assert sol is not None
    assert sol.shape == (6,) and np.all(np.isfinite(sol))
    assert np.all(sol >= arm.lower) and np.all(sol <= arm.upper)
    t = arm.fk(sol)
    assert np.linalg.norm(t[:3, 3] - target[:3, 3]) < 1e-7
    assert _rot_err(t[:3, :3], target[:3, :3]) < 1e-6


def test_ik_round_trip_near_seed_recovers_q(arm):
    rng = np.random.default_rng(11)
    for q in _well_conditioned(arm, rng, 100):
        target = arm.fk(q)
        sol = arm.ik(target, q + rng.normal(0, 0.01, 6))
        _check_solution(arm, sol, target)
        np.testing.assert_allclose(sol, q, rtol=0, atol=1e-7)


def test_ik_far_seed_returns_valid_solution(arm):
    rng = np.random.default_rng(12)
    for q in _well_conditioned(arm, rng, 100):
        target = arm.fk(q)
        _check_solution(arm, arm.ik(target, rng.uniform(arm.lower, arm.upper)), target)


def test_ik_picks_nearest_branch(arm):
    rng = np.random.default_rng(13)
    for q in _well_conditioned(arm, rng, 20):
        target = arm.fk(q)
        seed = rng.uniform(arm.lower, arm.upper)
        sol = arm.ik(target, seed)
        # every raw branch, shifted by 2 pi multiples, is no nearer the seed than the answer
        for br in arm.ik_branches(target, seed):
            for k in np.ndindex(*(3,) * 6):
                cand = np.asarray(br) + 2 * np.pi * (np.array(k) - 1)
                if np.all(cand >= arm.lower) and np.all(cand <= arm.upper):
                    assert np.linalg.norm(sol - seed) <= np.linalg.norm(cand - seed) + 1e-9


def test_ik_with_rotated_base_and_tool(arm):
    base = np.eye(4)
    base[:3, :3] = _rot([0, 1, 0], math.pi)     # ceiling mount
    base[:3, 3] = [0.2, 0.1, 2.5]
    tool = np.eye(4)
    tool[:3, :3] = _rot([1, 0, 0], 0.5)
    tool[:3, 3] = [0.0, 0.04, 0.2]
    mounted = dataclasses.replace(arm, base=base, tool=tool)
    rng = np.random.default_rng(14)
    for q in _well_conditioned(mounted, rng, 50):
        target = mounted.fk(q)
        sol = mounted.ik(target, q + rng.normal(0, 0.01, 6))
        _check_solution(mounted, sol, target)
        np.testing.assert_allclose(sol, q, rtol=0, atol=1e-7)


def test_ik_unreachable_returns_none(arm):
    target = np.eye(4)
    target[:3, 3] = np.asarray(BASE) + [3.0, 0.0, 0.0]
    assert arm.ik(target, np.zeros(6)) is None
    target[:3, 3] = np.asarray(BASE) + [0.0, 0.0, 3.0]
    assert arm.ik(target, np.zeros(6)) is None
    # wrist centre inside the shoulder-offset cylinder around the base axis
    target = np.eye(4)
    target[:3, 3] = np.asarray(BASE) + [0.0, 0.0, 0.3 + TOOL + 0.0996]
    assert arm.ik(target, np.zeros(6)) is None
    nan_pose = np.full((4, 4), np.nan)
    assert arm.ik(nan_pose, np.zeros(6)) is None


def test_ik_joint_limits_respected():
    """A narrowed elbow range rules out the elbow branch the seed would prefer."""
    arm = SerialArm.ur5e(BASE, TOOL)
    q = np.array([0.4, -1.3, 1.6, -1.0, 1.2, 0.3])
    target = arm.fk(q)
    narrow = dataclasses.replace(arm, lower=np.r_[arm.lower[:2], -math.pi, arm.lower[3:]],
                                 upper=np.r_[arm.upper[:2], 0.0, arm.upper[3:]])
    sol = narrow.ik(target, q)
    _check_solution(narrow, sol, target)
    assert sol[2] <= 0.0
    none = dataclasses.replace(arm, lower=np.r_[arm.lower[:2], 3.0, arm.lower[3:]],
                               upper=np.r_[arm.upper[:2], 3.1, arm.upper[3:]])
    assert none.ik(target, q) is None


@pytest.mark.parametrize("q", [
    [0.3, -1.2, 1.5, -0.4, 0.0, 0.7],          # wrist singular, s5 = 0
    [0.3, -1.2, 1.5, -0.4, math.pi, 0.7],      # wrist singular, s5 = 0 (flipped)
    [0.3, -1.2, 1.5, -0.4, 1e-9, 0.7],         # nearly wrist singular
    [0.3, -1.2, 0.0, -0.4, 1.0, 0.7],          # elbow stretched, s3 = 0
    [0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0],   # UR "home": wrist and elbow singular together
])
def test_ik_singular_configurations(arm, q):
    target = arm.fk(q)
    for seed in (np.asarray(q) + 0.01, np.zeros(6), np.full(6, 2.0)):
        _check_solution(arm, arm.ik(target, seed), target)


def test_ik_shoulder_singularity(arm):
    """Wrist centre exactly on the shoulder-offset cylinder: the two shoulder branches merge."""
    d = arm.d
    # pose with z6 pointing down and the wrist centre at radius d4 from the base axis
    target = np.eye(4)
    target[:3, :3] = np.diag([1.0, -1.0, -1.0])
    wrist = np.asarray(BASE) + [0.0, d[3], 0.4]
    target[:3, 3] = wrist + (d[5] + TOOL) * target[:3, 2]
    _check_solution(arm, arm.ik(target, np.zeros(6)), target)


def test_ik_branches_all_reach_the_pose(arm):
    rng = np.random.default_rng(15)
    counts = []
    for q in _well_conditioned(arm, rng, 40):
        target = arm.fk(q)
        branches = arm.ik_branches(target, q)
        counts.append(len(branches))
        wrapped = [np.angle(np.exp(1j * (np.asarray(br) - q))) for br in branches]
        assert min(np.abs(w).max() for w in wrapped) < 1e-9         # q itself is one of the branches
        for br in branches:
            t = arm.fk(br)
            assert np.linalg.norm(t[:3, 3] - target[:3, 3]) < 1e-12
            assert _rot_err(t[:3, :3], target[:3, :3]) < 1e-7   # acos is coarse near 0; the fk check is exact
    assert 8 in counts and set(counts) <= {2, 4, 6, 8}    # poses far out lose a shoulder/elbow pair


def test_ik_newton_refinement_polishes_a_rough_closed_form(arm, monkeypatch):
    """Corrupt the closed-form branches by ~1e-4 rad: the Newton steps must bring them back to 1e-7 m / 1e-6 rad."""
    rng = np.random.default_rng(16)
    exact = SerialArm._branches

    def rough(self, target, seed6):
        return [tuple(np.asarray(b) + rng.normal(0, 1e-4, 6)) for b in exact(self, target, seed6)]

    monkeypatch.setattr(SerialArm, "_branches", rough)
    for q in _well_conditioned(arm, rng, 20):
        target = arm.fk(q)
        sol = arm.ik(target, q + rng.normal(0, 0.01, 6))
        _check_solution(arm, sol, target)
        np.testing.assert_allclose(sol, q, rtol=0, atol=1e-7)


def test_the_ur5e_table_is_universal_robots_published_one():
    """An anchor outside the code: UR's published UR5e DH parameters (d1 0.1625, a2 −0.425, a3 −0.3922,
    d4 0.1333, d5 0.0997, d6 0.0996 m). At all joints zero the flange is at (a2 + a3, −(d4 + d6), d1 − d5) in
    the base frame, its z axis along −y; a tool of length L moves the TCP L further along it. Every FK in
    throwctl (the planner, the emulator's actual_TCP_pose) is built from this one table."""
    flange = SerialArm.ur5e(tool_length=0.0).fk(np.zeros(6))
    assert np.allclose(flange[:3, 3], [-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997], atol=1e-9)
    assert np.allclose(flange[:3, 2], [0, -1, 0], atol=1e-12)
    tcp = SerialArm.ur5e(tool_length=TOOL).fk(np.zeros(6))
    assert np.allclose(tcp[:3, 3], flange[:3, 3] + [0, -TOOL, 0], atol=1e-9)
    # shoulder lift −90°: the upper arm and forearm point straight up from the shoulder
    up = SerialArm.ur5e(tool_length=0.0).fk(np.array([0, -math.pi / 2, 0, 0, 0, 0]))
    assert np.allclose(up[:3, 3][[0, 2]], [-0.0997, 0.1625 + 0.425 + 0.3922], atol=1e-9)
