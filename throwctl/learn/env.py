"""DartBot's task as a Gymnasium environment, on throwctl's own cell: every step is a real throw through the
session (regrasp, the base throw streamed by the loop, the release timer, the simulated or real landing), every
episode starts with the tactile probe, and everything is recorded.

The paper's definitions (seed 001, §III-B), and what it leaves open decided here:

- **Observation** R^24: the probe's ten largest marker displacements at 0° and at 90° (px), each minus its
  centre and over its spread (`TactileScale`; the paper does not say how it normalised), then the four previous
  actions as the policy gave them, in [-1, 1] (all 0 before an episode's first throw). The default scale has
  centre 0 and spread `TACTILE_SCALE_PX` (the largest displacement the cell's darts give, so the values sit in
  ~[0, 1]); a standardised one takes each value's mean and spread over probes of the training darts, so that the
  darts' few-percent differences reach the networks as differences of order 1; projected onto those probes'
  first principal axis (the way the twenty values move together from a lighter dart to a heavier), only that
  difference does: the other nineteen directions are probe noise to a policy trained on two darts, and the
  networks fit it (`tactile_axes` in throwctl.learn.train keeps one or more axes). With `tactile=False` the twenty tactile values are 0, the scale's centre: the ablation the
  paper lacks.
- **Action** Box(-1, 1)^4 mapped linearly onto Table I (throwctl.plan.dart_throw.DartAction).
- **Reward** 150·(1 − d/r) when the dart's face stuck to the board (d from the centre, r the board's radius), −10
  when it missed, bounced off, or the throw was refused before it moved.
- **Episode**: a dart drawn from the set, grasped and probed once; then up to 10 throws, each regrasped from that
  grasp by the action. From the third throw on it ends (`terminated`) when the last reward is ≥ 135 (it is
  there), ≤ 20 (refining has failed: a new grasp teaches more), or changed by ≤ 20 from the throw before (it has
  settled) — the paper's "change in reward is 20" read as a change of at most 20; the tenth throw truncates it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from throwctl.execute import ThrowResult, target_from
from throwctl.plan.dart_throw import CENTRE, DartAction
from throwctl.plan.planner import planner_for
from throwctl.plan.throw import PlanRefused
from throwctl.rig import Rig, parse_rig
from throwctl.session import Session, dart_throw_problem

TACTILE_VALUES = 20
TACTILE_SCALE_PX = 0.2         # the largest of the cell's dart displacements is ~0.11 px (bench/tactile_probe.py)
TACTILE_CLIP = 10.0            # an observation's tactile value is within ± this (a misread frame cannot blow it up)
SPREAD_FLOOR_PX = 1e-3         # a standardised value's spread at least this: a tenth of one probe's noise or less
MISS_REWARD = -10.0
CENTRE_REWARD = 150.0


@dataclass(frozen=True)
class EpisodeRule:
    max_throws: int = 10
    review_from: int = 3
    good: float = 135.0
    poor: float = 20.0
    settled: float = 20.0

    def ends(self, rewards: list[float]) -> bool:
        """Whether the episode is over after these throws' rewards (before the cap)."""
        if len(rewards) < self.review_from:
            return False
        last = rewards[-1]
        return last >= self.good or last <= self.poor or abs(last - rewards[-2]) <= self.settled


@dataclass(frozen=True)
class TactileScale:
    """How the policy sees the probe's twenty values (px): each minus its centre, over its spread; with `axes`
    (orthonormal rows in the standardised values' space), then projected onto them, so that only what varies
    along the training probes' main axes reaches the policy and the rest reads as the centre, 0."""

    centre: tuple[float, ...]
    spread: tuple[float, ...]
    axes: tuple[tuple[float, ...], ...] = ()

    @classmethod
    def fixed(cls, scale_px: float = TACTILE_SCALE_PX) -> "TactileScale":
        return cls((0.0,) * TACTILE_VALUES, (float(scale_px),) * TACTILE_VALUES)

    @classmethod
    def of_probes(cls, values, axes: int = 0) -> "TactileScale":
        """Standardised over probes' values (n × 20): each value's mean and standard deviation; `axes` > 0: then
        projected onto that many principal axes of the standardised probes."""
        v = np.asarray(values, float).reshape(-1, TACTILE_VALUES)
        centre, spread = v.mean(axis=0), np.maximum(v.std(axis=0), SPREAD_FLOOR_PX)
        main = np.linalg.svd((v - centre) / spread, full_matrices=False)[2][:axes] if axes else []
        return cls(tuple(centre.tolist()), tuple(spread.tolist()), tuple(tuple(row.tolist()) for row in main))

    @classmethod
    def from_dict(cls, d: dict) -> "TactileScale":
        return cls(tuple(map(float, d["centre"])), tuple(map(float, d["spread"])),
                   tuple(tuple(map(float, row)) for row in d.get("axes", ())))

    def to_dict(self) -> dict:
        return {"centre": list(self.centre), "spread": list(self.spread), "axes": [list(r) for r in self.axes]}

    def apply(self, tactile_px) -> np.ndarray:
        z = (np.asarray(tactile_px, float) - self.centre) / self.spread
        if not self.axes:
            return z
        a = np.asarray(self.axes)
        return (z @ a.T) @ a


