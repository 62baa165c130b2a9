"""DartBot's tactile policy end to end on the simulated dart cell: real MuJoCo, real SB3 TD3 training (a short
run), the policy saved, reloaded and acting deterministically, the paper's evaluation as JSON, `throw --policy`.
"""
import json
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from throwctl.learn import LearnMissing, TrainError, require
from throwctl.learn.env import TACTILE_SCALE_PX, DartCells, DartEnv, TactileScale, reward_of
from throwctl.learn.policy import TactilePolicy
from throwctl.learn.train import TrainSettings, read_meta, tactile_scale_of, train
from throwctl.plan.dart_throw import RANGES
from throwctl.record.reader import open_session
from throwctl.rig import load_rig

EXE = [shutil.which("throwctl")] if shutil.which("throwctl") else [sys.executable, "-m", "throwctl"]
SHORT = TrainSettings(learning_starts=16, train_freq_episodes=1, batch_size=16)


def run(*args, cwd=None):
    return subprocess.run(EXE + list(args), capture_output=True, text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A policy trained for 40 throws on darts 1 and 2 (its first 16 random, then TD3 updating every episode)."""
    out = tmp_path_factory.mktemp("policy")
    lines = []
    progress, path = train(load_rig(cell="dartbot"), (1, 2), 40, out, SHORT, report=lines.append,
                           checkpoint_every=16)
    return out, progress, lines


def test_the_environment_passes_gymnasiums_and_sb3s_checkers(tmp_path):
    from gymnasium.utils.env_checker import check_env as gymnasium_check
    from stable_baselines3.common.env_checker import check_env as sb3_check
    env = DartEnv(DartCells(load_rig(cell="dartbot"), (1, 2), tmp_path, 1, "check"))
    try:
        gymnasium_check(env, skip_render_check=True)      # includes: the same seed gives the same episode
        sb3_check(env, warn=True)
        obs, info = env.reset(seed=3)
        assert obs.shape == (24,) and np.all(obs[20:] == 0.0) and info["dart"] in (1, 2)
        assert np.all(obs[:20] > 0.0) and np.all(np.diff(obs[:10]) >= 0.0)     # ten largest, ascending
        obs2, reward, terminated, truncated, step = env.step(np.array([0.5, -0.5, 0.0, 1.0], np.float32))
        np.testing.assert_allclose(obs2[20:], [0.5, -0.5, 0.0, 1.0])            # the action it just took
        np.testing.assert_allclose(obs2[:20], obs[:20])                          # the episode's one probe
        assert reward == reward_of(env.last_result) and not truncated and not terminated
        assert step["action"]["release_s"] == pytest.approx(0.84)
    finally:
        env.close()


def test_a_short_training_records_every_throw_and_saves_what_resuming_needs(trained):
    out, progress, lines = trained
    assert progress.throws == 40 and progress.episodes >= 4
    assert lines and lines[-1].startswith("throws 40/40")
    meta = read_meta(out)
    assert meta["throws"] == 40 and meta["darts"] == [1, 2] and meta["settings"]["net_arch"] == [256, 256]
    assert (out / "policy.zip").stat().st_size > 0 and (out / "replay_buffer.pkl").stat().st_size > 0
    # a policy every 16 throws, the replay buffer (hundreds of MB at Table II's size) with the newest only
    kept = sorted(str(p.relative_to(out / "checkpoints")) for p in (out / "checkpoints").rglob("*.*"))
    assert kept == ["throw-16/policy.zip", "throw-32/policy.zip", "throw-32/replay_buffer.pkl"]
    sessions = sorted((out / "throws").glob("*.mcap"))
    assert {p.name.split("-train-")[1] for p in sessions} == {"dart1.mcap", "dart2.mcap"}
    throws = sum(len(list(open_session(p).messages("/throw/result"))) for p in sessions)
    probes = sum(len(list(open_session(p).messages("/tactile/probe"))) for p in sessions)
    # one probe per episode (the last one may still have been running when the budget ran out)
    assert throws == 40 and probes in (progress.episodes, progress.episodes + 1)


def test_the_saved_policy_reloads_and_acts_deterministically_within_table_i(trained):
    out, _, _ = trained
    policy = TactilePolicy.load(out)
    touch = np.linspace(0.05, 0.15, 20)
    a, b = policy.decide(touch), TactilePolicy.load(out / "policy.zip").decide(touch)
    assert a == b
    for value, (lo, hi) in zip((a.psi_rad, a.height_m, a.angle_rad, a.release_s), RANGES):
        assert lo <= value <= hi
    # its observation is the training's: the values over Table II's fixed tactile scale, then the previous action
    assert policy.scale == TactileScale.fixed(TACTILE_SCALE_PX)
    obs = policy.observation(touch, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(obs, np.r_[touch / TACTILE_SCALE_PX, 0.1, 0.2, 0.3, 0.4], rtol=1e-6)


def test_training_resumes_from_its_directory(trained, tmp_path, monkeypatch):
    out, _, _ = trained
    scratch = tmp_path / "tempdir"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    progress, _ = train(load_rig(cell="dartbot"), (1, 2), 6, tmp_path / "resumed", resume=out)
    assert progress.throws == 6 and read_meta(tmp_path / "resumed")["throws"] == 46
    assert read_meta(tmp_path / "resumed")["settings"] == read_meta(out)["settings"]
    assert list(scratch.iterdir()) == []        # SB3's logger left no SB3-<time> folder behind
    # the resumed cells draw new grasps and gel noise, not the first run's from its throw 0 again
    def first_probes(folder):
        return {p.name.split("-train-")[1]: next(iter(open_session(p).messages("/tactile/probe")))["features"]
                for p in sorted((folder / "throws").glob("*.mcap"))}
    before, after = first_probes(out), first_probes(tmp_path / "resumed")
    assert after and all(np.abs(np.subtract(before[k], v)).max() > 1e-3 for k, v in after.items() if k in before)
    with pytest.raises(TrainError, match="not a training directory"):
        train(load_rig(cell="dartbot"), (1, 2), 6, tmp_path / "x", resume=tmp_path / "nothing")


def test_evaluate_json_gives_each_mode_per_dart_beside_the_paper(trained, tmp_path):
    out, _, _ = trained
    p = run("evaluate", "--policy", str(out), "--darts", "1,3", "--throws", "3", "--json", "--out", str(tmp_path),
            cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    report = json.loads(p.stdout)
    assert list(report["modes"]) == ["policy", "zeroed", "fixed", "analytic"] and report["trained_on"] == [1, 2]
    for mode, res in report["modes"].items():
        assert set(res["per_dart"]) == {"1", "3"} and res["wall_per_throw_s"] > 0.0
        assert set(res["groups"]) == {"seen", "unseen"}
        for d in res["per_dart"].values():
            assert d["throws"] == 3 and 0 <= d["stuck"] <= 3 and d["success_rate"] == pytest.approx(d["stuck"] / 3)
            assert (d["mean_error_m"] is None) == (d["stuck"] == 0)
            if d["stuck"]:
                assert 0.0 <= d["mean_error_m"] <= 0.15 and d["sd_m"] >= 0.0
    assert report["paper"]["2"] == {"success_rate": 31 / 40, "mean_error_m": 0.025, "sd_m": 0.0138}
    assert report["fixed_action"] == pytest.approx({"psi_deg": 0.0, "height_mm": 0.0, "angle_deg": 1.5,
                                                    "release_s": 0.80})


def test_evaluate_throws_a_fixed_action_written_in_table_is_units(tmp_path):
    p = run("evaluate", "--modes", "fixed", "--fixed-action", "0.5,-1,0,0.794", "--darts", "1", "--throws", "2",
            "--json", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    want = {"psi_deg": 0.5, "height_mm": -1.0, "angle_deg": 0.0, "release_s": 0.794}
    assert json.loads(p.stdout)["fixed_action"] == pytest.approx(want)
    (session,) = (tmp_path / "fixed").glob("*.mcap")
    thrown = [m["plan"]["action"] for m in open_session(session).messages("/throw/plan")]
    assert len(thrown) == 2 and all(a == pytest.approx(want) for a in thrown)
    p = run("evaluate", "--modes", "fixed", "--fixed-action", "0,-2,1.5,0.8", cwd=tmp_path)
    assert p.returncode == 2 and p.stderr == "throwctl: --fixed-action height_mm -2: outside Table I's -1 to 1\n"


def test_throw_with_a_policy_probes_decides_and_throws_at_the_board(trained, tmp_path):
    out, _, _ = trained
    p = run("throw", "--cell", "dartbot", "--policy", str(out), "--json", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert len(r["probe"]["features"]) == 20
    assert -2.0 <= r["action"]["psi_deg"] <= 2.0 and 0.76 <= r["action"]["release_s"] <= 0.84
    assert r["impact"]["surface"] in ("target", "floor") and r["target"] == [1.7, 0.0, 1.73]
    commands = [m["command"] for m in open_session(r["session"]).messages("/gripper/command")]
    assert commands[-3:] == ["regrasp", "loosen", "open"]


def test_bad_training_input_is_one_line_before_anything_runs(tmp_path):
    p = run("train", "--set", "learning_rat=1", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "KEY one of learning_rate" in p.stderr
    p = run("train", "--darts", "1,7", "--out", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2 and "--darts 1,7: comma-separated dart numbers from 1 to 5" in p.stderr
    p = run("train", "--resume", str(tmp_path), "--set", "gamma=0", "--out", str(tmp_path / "more"), cwd=tmp_path)
    assert p.returncode == 2 and "continues with the training's own settings" in p.stderr
    p = run("throw", "--cell", "dartbot", "--policy", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2 and "not a training directory" in p.stderr


def test_a_missing_learn_extra_is_named_in_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)          # as if not installed
    with pytest.raises(LearnMissing, match=r"stable_baselines3 not installed: pip install -e '\.\[learn\]'"):
        require()


def test_the_options_beyond_table_ii_leave_it_the_default_and_do_what_they_say(tmp_path):
    import torch

    from throwctl.learn.train import _learned_rewards, _model
    table_ii = TrainSettings()
    assert (table_ii.actor_init, table_ii.reward_scale, table_ii.action_cost) == ("random", 1.0, 0.0)
    s = TrainSettings().with_overrides(["actor_init=base", "reward_scale=0.01"])
    assert (s.actor_init, s.reward_scale, s.learning_rate) == ("base", 0.01, 1e-4)
    assert (TrainSettings().tactile_norm, TrainSettings().tactile_scale_px) == ("fixed", TACTILE_SCALE_PX)
    with pytest.raises(TrainError, match=r"actor_init takes random, base or an action of Table I, .*'zero'"):
        TrainSettings().with_overrides(["actor_init=zero"])
    with pytest.raises(TrainError, match=r"actor_init=0,-2,0,0.8: .*\(height_mm -2: outside Table I's -1 to 1\)"):
        TrainSettings().with_overrides(["actor_init=0,-2,0,0.8"])
    regrasped = TrainSettings().with_overrides(["actor_init=0,-1,0,0.79"])
    with pytest.raises(TrainError, match="tactile_norm takes one of fixed, standard"):
        TrainSettings().with_overrides(["tactile_norm=z"])
    env = DartEnv(DartCells(load_rig(cell="dartbot"), (1, 2), tmp_path, 1, "check"))
    try:
        obs = np.r_[np.linspace(0.3, 0.9, 20), 0.5, -0.5, 0.0, 1.0].astype(np.float32)
        # the base start: the untrained actor (and its target) gives action 0, the base throw, whatever it sees
        model = _model(env, s)
        assert np.all(model.predict(obs, deterministic=True)[0] == 0.0)
        assert torch.all(model.actor_target(torch.as_tensor(obs)[None]) == 0.0)
        assert np.any(_model(env, TrainSettings()).predict(obs, deterministic=True)[0] != 0.0)
        # a start at an action of Table I's: the untrained policy throws it (a range's end just inside it)
        np.testing.assert_allclose(_model(env, regrasped).predict(obs, deterministic=True)[0],
                                   [0.0, -0.98, -0.98, -0.25], atol=1e-6)
        # weight decay reaches both the actor's and the critics' optimisers (Table II: none)
        decayed = _model(env, TrainSettings().with_overrides(["weight_decay=0.01"]))
        assert [o.param_groups[0]["weight_decay"] for o in (decayed.actor.optimizer, decayed.critic.optimizer)] \
            == [0.01, 0.01]
        assert model.critic.optimizer.param_groups[0]["weight_decay"] == 0.0
        # reward scaling is what TD3 sees; the environment's own rewards (and its info) are the paper's
        scaled = _learned_rewards(env, 0.01)
        scaled.reset(seed=5)
        _, r, *_ = scaled.step(np.zeros(4, np.float32))
        assert r == pytest.approx(reward_of(env.last_result) * 0.01)
        # the action's price: its squared length times the cost, taken before the scale
        priced = _learned_rewards(env, 0.5, action_cost=20.0)
        priced.reset(seed=5)
        _, r, *_ = priced.step(np.array([0.5, 0.0, -1.0, 0.0], np.float32))
        assert r == pytest.approx((reward_of(env.last_result) - 20.0 * 1.25) * 0.5)
        # … measured from where the actor starts, each value's square weighted
        weights = TrainSettings().with_overrides(["action_weights=10,1,1,1"]).action_weights
        priced = _learned_rewards(env, 1.0, action_cost=20.0, start=regrasped.start(), weights=weights)
        priced.reset(seed=5)
        _, r, *_ = priced.step(np.array([0.5, -0.98, -0.88, -0.25], np.float32))
        assert r == pytest.approx(reward_of(env.last_result) - 20.0 * (10 * 0.25 + 0.01))
        with pytest.raises(TrainError, match="action_weights takes four weights ≥ 0 for ψ, h_o, α_o, t"):
            TrainSettings().with_overrides(["action_weights=10,1,1"])
        assert _learned_rewards(env, 1.0) is env
    finally:
        env.close()


def test_a_standardised_tactile_scale_spreads_the_training_darts_apart(tmp_path):
    from throwctl.learn.train import _tactile_scale
    cells = DartCells(load_rig(cell="dartbot"), (1, 2), tmp_path, 1, "scale")
    try:
        scale = _tactile_scale(cells, TrainSettings().with_overrides(["tactile_norm=standard", "tactile_probes=3"]))
        # over the fixed scale darts 1 and 2 (3.81 and 4.39 g) differ by a few hundredths of the inputs' range;
        # standardised, the lighter dart reads below its mean and the heavier above, by order 1
        one, two = (np.mean([scale.apply(cells.session(d).probe().vector()) for _ in range(2)]) for d in (1, 2))
        assert one < -0.3 and two > 0.3
        fixed = TactileScale.fixed()
        assert abs(np.mean(fixed.apply(cells.session(2).probe().vector()) - fixed.apply(
            cells.session(1).probe().vector()))) < 0.1
        assert TactileScale.from_dict(scale.to_dict()) == scale and min(scale.spread) > 0.0
        # a training directory written before scales could be standardised keeps its fixed scale's px only
        assert tactile_scale_of({"tactile_scale_px": 0.1}) == TactileScale.fixed(0.1)
        assert tactile_scale_of({"tactile": scale.to_dict(), "tactile_scale_px": 0.1}) == scale
        with pytest.raises(TrainError, match="tactile_probes=1: at least 2"):
            _tactile_scale(cells, TrainSettings().with_overrides(["tactile_norm=standard", "tactile_probes=1"]))
    finally:
        cells.close()


def test_a_scale_on_principal_axes_passes_the_darts_difference_and_drops_the_rest(tmp_path):
    from throwctl.learn.train import _tactile_scale
    cells = DartCells(load_rig(cell="dartbot"), (1, 2), tmp_path, 1, "axes")
    try:
        settings = TrainSettings().with_overrides(["tactile_norm=standard", "tactile_probes=4", "tactile_axes=1"])
        scale = _tactile_scale(cells, settings)
        axis = np.asarray(scale.axes[0])
        assert len(scale.axes) == 1 and np.linalg.norm(axis) == pytest.approx(1.0)
        # what reaches the policy lies on the one axis, and on it the lighter dart and the heavier fall apart
        one, two = (np.mean([scale.apply(cells.session(d).probe().vector()) @ axis for _ in range(3)])
                    for d in (1, 2))
        assert abs(one - two) > 4.0 and one * two < 0.0
        seen = scale.apply(cells.session(1).probe().vector())
        np.testing.assert_allclose(seen, (seen @ axis) * axis, atol=1e-12)
        # a reading off the axis (in the standardised values) is dropped whole: the centre, as zeroed touch
        across = np.linalg.svd(axis[None, :])[2][1]
        np.testing.assert_allclose(scale.apply(np.asarray(scale.centre) + 2.0 * across * scale.spread), 0.0,
                                   atol=1e-12)
        assert TactileScale.from_dict(scale.to_dict()) == scale
        with pytest.raises(TrainError, match=r"tactile_axes=21: 0 \(all the values\) to 20"):
            _tactile_scale(cells, settings.with_overrides(["tactile_axes=21"]))
        with pytest.raises(TrainError, match=r"tactile_axes=9: at most the 8 probes' \(tactile_probes=4 of 2"):
            _tactile_scale(cells, settings.with_overrides(["tactile_axes=9"]))
        with pytest.raises(TrainError, match="tactile_axes=1: axes of standardised probes only"):
            _tactile_scale(cells, settings.with_overrides(["tactile_norm=fixed"]))
    finally:
        cells.close()
