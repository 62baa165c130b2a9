"""DartBot's tactile policy on the simulated dart cell: train within the paper's budget, evaluate by its protocol.

Trains TD3 (Table II, `throwctl.learn.train`; `--set KEY=VALUE` as `throwctl train --set`, `--seed`) on darts 1
and 2 for `--throws` throws (1254, the paper's budget; `--quick` 120), then evaluates the policy, the policy with
its tactile input zeroed, the fixed base throw and the analytic planner (`throwctl.learn.evaluate`) with
`--per-dart` throws on each of the five darts (40; `--quick` 5). Reported: wall time per training throw and per
1000, per evaluation throw, and each mode's success and mean distance for the seen (1, 2) and unseen (3, 4, 5)
darts, judged against the paper's Table III.

    /work/venv/bin/python bench/dartbot.py [--quick] [--throws N] [--per-dart N] [--seed N] [--set KEY=VALUE …]
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

PAPER = {"seen": (0.8875, 0.0220), "unseen": (0.95, 0.0315)}     # success rate, mean error (m)
GOAL = {"unseen": (0.99, 0.010, 300)}                             # the goal: rate, error, training throws


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--throws", type=int, help="training throws (default 1254; --quick 120)")
    p.add_argument("--per-dart", type=int, help="evaluation throws per dart (default 40; --quick 5)")
    p.add_argument("--seed", type=int, default=1, help="the training's seed (Table II: 1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a TrainSettings value")
    a = p.parse_args()
    C.claim_stdout()
    from throwctl.learn.evaluate import evaluate
    from throwctl.learn.train import TrainSettings, train
    from throwctl.rig import load_rig
    throws = a.throws or (120 if a.quick else 1254)
    per_dart = a.per_dart or (5 if a.quick else 40)
    rig = load_rig(cell="dartbot")
    settings = TrainSettings().with_overrides([*a.set, f"seed={a.seed}"])
    with tempfile.TemporaryDirectory() as tmp:
        w0 = time.perf_counter()
        progress, _ = train(rig, (1, 2), throws, Path(tmp) / "policy", settings, report=C.log)
        train_s = time.perf_counter() - w0
        report = evaluate(rig, (1, 2, 3, 4, 5), per_dart, Path(tmp) / "eval", policy=Path(tmp) / "policy")
    modes = {m: {g: {k: r["groups"][g][k] for k in ("success_rate", "mean_error_m", "sd_m", "throws")}
                 for g in r["groups"]} | {"wall_per_throw_s": round(r["wall_per_throw_s"], 4)}
             for m, r in report["modes"].items()}
    policy = modes["policy"]
    meets = all(policy[g]["success_rate"] >= rate and policy[g]["mean_error_m"] is not None
                and policy[g]["mean_error_m"] <= err for g, (rate, err) in PAPER.items())
    rate, err, budget = GOAL["unseen"]
    goal = (policy["unseen"]["success_rate"] >= rate and policy["unseen"]["mean_error_m"] is not None
            and policy["unseen"]["mean_error_m"] <= err and progress.throws <= budget)
    C.emit(C.result("dartbot", a.quick, settings=a.set, seed=a.seed, training_throws=progress.throws,
                    training_episodes=progress.episodes,
                    training_hit_rate=round(progress.hit_rate, 3),
                    train_s_per_throw=round(train_s / progress.throws, 4),
                    train_s_per_1000_throws=round(1000 * train_s / progress.throws, 1), per_dart=per_dart,
                    modes=modes, per_dart_detail={m: r["per_dart"] for m, r in report["modes"].items()},
                    target_paper=PAPER, goal=GOAL, meets_target=meets, meets_goal=goal))
    return 0


if __name__ == "__main__":
    sys.exit(main())
