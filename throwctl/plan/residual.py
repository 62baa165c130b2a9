"""Residual physics: what the flight model gets wrong, learned from where throws were seen to land. Pure (the
planner corrects its aim with it; `throwctl calibrate residual` fits it from observed throws into a record).

A flight model is never exact: a light object's drag is not what the rig says, a gripper's opening pushes it,
the arm tracks a little off. TossingBot corrects the release on top of physics with what it learns from
landings; here the correction is of the aim. Each observed throw gives the miss m = landing − aim (the point
the planner aimed its physics at, in the target's plane); a Gaussian process learns m as a function of where
the aim lies, and the planner then aims at a such that a + m(a) is the target. A Gaussian process because it
knows its own uncertainty: with no throw near a target its mean returns to 0 (physics alone) and its σ says
so, and a few throws fix a bias without a network's data appetite. Scatter (the release jitter) is not
removed: it is the process's noise.

The miss is expressed in the throw's heading frame (along the horizontal direction from the base to the aim,
across it, and up), so a floor target at another heading shares what the throws at neighbouring distances
taught; the inputs are the aim's distance from the base axis, its height and whether it faces up (floor) or
sideways (a board). One GP per component, an RBF kernel on the scaled inputs plus noise, its length scale,
signal and noise chosen by the marginal likelihood over a small grid (n ≤ a few hundred: milliseconds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LENGTH_SCALES_M = (0.2, 0.4, 0.8, 1.6)     # over distance and height (m)
SIGNAL_M = (0.01, 0.03, 0.1, 0.3)          # prior std of the miss (m)
NOISE_M = (0.002, 0.005, 0.01, 0.02)       # per-throw scatter (m)
SURFACE_SCALE = 0.5                        # floor (1) and board (0) inputs this far apart: related, not the same
MIN_THROWS = 3


class ResidualError(ValueError):
    """Observations a residual cannot be learned from; the message says why."""


def heading_frame(aim, base) -> np.ndarray:
    """Rows: along (horizontal, base → aim), across (horizontal, to its left), up."""
    d = np.asarray(aim, float)[:2] - np.asarray(base, float)[:2]
    n = math.hypot(*d)
    along = np.array([d[0] / n, d[1] / n, 0.0]) if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    return np.array([along, [-along[1], along[0], 0.0], [0.0, 0.0, 1.0]])


def features(aim, normal, base) -> np.ndarray:
    """(distance from the base axis, height, 1 for a target facing up else 0)."""
    aim, base = np.asarray(aim, float), np.asarray(base, float)
    return np.array([math.hypot(*(aim[:2] - base[:2])), aim[2], 1.0 if float(np.asarray(normal)[2]) > 0.9 else 0.0])


@dataclass(frozen=True)
class Observation:
    aim: np.ndarray          # where the planner aimed its physics (on the target's plane)
    normal: np.ndarray       # the target plane's normal
    landing: np.ndarray      # where the object was seen to land


def _kernel(a: np.ndarray, b: np.ndarray, length: float, signal: float) -> np.ndarray:
    scale = np.array([length, length, SURFACE_SCALE])
    d = (a[:, None, :] - b[None, :, :]) / scale
    return signal ** 2 * np.exp(-0.5 * np.sum(d * d, axis=2))


@dataclass(frozen=True)
class Residual:
    """A fitted residual: the training inputs and targets and the kernel chosen; `predict` gives the miss
    and its σ at any aim."""

    x: np.ndarray            # (n, 3) features
    y: np.ndarray            # (n, 3) misses in the heading frame
    length_m: float
    signal_m: float
    noise_m: float
    base: np.ndarray
    source: str = ""         # the record it was read from

    def __post_init__(self):
        k = _kernel(self.x, self.x, self.length_m, self.signal_m) + self.noise_m ** 2 * np.eye(len(self.x))
        object.__setattr__(self, "_chol", np.linalg.cholesky(k))
        object.__setattr__(self, "_alpha", np.linalg.solve(self._chol.T, np.linalg.solve(self._chol, self.y)))

    def predict(self, aim, normal) -> tuple[np.ndarray, float]:
        """The expected miss (world, m) when aiming at `aim`, and its σ (m, per component): the mean tends to 0
        and σ to the prior's `signal_m` away from every observed throw."""
        x = features(aim, normal, self.base)[None, :]
        ks = _kernel(x, self.x, self.length_m, self.signal_m)
        mean = (ks @ self._alpha)[0]
        v = np.linalg.solve(self._chol, ks.T)
        var = max(self.signal_m ** 2 - float(np.sum(v * v)), 0.0)
        return heading_frame(aim, self.base).T @ mean, math.sqrt(var)

    def aim_for(self, target, normal, iterations: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
        """The aim a with a + miss(a) = `target` (fixed point, in the target's plane), the miss expected there
        and its σ."""
        target, n = np.asarray(target, float), np.asarray(normal, float)
        aim = target.copy()
        for _ in range(iterations):
            miss, sigma = self.predict(aim, n)
            miss = miss - n * float(miss @ n)          # in the plane: the aim stays on it
            aim = target - miss
        return aim, miss, sigma

    def to_dict(self) -> dict:
        return {"x": self.x.tolist(), "y": self.y.tolist(), "length_m": self.length_m, "signal_m": self.signal_m,
                "noise_m": self.noise_m, "base": self.base.tolist()}

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> "Residual":
        return cls(np.array(d["x"], float).reshape(-1, 3), np.array(d["y"], float).reshape(-1, 3),
                   float(d["length_m"]), float(d["signal_m"]), float(d["noise_m"]), np.array(d["base"], float),
                   source)


def _log_likelihood(x: np.ndarray, y: np.ndarray, length: float, signal: float, noise: float) -> float:
    k = _kernel(x, x, length, signal) + noise ** 2 * np.eye(len(x))
    try:
        chol = np.linalg.cholesky(k)
    except np.linalg.LinAlgError:
        return -math.inf
    alpha = np.linalg.solve(chol.T, np.linalg.solve(chol, y))
    return float(-0.5 * np.sum(y * alpha) - y.shape[1] * np.sum(np.log(np.diag(chol))))


def fit(observations: list[Observation], base) -> Residual:
    """The residual of `observations` (at least MIN_THROWS), its kernel by the marginal likelihood."""
    if len(observations) < MIN_THROWS:
        raise ResidualError(f"{len(observations)} throws with a landing: a residual needs at least {MIN_THROWS}")
    base = np.asarray(base, float)
    x = np.array([features(o.aim, o.normal, base) for o in observations])
    y = np.array([heading_frame(o.aim, base) @ (np.asarray(o.landing, float) - o.aim) for o in observations])
    best = max(((length, signal, noise) for length in LENGTH_SCALES_M for signal in SIGNAL_M for noise in NOISE_M),
               key=lambda h: _log_likelihood(x, y, *h))
    return Residual(x, y, *best, base)
