"""`throwctl calibrate residual`: learn what the flight model misses from throws that were seen to land, keep a
record the planner aims with (throwctl.plan.residual).

The observations are read from recorded sessions: per throw, where the plan aimed its physics (`/throw/plan`'s
`aim`, the target when there was none) and where the throw was seen to land (`/throw/result`'s `landing`: the
camera's, or on a cell without one the simulation's touch-down, said in the record). `run_live` throws at targets
spread over the floor the arm reaches, closes the session and then reads it with the same code, so `--from` on
that file gives the same record by construction.
"""
from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np

from calibration import records
from calibration.identity import device_identity
from throwctl.plan.residual import MIN_THROWS, Observation, ResidualError, fit
from throwctl.plan.throw import PlanRefused, Target
from throwctl.record.reader import open_session
from throwctl.rig import Rig
from throwctl.session import Session

__all__ = ["ResidualError", "calibrate_from_sessions", "observations_from_session", "residual_targets", "run_live"]

METHOD = ("per throw, the miss = seen landing − the point the plan aimed its physics at (in the target's plane), in "
          "the throw's heading frame; a Gaussian process per component over (distance from the base axis, height, "
          "floor or board), RBF kernel + noise, its length scale, signal and noise by the marginal likelihood")
DISTANCES_M = (1.2, 2.0)        # the floor the calibration throws cover (every target within the map's reach)
AZIMUTH_DEG = 30.0


def observations_from_session(path: str | Path) -> list[tuple[Observation, str]]:
    """Every throw of a recorded session with a landing, as the residual sees it, with where its landing came
    from (the camera's name, or "sim_truth")."""
    log = open_session(path)
    plans = {m["throw"]: m["plan"] for m in log.messages("/throw/plan")}
    out = []
    for m in log.messages("/throw/result"):
        r, plan = m["result"], plans.get(m["throw"])
        if plan is None or r.get("landing") is None or "target" not in plan:
            continue
        aimed = (plan.get("aim") or {}).get("position")
        aim = np.array(aimed if aimed is not None else plan["target"]["position"], float)
        out.append((Observation(aim=aim, normal=np.array(plan["target"]["normal"], float),
                                landing=np.array(r["landing"], float)), r.get("landing_source", "unknown")))
    return out


def residual_targets(rig: Rig, n: int) -> list[Target]:
    """`n` floor targets spread over 1.2–2.0 m and ±30° round the base (a low-discrepancy sequence: every prefix
    covers the range)."""
    base = np.array(rig.arm.base_position_m)
    out = []
    for i in range(n):
        u, v = (i * 0.6180339887 + 0.5) % 1.0, (i + 0.5) / n
        d = DISTANCES_M[0] + v * (DISTANCES_M[1] - DISTANCES_M[0])
        az = math.radians(AZIMUTH_DEG * (2 * u - 1))
        p = base + np.array([d * math.cos(az), d * math.sin(az), 0.0])
        p[2] = rig.workspace.floor_z_m
        out.append(Target(p, np.array([0.0, 0.0, 1.0]), rig.target.radius_m, sticky=False))
    return out


def calibrate_from_sessions(paths, rig: Rig, records_dir: Path | str | None = None, *,
                            first: int | None = None) -> dict:
    """Fit the residual of the throws in `paths` (the `first` of them, in order: how many observations a
    residual needs is measured this way) and write it as a record for `rig`; the report."""
    seen = [pair for p in paths for pair in observations_from_session(p)][:first]
    observations, sources = [o for o, _ in seen], Counter(source for _, source in seen)
    model = fit(observations, rig.arm.base_position_m)
    misses = [float(np.linalg.norm(o.landing - o.aim)) for o in observations]
    record = records.make("residual", rig=rig.name, gripper=rig.gripper, values={"model": model.to_dict()},
                          uncertainty={"noise_m": model.noise_m, "signal_m": model.signal_m},
                          method={"procedure": METHOD, "sessions": [str(p) for p in paths],
                                  "throws": len(observations), "landing_sources": dict(sources)},
                          devices=device_identity(rig, "residual"))
    written = records.write(record, records_dir if records_dir is not None else rig.calibration.records_dir)
    return {"record": str(written.path), "sha256": written.sha256, "throws": len(observations),
            "landing_sources": dict(sources), "mean_miss_m": float(np.mean(misses)), "max_miss_m": max(misses),
            "length_m": model.length_m, "signal_m": model.signal_m, "noise_m": model.noise_m}


def run_live(rig: Rig, throws: int, out_dir: Path | str = "logs", records_dir: Path | str | None = None,
             progress: Callable[[int, int], None] | None = None) -> dict:
    """`throws` throws at residual_targets in a session of their own, then calibrate_from_sessions on it."""
    if throws < MIN_THROWS:
        raise ResidualError(f"--throws {throws}: a residual needs at least {MIN_THROWS}")
    with Session(rig, out_dir=out_dir, verb="calibrate-residual") as s:
        s.log(f"residual calibration: {throws} throws over the floor {DISTANCES_M[0]}–{DISTANCES_M[1]} m out")
        for i, target in enumerate(residual_targets(rig, throws)):
            try:
                s.throw(target)
            except PlanRefused as e:
                s.log(f"calibration throw {i}: refused: {e}", "warning")
            s.move_to(rig.arm.home_q_rad, "home")
            if progress:
                progress(i + 1, throws)
        path = s.path
    return calibrate_from_sessions([path], rig, records_dir) | {"session": str(path)}

