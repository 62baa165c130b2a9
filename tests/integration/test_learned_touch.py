"""What the tactile input buys, on a policy trained by the recipe in the goal's 300 throws (tests/data: training
one takes ~3 minutes, more than the suite should spend on one figure). Real MuJoCo, the real probe and the real
SB3 policy on the evaluation cells (seeded apart from training's)."""
from pathlib import Path

import numpy as np

from throwctl.learn.env import DartCells
from throwctl.learn.evaluate import EVALUATION_SEED_OFFSET, evaluate
from throwctl.learn.policy import TactilePolicy
from throwctl.rig import load_rig

POLICY = Path(__file__).resolve().parents[1] / "data" / "dartbot-policy"


def test_the_policy_releases_a_heavier_dart_later_by_touch_alone(tmp_path):
    policy = TactilePolicy.load(POLICY)
    cells = DartCells(load_rig(cell="dartbot"), (1, 5), tmp_path, 1 + EVALUATION_SEED_OFFSET, "touch")
    try:
        probes = {d: [cells.session(d).probe().vector() for _ in range(3)] for d in (1, 5)}
    finally:
        cells.close()
    t = {d: [policy.decide(p).release_s for p in ps] for d, ps in probes.items()}
    # dart 1 (3.81 g) wants its release ~8 ms before the window's centre, dart 5 (4.53 g) ~6 ms after
    assert min(t[5]) - max(t[1]) > 0.002, t
    zeroed = policy.decide(np.array(policy.scale.centre)).release_s      # the touch at its mean: the ablation
    assert max(t[1]) < zeroed < min(t[5]), (t, zeroed)


def test_on_an_unseen_dart_the_zeroed_ablation_lands_measurably_further_out(tmp_path):
    report = evaluate(load_rig(cell="dartbot"), (5,), 20, tmp_path, policy=POLICY, modes=("policy", "zeroed"))
    policy, zeroed = (report["modes"][m]["per_dart"]["5"] for m in ("policy", "zeroed"))
    assert policy["stuck"] >= 19 and zeroed["stuck"] >= 19
    # measured: 0.73 against 1.29 cm (40 throws: 0.68 against 1.24); the spread of a mean of 20 is ~0.06 cm
    assert zeroed["mean_error_m"] - policy["mean_error_m"] > 0.002, (policy, zeroed)
    assert policy["mean_error_m"] < 0.008
