"""Replaying logged throws on the simulated cell: the logged seed reproduces the landing, unsafe replays are
refused before anything moves, incomplete throws are named, and perception re-runs on the logged frames."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest

from throwctl.plan.throw import PlanRefused
from throwctl.record.reader import open_session
from throwctl.replay import (ReplayError, _setpoints, complete_throws, logged_throw, recorded_rig,
                             replay_perception)
from throwctl.rig import load_rig
from throwctl.execute import target_from
from throwctl.session import Session

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
TARGETS = [((1.3, 0.3, 0.0), (0, 0, 1)), ((2.1, -0.5, 0.0), (0, 0, 1)), ((1.7, 0.1, 0.7), (-1, 0, 0))]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A three-throw session with 2 ms release jitter (seed 11): each throw's release differs."""
    out = tmp_path_factory.mktemp("recorded")
    rig = load_rig()
    with Session(rig, out_dir=out, verb="record", seed=11) as s:
        for pos, normal in TARGETS:
            s.throw(target_from(rig, pos, normal))
    return s.path


@pytest.mark.parametrize("value", [None, [None, None, None], [1.7, float("nan"), 0.0], "left", [1.7, 0.0],
                                   {"x": 1}])
def test_a_logged_landing_that_is_not_a_point_is_no_landing(recorded, value):
    # a NaN is written as null; anything else that is not three finite numbers was printed as "nan mm"
    logged = logged_throw(open_session(recorded), 0)
    assert logged.landing is not None and logged.landing.shape == (3,)
    assert dataclasses.replace(logged, result=logged.result | {"landing": value}).landing is None


def test_replay_with_the_logged_seed_reproduces_every_landing_within_1_mm(recorded, tmp_path):
    log = open_session(recorded)
    rig = recorded_rig(log)
    assert rig.sim.seed == 11
    for n in complete_throws(log):            # throws 1 and 2 start from a pose the replay must ease in to
        logged = logged_throw(log, n)
        with Session(rig, out_dir=tmp_path, verb="replay") as s:
            r = s.replay(logged)
        assert r.landing is not None and logged.landing is not None
        assert np.linalg.norm(r.landing - logged.landing) <= 1e-3, n
        assert r.actual_t - r.commanded_t == pytest.approx(
            logged.result["release"]["actual_t"] - logged.result["release"]["commanded_t"], abs=1e-9)
        replay_log = open_session(s.path)
        (plan,) = replay_log.messages("/throw/plan")
        assert plan["replay"] == {"session": str(recorded), "throw": n, "rate": 1.0}
        # the replayed setpoints are the logged ones, sample for sample
        sent = np.array([m["qd"] for m in replay_log.messages("/arm/joint_state/commanded")])
        k = len(logged.qd)
        assert any(np.array_equal(sent[i:i + k], logged.qd) for i in range(len(sent) - k + 1))


def test_a_replay_too_fast_for_the_arm_is_refused_before_anything_moves(recorded, tmp_path):
    log = open_session(recorded)
    logged = logged_throw(log, 1)
    with Session(recorded_rig(log), out_dir=tmp_path, verb="replay") as s:
        q0 = s.devices.arm.state().q.copy()
        with pytest.raises(PlanRefused, match="rate 2: a joint would move at 1[0-9]{2}% of its speed limit"):
            s.replay(logged, rate=2.0)
        assert np.array_equal(s.devices.arm.state().q, q0)
        # nor one so slow it would take hours (and fill the disk): rate 0.0001 was accepted
        with pytest.raises(PlanRefused, match=r"--rate must be in \[0\.05, 2\], got 0\.0001"):
            s.replay(logged, rate=1e-4)
    log2 = open_session(s.path)
    assert log2.summary.get("/arm/joint_state/commanded", 0) == 0
    assert any("replay refused" in m["text"] for m in log2.messages("/log"))


def test_a_logged_setpoint_that_is_not_a_number_is_refused_before_anything_moves(recorded, tmp_path):
    # a NaN is written as null, and a null reads back as NaN: it must not reach the arm
    log = open_session(recorded)
    logged = logged_throw(log, 0)
    q = logged.q.copy()
    q[25, 1] = np.nan
    with Session(recorded_rig(log), out_dir=tmp_path, verb="replay") as s:
        q0 = s.devices.arm.state().q.copy()
        with pytest.raises(PlanRefused, match=r"joint 2 position at t=0\.050 s is nan"):
            s.replay(dataclasses.replace(logged, q=q))
        assert np.array_equal(s.devices.arm.state().q, q0)


