"""The paper's evaluation protocol: `throws` throws per dart at the board, success = the dart's face stuck, the mean
and spread of the stuck darts' distances from the centre; side by side with the paper's Table III and with
baselines run in the same call on the same cells:

- `policy`: the trained policy, deterministic, episodes as in training (probe, then refine throw by throw);
- `zeroed`: the same policy with its twenty tactile inputs set to 0, its scale's centre (what touch adds: the
  paper has no such test);
- `fixed`: one action for every throw, no policy: the base throw as it is (every value at the middle of Table I's
  ranges) unless another is given;
- `analytic`: throwctl's own planner aiming the dart at the board's centre (no pivoting, no tactile); a throw it
  refuses before moving (the board out of its release candidates' reach) counts as a miss and is reported.

Every throw counts, refinement throws too. The cells are seeded apart from training's, so the grasps are new.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from throwctl.execute import ThrowResult, target_from
from throwctl.learn.env import DartCells, DartEnv, TactileScale
from throwctl.learn.policy import TactilePolicy
from throwctl.plan.dart_throw import CENTRE, DartAction
from throwctl.plan.throw import PlanRefused
from throwctl.rig import Rig

MODES = ("policy", "zeroed", "fixed", "analytic")
EVALUATION_SEED_OFFSET = 1000      # the evaluation cells' seeds: apart from training's

# Table III of the paper: dart → (successes of 40, mean cm, SD cm), and which darts it trained on
PAPER = {1: (40, 1.89, 0.96), 2: (31, 2.50, 1.38), 3: (40, 2.43, 1.89), 4: (34, 2.34, 0.99), 5: (40, 4.68, 1.32)}
PAPER_SEEN = (1, 2)


@dataclass(frozen=True)
class DartScore:
    dart: int
    throws: int
    stuck: int
    errors_m: tuple[float, ...]       # the stuck darts' distances from the centre
    refused: int = 0                  # planned and refused before anything moved (counted as throws that missed)

    @property
    def success_rate(self) -> float:
        return self.stuck / self.throws if self.throws else 0.0

    def to_dict(self) -> dict:
        e = np.array(self.errors_m)
        return {"throws": self.throws, "stuck": self.stuck, "refused": self.refused, "success_rate": self.success_rate,
                "mean_error_m": float(e.mean()) if e.size else None, "sd_m": float(e.std()) if e.size else None}


def _score(dart: int, results: list[ThrowResult | None]) -> DartScore:
    stuck = [r for r in results if r is not None and r.hit]
    return DartScore(dart, len(results), len(stuck), tuple(float(r.error_m) for r in stuck),
                     sum(r is None for r in results))


def _episodes(env: DartEnv, dart: int, throws: int, act) -> list[ThrowResult | None]:
    results: list[ThrowResult | None] = []
    while len(results) < throws:
        obs, _ = env.reset(options={"dart": dart})
        done = False
        while not done and len(results) < throws:
            obs, _, terminated, truncated, info = env.step(act(obs))
            results.append(None if info["refused"] else env.last_result)
            done = terminated or truncated
    return results


def _analytic(cells: DartCells, dart: int, throws: int) -> list[ThrowResult | None]:
    session = cells.session(dart)
    target = target_from(cells.rig)
    results: list[ThrowResult | None] = []
    for _ in range(throws):
        try:
            results.append(session.throw(target))
        except PlanRefused:
            results.append(None)
    return results


def evaluate(rig: Rig, darts: tuple[int, ...], throws: int, out: Path, *, policy: Path | None = None,
             modes: tuple[str, ...] = MODES, seed: int = 1, fixed: DartAction = CENTRE) -> dict:
    """Each mode's scores per dart, the wall time per throw, and the paper's Table III; `policy` is a training
    directory (or its policy.zip) for the modes that need it, `fixed` the fixed mode's action. In the zeroed mode
    the environment gives the policy zeros for its tactile values (the observation is otherwise the same)."""
    trained = TactilePolicy.load(Path(policy)) if any(m in ("policy", "zeroed") for m in modes) else None
    seen = trained.darts if trained else PAPER_SEEN
    report: dict = {"darts": list(darts), "throws_per_dart": throws,
                    "trained_on": list(trained.darts) if trained else None, "fixed_action": fixed.to_dict(),
                    "modes": {}, "paper": {str(d): {"success_rate": s / 40, "mean_error_m": m / 100, "sd_m": sd / 100}
                                           for d, (s, m, sd) in PAPER.items()}}
    for mode in modes:
        cells = DartCells(rig, darts, Path(out) / mode, seed + EVALUATION_SEED_OFFSET, f"evaluate-{mode}")
        env = None if mode == "analytic" else DartEnv(
            cells, tactile=mode != "zeroed", scale=trained.scale if trained else TactileScale.fixed())
        act = trained.act if mode in ("policy", "zeroed") else (lambda obs: fixed.unit())
        w0 = time.perf_counter()
        scores = {}
        try:
            for dart in darts:
                results = _analytic(cells, dart, throws) if env is None else _episodes(env, dart, throws, act)
                scores[dart] = _score(dart, results)
        finally:
            (env.close() if env is not None else cells.close())
        wall = time.perf_counter() - w0
        report["modes"][mode] = {"per_dart": {str(d): s.to_dict() for d, s in scores.items()},
                                 "groups": _groups(scores, seen),
                                 "wall_per_throw_s": wall / max(1, sum(s.throws for s in scores.values()))}
    return report


def _groups(scores: dict[int, DartScore], seen: tuple[int, ...]) -> dict:
    out = {}
    for name, members in (("seen", [d for d in scores if d in seen]), ("unseen", [d for d in scores if d not in seen])):
        if members:
            out[name] = DartScore(0, sum(scores[d].throws for d in members), sum(scores[d].stuck for d in members),
                                  tuple(e for d in members for e in scores[d].errors_m),
                                  sum(scores[d].refused for d in members)).to_dict() | {"darts": members}
    return out


def table_rows(report: dict) -> list[list[str]]:
    """Rows of dart, the paper's figures, then each mode's success and mean ± sd (cm)."""
    rows = []
    for d in report["darts"]:
        s, m, sd = PAPER[d]
        row = [str(d), "seen" if d in (report["trained_on"] or PAPER_SEEN) else "unseen",
               f"{s}/40  {m:.2f} ± {sd:.2f}"]
        for mode, res in report["modes"].items():
            x = res["per_dart"][str(d)]
            err = "—" if x["mean_error_m"] is None else f"{x['mean_error_m'] * 100:.2f} ± {x['sd_m'] * 100:.2f}"
            row.append(f"{x['stuck']}/{x['throws']}  {err}" + (f"  ({x['refused']} refused)" if x["refused"] else ""))
        rows.append(row)
    return rows