def observation(tactile_px, previous, scale: TactileScale, tactile: bool = True) -> np.ndarray:
    """The policy's input: the probe's twenty values on `scale` (clipped to ± TACTILE_CLIP; all 0 when `tactile`
    is off), then the previous action in [-1, 1]^4."""
    touch = np.clip(scale.apply(tactile_px), -TACTILE_CLIP, TACTILE_CLIP) if tactile else np.zeros(TACTILE_VALUES)
    return np.concatenate([touch, np.asarray(previous, float)]).astype(np.float32)


def reward_of(result: ThrowResult | None) -> float:
    """The paper's reward of one throw (None: refused before it moved)."""
    if result is None or not result.hit or result.error_m is None:
        return MISS_REWARD
    return CENTRE_REWARD * (1.0 - result.error_m / result.target.radius)


def dart_rig(rig: Rig, dart: int, seed: int, after: int = 0) -> Rig:
    """`rig` with dart `dart` in the fingers and the simulation seeded per dart (so each dart's grasps differ).
    `after` throws already made (a resumed training): a seed of its own drawn from (seed, dart, after), so the
    resumed cells' grasps, gel noise and releases are new rather than the first run's again."""
    data = rig.model_dump()
    data["projectile"] = {**data["projectile"], "dart": dart}
    for key in ("mass_kg", "radius_m", "drag_coefficient"):      # the dart's own (rig.py fills them in)
        data["projectile"].pop(key, None)
    if data.get("sim") is not None:
        data["sim"]["seed"] = (seed * 1000 + dart if not after else
                               int(np.random.SeedSequence((seed, dart, after)).generate_state(1)[0]))
    return parse_rig(data, f"dart {dart}")


class DartCells:
    """One recording session per dart (each dart is its own cell: its model differs), opened when first asked."""

    def __init__(self, rig: Rig, darts: tuple[int, ...], out_dir: Path | str, seed: int, verb: str, *,
                 after: int = 0):
        self.rig, self.darts, self.out_dir, self.seed, self.verb = rig, tuple(darts), Path(out_dir), seed, verb
        self.after = after                 # throws made before these cells' (a resumed training's): dart_rig
        self._sessions: dict = {}

    def session(self, dart: int) -> Session:
        if dart not in self._sessions:
            self._sessions[dart] = Session(dart_rig(self.rig, dart, self.seed, self.after), out_dir=self.out_dir,
                                           verb=f"{self.verb}-dart{dart}")
        return self._sessions[dart]

    def sessions(self) -> list:
        return list(self._sessions.values())

    def reseed(self, seed: int) -> None:
        """The cells opened afresh from `seed` when next asked (their throws counted from 0 again), so that the
        same seed gives the same grasps, gel noise and releases."""
        self.close()
        self.seed = int(seed)

    def close(self) -> None:
        for s in self._sessions.values():
            s.close()
        self._sessions.clear()


class DartEnv(gym.Env):
    """The paper's task; `cells` (DartCells) are the cell, `darts` the set an episode's dart is drawn from."""

    metadata = {"render_modes": []}

    def __init__(self, cells: DartCells, *, darts: tuple[int, ...] | None = None, tactile: bool = True,
                 scale: TactileScale = TactileScale.fixed(), rule: EpisodeRule = EpisodeRule()):
        super().__init__()
        if why := dart_throw_problem(cells.rig):
            raise PlanRefused(why)
        self.cells, self.darts = cells, tuple(darts or cells.darts)
        self.tactile, self.scale, self.rule = tactile, scale, rule
        self.target = target_from(cells.rig)
        planner_for(cells.rig).dart_throw(self.target, CENTRE)    # a base throw that cannot run: refused now
        high = np.concatenate([np.full(TACTILE_VALUES, TACTILE_CLIP), np.ones(4)]).astype(np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.dart: int | None = None
        self._touch_px = np.zeros(TACTILE_VALUES)
        self._previous = np.zeros(4)
        self._rewards: list[float] = []
        self.last_result: ThrowResult | None = None

    def _observation(self) -> np.ndarray:
        return observation(self._touch_px, self._previous, self.scale, self.tactile)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.cells.reseed(seed)
        self.dart = int((options or {}).get("dart") or self.np_random.choice(self.darts))
        probe = self.cells.session(self.dart).probe()
        self._touch_px = probe.vector()
        self._previous = np.zeros(4)
        self._rewards = []
        return self._observation(), {"dart": self.dart, "tactile_px": probe.vector().tolist()}

    def step(self, action):
        unit = np.clip(np.asarray(action, float).reshape(4), -1.0, 1.0)
        chosen = DartAction.from_unit(unit)
        session = self.cells.session(self.dart)
        try:
            result = session.dart_throw(chosen, self.target)
            why = None
        except PlanRefused as e:
            result, why = None, str(e)
        self.last_result = result
        reward = reward_of(result)
        self._rewards.append(reward)
        self._previous = unit
        truncated = len(self._rewards) >= self.rule.max_throws
        terminated = not truncated and self.rule.ends(self._rewards)
        info = {"dart": self.dart, "action": chosen.to_dict(), "refused": why,
                "stuck": bool(result is not None and result.impact is not None and result.impact.held),
                "hit": bool(result is not None and result.hit),
                "error_m": None if result is None else result.error_m}
        return self._observation(), float(reward), terminated, truncated, info

    def close(self) -> None:
        self.cells.close()