@pytest.mark.parametrize("edit", ["spike", "step", "chatter"])
def test_logged_positions_that_jump_are_refused_before_anything_moves(recorded, tmp_path, edit):
    """Setpoints edited with their logged speeds left as they were: +0.5 rad on joint 1 at one setpoint, or at
    every one from there on (250 rad/s for a cycle; run, the step reached 4.4 rad/s measured against a
    3.14 rad/s limit), or ±2 mrad on every other one (1 rad/s of chatter, 1000 rad/s² back and forth). Each
    setpoint is within the joint's range and its logged speed within the limit; the positions are not."""
    log = open_session(recorded)
    logged = logged_throw(log, 0)
    q = logged.q.copy()
    k = len(q) // 2
    t0, dt = (k - 1) * logged.period_s, logged.period_s
    if edit == "chatter":
        q[k::2, 0] += 0.002
        why = r"joint 1's setpoints would accelerate at \d{3,}% of its limit \(12\.0 rad/s²\) at t=\d\.\d{3} s"
    else:
        q[k:k + 1 if edit == "spike" else None, 0] += 0.5
        why = rf"joint 1 would move 0\.[45]\d\d rad between the setpoints at t={t0:.3f} s and {t0 + dt:.3f} s: "
    with Session(recorded_rig(log), out_dir=tmp_path, verb="replay") as s:
        q0 = s.devices.arm.state().q.copy()
        with pytest.raises(PlanRefused, match=why):
            s.replay(dataclasses.replace(logged, q=q))
        assert np.array_equal(s.devices.arm.state().q, q0)


def test_logged_setpoints_that_are_not_joint_vectors_are_a_replay_error():
    log = SimpleNamespace(path="doctored.mcap")
    good = {"q": [0.0] * 6}
    # a NaN is refused by the envelope, not here
    assert np.isnan(_setpoints(log, 3, [good, {"q": [0.1, None, 0, 0, 0, 0]}], "q", 6)[1, 1])
    with pytest.raises(ReplayError, match="doctored.mcap: throw 3's commanded 'q' cannot be read as joint values"):
        _setpoints(log, 3, [good, {"q": [0.0] * 5}], "q", 6)
    with pytest.raises(ReplayError, match="throw 3's commanded 'qd' cannot be read"):
        _setpoints(log, 3, [good], "qd", 6)
    with pytest.raises(ReplayError, match="not one list of joint values per cycle"):
        _setpoints(log, 3, [{"q": 0.5}, {"q": 0.6}], "q", 6)
    with pytest.raises(ReplayError, match="throw 3's commanded 'q' has 3 joint values per cycle; the arm that "
                                          "planned it has 6"):
        _setpoints(log, 3, [{"q": [0.0] * 3}, {"q": [0.1] * 3}], "q", 6)          # was a ValueError traceback


def test_a_slow_replay_is_checked_and_runs(recorded, tmp_path):
    log = open_session(recorded)
    logged = logged_throw(log, 0)
    with Session(recorded_rig(log), out_dir=tmp_path, verb="replay") as s:
        r = s.replay(logged, rate=0.5)
    assert r.loop.cycles >= 2 * len(logged.q) - 2            # twice as long
    assert r.landing is not None                              # lands somewhere else, but it is reported
    assert np.linalg.norm(r.landing - logged.landing) > 0.05


def test_no_such_throw_names_the_complete_ones(recorded):
    log = open_session(recorded)
    with pytest.raises(ReplayError, match=r"throw 7 did not complete in this recording \(complete throws: 0, 1, 2\)"):
        logged_throw(log, 7)


def test_perception_replay_on_logged_frames_agrees_with_the_logged_detection(recorded):
    log = open_session(recorded)
    for n in complete_throws(log):
        out = replay_perception(log, n, recorded_rig(log))
        # the same frames through the same detector: the same point (raw frames against their JPEGs differ by up to
        # 1.4 mm, so a tolerance would let a replay that decodes differently pass)
        assert out["agree"] and out["difference_m"] <= 1e-9, out


KILLED_MID_THROW = textwrap.dedent("""
    import os, signal, sys
    from throwctl.rig import load_rig
    from throwctl.execute import target_from
    from throwctl.session import Session
    rig = load_rig()
    s = Session(rig, out_dir=sys.argv[1], verb="killed", seed=5)
    s.throw(target_from(rig, (1.6, 0.2, 0.0), (0, 0, 1)))
    servo, calls = s.devices.arm.servo, [0]
    def dying(*a):
        calls[0] += 1
        if calls[0] == 300:                      # mid-swing of the second throw
            os.kill(os.getpid(), signal.SIGKILL)
        return servo(*a)
    s.devices.arm.servo = dying
    s.throw(target_from(rig, (2.0, -0.3, 0.0), (0, 0, 1)))
""")


