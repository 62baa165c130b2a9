"""How the built-in DartBot base throw ([dart_throw] waypoints_rad of `--cell dartbot`) was found: a cross-entropy
search on the simulated dart cell.

A candidate is an overhand swing in the plane of joint 1 at 0.078 rad, wrist 2 at 90°: a start pose A and an end
pose B of (shoulder, elbow, wrist 1), a bend M (the seven waypoints lie on the quadratic Bézier from A through
(A + B)/2 + M to B), and a release time t within Table I's window. Each is thrown with darts 1 and 2 (the
paper's training darts) at t and 20 ms either side, each dart at its cell's first grasp, through the product's
own path (`Planner.dart_throw`, the executor, the loosened grip); a throw scores 3 if the board held it, less
3 × its distance (m) from the board's centre and its face angle / 60°; a candidate the envelope refuses scores
-100. Each generation draws 20 candidates from a Gaussian, keeps the best 5 and refits the Gaussian to them.

The built-in waypoints are the mean after generation 9 of:

    python tools/search_base_throw.py --seed 5 --generations 10 \\
        --start=-0.805,1.148,-1.222,-0.172,0.028,-0.187,-2.381,-0.727,-0.807,0.79

(the start itself the mean of an earlier run of the same search; about 1200 simulated throws per run of 10
generations). It prints one JSON line per generation and the seven waypoints of the last mean.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from drivers.registry import open_devices  # noqa: E402
from throwctl.execute import Executor, target_from  # noqa: E402
from throwctl.plan.dart_throw import CENTRE  # noqa: E402
from throwctl.plan.planner import planner_for  # noqa: E402
from throwctl.plan.throw import PlanRefused  # noqa: E402
from throwctl.rig import load_rig, parse_rig  # noqa: E402

PSI = 0.078
SPREAD = np.array([0.15, 0.2, 0.4, 0.15, 0.15, 0.3, 0.15, 0.2, 0.3, 0.03])
LOW = np.array([-1.6, -1.5, -3.0, -0.6, -0.6, -1.0, -3.1, -2.5, -3.0, 0.76])
HIGH = np.array([-0.2, 2.0, 2.0, 0.6, 0.6, 1.0, -1.2, 0.8, 2.0, 0.84])


def waypoints(x: np.ndarray) -> np.ndarray:
    a, bend, b = x[0:3], x[3:6], x[6:9]
    points = [(1 - u) ** 2 * a + 2 * u * (1 - u) * ((a + b) / 2 + bend) + u * u * b for u in np.linspace(0, 1, 7)]
    return np.array([[PSI, *p, math.pi / 2, 0.0] for p in points])


class Cell:
    """One dart's simulated cell, a wide board (every dart that reaches its plane is scored) at the centre's
    height."""

    def __init__(self, dart: int, seed: int):
        data = load_rig(cell="dartbot").model_dump()
        data["projectile"] = {"shape": "dart", "dart": dart}
        data["target"]["radius_m"] = 1.0
        data["sim"]["seed"] = seed * 10 + dart
        self.rig = parse_rig(data)
        self.devices = open_devices(self.rig.device_set())
        self.executor, self.planner = Executor(self.devices, self.rig), planner_for(self.rig)
        self.target, self.index = target_from(self.rig), 0

    def throw(self, w: np.ndarray, t: float):
        self.planner.base_throw = dataclasses.replace(self.planner.base_throw, waypoints=w)
        plan = self.planner.dart_throw(self.target, dataclasses.replace(CENTRE, release_s=t))
        self.executor.regrasp(0.0, 0.0, self.index)               # the dart back at the cell's first grasp
        move = self.planner.move(self.devices.arm.state().q, plan.sample(0.0)[0])
        if move is not None:
            self.executor.move(move, self.index)
        result = self.executor.throw(self.index, self.target, plan)
        self.index += 1
        return result


def score(cells: list[Cell], x: np.ndarray, centre_z: float) -> float:
    total = 0.0
    for cell in cells:
        for dt in (-0.02, 0.0, 0.02):
            try:
                r = cell.throw(waypoints(x), float(x[9]) + dt)
            except PlanRefused:
                return -100.0
            im = r.impact
            if r.landing is None or im is None or im.surface != "target":
                total += -3 * 2.0 - 3.0
                continue
            off = math.hypot(r.landing[2] - centre_z, r.landing[1])
            total += 3.0 * im.held - 3 * off - im.face_angle_deg / 60.0
    return total


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--generations", type=int, default=10)
    p.add_argument("--start", required=True, help="the first mean: A (3), bend (3), B (3), t")
    a = p.parse_args()
    rng = np.random.default_rng(a.seed)
    mean, spread = np.array([float(v) for v in a.start.split(",")]), SPREAD.copy()
    cells = [Cell(d, a.seed) for d in (1, 2)]
    centre_z = float(cells[0].rig.target.position_m[2])
    try:
        for gen in range(a.generations):
            xs = np.clip(mean + spread * rng.standard_normal((20, 10)), LOW, HIGH)
            if gen == 0:
                xs[0] = mean
            scores = np.array([score(cells, x, centre_z) for x in xs])
            elite = xs[np.argsort(scores)[::-1][:5]]
            mean, spread = elite.mean(axis=0), np.maximum(elite.std(axis=0), 0.01)
            print(json.dumps({"generation": gen, "best": round(float(scores.max()), 3),
                              "mean": np.round(mean, 3).tolist()}), flush=True)
    finally:
        for c in cells:
            c.devices.close()
    print(json.dumps({"waypoints_rad": np.round(waypoints(mean), 4).tolist(), "release_s": round(mean[9], 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
