"""How the built-in DartBot base throw ([dart_throw] waypoints_rad of `--cell dartbot`) was found: a cross-entropy
search on the simulated dart cell for a throw whose landing is insensitive to the release instant.

A candidate is an overhand swing in the plane of joint 1 at 0.078 rad, wrist 2 at 90°: a start pose A and an end
pose B of (shoulder, elbow, wrist 1), a bend M (the seven waypoints lie on the quadratic Bézier from A through
(A + B)/2 + M to B), and a release time t within Table I's window. Each is thrown with darts 1 and 2 (the
paper's training darts; never the unseen ones), each dart at its cell's first grasp, the gripper's jitter off,
through the product's own path (`Planner.dart_throw`, the executor, the loosened grip):
- at t, t ± 2 ms and t ± 4 ms (one and two of the cell's 2 ms release jitter): a throw scores 3 if the board
  held it, less its distance from the board's centre in cm. This is what asks for a landing that moves little
  with the release instant;
- at t ± 20 ms: `--stick-weight` if the board held it, less its face angle / 60°, so that a dart that swings
  round sooner or later than the training darts still sticks.
A candidate the envelope refuses scores -1000. Each generation draws 20 candidates from a Gaussian (the mean, and
the spreads below times `--spread`), keeps the best 5 and refits the Gaussian to them.

The built-in waypoints are the last mean of the third of three runs, each ~1400 simulated throws, each started
from the one before's last mean:

    python tools/search_base_throw.py --seed 2 --generations 12 --spread 0.5 --stick-weight 3 \\
        --start=-0.705,1.086,-1.16,-0.234,0.036,-0.34,-2.354,-0.77,-0.741,0.788
    python tools/search_base_throw.py --seed 4 --generations 10 --spread 0.3 --stick-weight 10 \\
        --start=-0.7352,0.9782,-1.057,-0.3094,0.0989,-0.218,-2.3593,-0.8184,-0.8811,0.7918
    python tools/search_base_throw.py --seed 5 --generations 10 --spread 0.3 --stick-weight 30 \\
        --start=-0.7287,0.9233,-0.9284,-0.2979,0.0957,-0.2092,-2.3997,-0.7984,-0.9302,0.7865

The first start is the cell's earlier base throw, found by the same search scoring only t and t ± 20 ms (and that
landing 6 cm lower per 10 ms later). The release times above are for the cell's `settle_s` of 0.458 s; the runs
were made with the cell waiting 0.45, 0.45 and 0.47 s, at times 8 ms earlier, 8 ms earlier and 12 ms later than
these: a change of `settle_s` moves a landing's curve over t by just that much (measured: within 0.03 cm over 8
release times and 5 darts). The third run's last mean puts its t at 0.800 s, the window's centre. The script prints
one JSON line per generation and the seven waypoints of the last mean.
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
        data["sim"]["release_jitter_s"] = 0.0          # the spread the near throws stand for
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


NEAR_S = (-0.004, -0.002, 0.0, 0.002, 0.004)   # the release instants the landing is scored at
FAR_S = (-0.02, 0.02)                           # ... and the ones the dart must still stick at


def score(cells: list[Cell], x: np.ndarray, centre_z: float, stick_weight: float) -> float:
    total = 0.0
    for cell in cells:
        for dt in NEAR_S + FAR_S:
            try:
                r = cell.throw(waypoints(x), float(x[9]) + dt)
            except PlanRefused:
                return -1000.0
            im = r.impact
            if r.landing is None or im is None or im.surface != "target":
                total -= 10.0
            elif dt in NEAR_S:
                total += 3.0 * im.held - 100 * math.hypot(r.landing[2] - centre_z, r.landing[1])
            else:
                total += stick_weight * im.held - im.face_angle_deg / 60.0
    return total


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--generations", type=int, default=10)
    p.add_argument("--spread", type=float, default=1.0, help="the first generation's spreads, times this")
    p.add_argument("--stick-weight", type=float, default=10.0, help="the score of a dart held at t ± 20 ms")
    p.add_argument("--start", required=True, help="the first mean: A (3), bend (3), B (3), t")
    a = p.parse_args()
    rng = np.random.default_rng(a.seed)
    mean, spread = np.array([float(v) for v in a.start.split(",")]), SPREAD * a.spread
    cells = [Cell(d, a.seed) for d in (1, 2)]
    centre_z = float(cells[0].rig.target.position_m[2])
    try:
        for gen in range(a.generations):
            xs = np.clip(mean + spread * rng.standard_normal((20, 10)), LOW, HIGH)
            if gen == 0:
                xs[0] = mean
            scores = np.array([score(cells, x, centre_z, a.stick_weight) for x in xs])
            elite = xs[np.argsort(scores)[::-1][:5]]
            mean, spread = elite.mean(axis=0), np.maximum(elite.std(axis=0), 0.005)
            print(json.dumps({"generation": gen, "best": round(float(scores.max()), 3),
                              "mean": np.round(mean, 3).tolist()}), flush=True)
    finally:
        for c in cells:
            c.devices.close()
    print(json.dumps({"waypoints_rad": np.round(waypoints(mean), 4).tolist(), "release_s": round(mean[9], 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