@pytest.mark.timeout(180)
def test_a_session_killed_mid_throw_replays_its_complete_throw(tmp_path):
    p = subprocess.run([sys.executable, "-c", KILLED_MID_THROW, str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == -9, p.stderr
    (path,) = tmp_path.glob("*-killed.mcap")
    log = open_session(path)                      # the writer process finished the file after the kill
    assert complete_throws(log) == [0]
    assert log.summary["/throw/plan"] == 2
    with pytest.raises(ReplayError, match="throw 1 did not complete"):
        logged_throw(log, 1)
    r = run("replay", str(path), "--json", "--out", str(tmp_path / "replays"))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["replay"]["throw"] == 0 and out["difference_m"] <= 1e-3
    for key in ("landing", "logged_landing", "difference_m", "session"):
        assert key in out


def run(*args):
    env = dict(os.environ)
    return subprocess.run(EXE + list(args), capture_output=True, text=True, timeout=150, env=env)


def test_cli_replay_errors_are_one_line(tmp_path, recorded):
    r = run("replay", str(tmp_path / "nope.mcap"))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "no such file" in r.stderr
    r = run("replay", str(recorded), "--throw", "9")
    assert r.returncode == 2 and "throw 9 did not complete" in r.stderr and "Traceback" not in r.stderr
    r = run("replay", str(recorded), "--throw", "-1")                 # was "throw -1 did not complete"
    assert r.returncode == 2 and "argument --throw: must be at least 0, got -1" in r.stderr
    r = run("replay", str(recorded), "--throw", "1", "--rate", "2", "--out", str(tmp_path))
    assert r.returncode == 2 and "refused: replaying throw 1 at rate 2" in r.stderr


def test_replay_refuses_a_changed_calibration_unless_forced(recorded, tmp_path):
    from calibration import records
    rig = recorded_rig(open_session(recorded))
    # the recording was made with no release-delay record in force; now the cell has one
    records.write(records.make("release_delay", rig=rig.name, gripper=rig.gripper,
                               values={"release_delay_s": 0.041}), "calibration/records")
    r = run("replay", str(recorded), "--throw", "0", "--json", "--out", str(tmp_path))
    assert r.returncode == 2 and "calibration" in r.stderr and "pass --force" in r.stderr, r.stderr
    assert not list(tmp_path.glob("*.mcap"))                 # refused before a session (or motion) started
    r = run("replay", str(recorded), "--throw", "0", "--json", "--force", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["difference_m"] <= 1e-3      # the setpoints are the logged ones either way


def test_a_throw_after_a_move_and_an_aborted_throw_replays_its_own_setpoints(tmp_path):
    """In a console session a move (`home`) and a throw stopped by Ctrl-C come before the next throw. The move's
    setpoints carry the next throw's tag, so a replay took them for the throw's first cycles; the aborted throw
    reused the next one's index, and a replay mixed the two (its plan with the other's result)."""
    rig = load_rig()
    target = target_from(rig, (1.7, 0.0, 0.0), (0, 0, 1))
    with Session(rig, out_dir=tmp_path, verb="console", seed=3) as s:
        q_off = np.array(rig.arm.home_q_rad) + [0.3, 0.1, -0.1, 0, 0, 0]
        s.move_to(q_off)                                   # tagged with the next throw's index, 0
        stop = {"after": 60}

        def interrupt(_t):                                  # Ctrl-C in the middle of the throw
            stop["after"] -= 1
            if stop["after"] == 0:
                raise KeyboardInterrupt
        loop = s.executor.loop                         # (the test's hook into the loop: Ctrl-C mid-run)
        run = loop.run
        loop.run = lambda *a, **k: run(*a, **{**k, "on_cycle": interrupt})
        with pytest.raises(KeyboardInterrupt):
            s.throw(target)
        loop.run = run
        s.move_to(rig.arm.home_q_rad)
        plan = s.plan(target)                              # what the next throw plans, from the same state
        r = s.throw(target)
    assert r.index == 1                                    # the aborted throw kept index 0
    log = open_session(s.path)
    assert [m["throw"] for m in log.messages("/throw/plan")] == [0, 1]
    assert complete_throws(log) == [1]
    logged = logged_throw(log, 1)
    ks = np.arange(len(logged.q)) * logged.period_s
    expected = np.array([plan.trajectory.sample(t)[0] for t in ks])
    assert len(logged.q) == int(round(plan.trajectory.duration / logged.period_s)) + 1
    assert np.allclose(logged.q, expected, atol=1e-12)
    with Session(recorded_rig(log), out_dir=tmp_path, verb="replay") as s2:
        again = s2.replay(logged)
    assert np.linalg.norm(again.landing - logged.landing) <= 1e-3
