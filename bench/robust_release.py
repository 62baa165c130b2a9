"""Throws that forgive the gripper (issue 20): landing sensitivity to the release instant over −30…+70 ms, three
planners side by side on the same held-out targets.

1. `today`: the planner without a robust map (its release state with the ballistic acceleration matched as far as
   the limits allow, then the brake); scored on its real trajectory around the release.
2. `method_one`: the seed deck's Method I (constant joint speed over the window) from today's release;
   `method_one_random`: the same from 8 random configurations (the deck's start; joint 1 towards the target, the
   others uniform within ±π/2 of the planner's release pose family), the best of them.
3. `map`: the planner with a robust map built in this run (`throwctl robust-map`'s default grid, 10 cm, floor and
   boards 0.5–1.0 m up); the window fitted from the map's neighbours.
The physics optimum (the tool riding the object's own flight through the window) is 0 mm/ms.

Flight-model figures per target: the steepest average landing slope from the on-time landing (mm per ms) and the
worst landing error over the window, every 5 ms. Then executed throws on the simulated cell (MuJoCo, the gripper
opening 30 ms early, on time and 70 ms late: `SimWorld.release_offset_s`) for today and the map on a subset.

    /work/venv/bin/python bench/robust_release.py [--quick]
"""
from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_MEDIAN_MM_PER_MS = 0.3
TARGET_WORST_M = 0.02
OFFSETS_MS = (-30, 0, 70)


def held_out(n_floor: int, n_board: int) -> list[tuple[tuple, tuple]]:
    """Targets off the map's grid: floor 1.2–2.2 m out at −30…+30°, boards 1.2–2.2 m out facing the robot,
    y −0.3…0.3, 0.5–1.0 m up (fixed seed)."""
    rng = np.random.default_rng(20)
    out = []
    for _ in range(n_floor):
        r, az = rng.uniform(1.2, 2.2), math.radians(rng.uniform(-30, 30))
        out.append(((r * math.cos(az), r * math.sin(az), 0.0), (0.0, 0.0, 1.0)))
    for _ in range(n_board):
        out.append(((rng.uniform(1.2, 2.2), rng.uniform(-0.3, 0.3), rng.uniform(0.5, 1.0)), (-1.0, 0.0, 0.0)))
    return [(tuple(round(x, 3) for x in p), n) for p, n in out]


def stats(values) -> dict:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return {"n": len(v), "median": round(float(np.median(v)), 4) if v else None,
            "max": round(max(v), 4) if v else None}


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from throwctl.plan.planner import planner_for
    from throwctl.plan.release_window import method_one, score
    from throwctl.plan.robust_map import GridSpec
    from throwctl.plan.throw import PlanRefused, Target
    from throwctl.rig import Rig
    from throwctl.session import Session

    base_rig = Rig.model_validate({"camera": {"type": "none"}})
    home = np.array(base_rig.arm.home_q_rad)
    today = planner_for(base_rig)
    spec = GridSpec(distances_m=(1.2, 2.2), board_heights_m=(0.5, 1.0)) if not a.quick else \
        GridSpec(distances_m=(1.6, 1.8), board_heights_m=(0.7, 0.8))
    t0 = time.perf_counter()
    robust = today.build_robust_map(spec, home)
    build_s = time.perf_counter() - t0
    out_dir = Path(__file__).resolve().parent / "out"
    out_dir.mkdir(exist_ok=True)
    map_path = out_dir / "robust-map.json"
    robust.write(map_path)
    C.log(f"map: {len(robust.entries)} points in {build_s:.1f} s")
    rig = Rig.model_validate({"camera": {"type": "none"}, "throw": {"robust_map": str(map_path)}})
    mapped = planner_for(rig)

    targets = held_out(3, 3) if a.quick else held_out(20, 20)
    window = mapped.window
    rows = []
    for pos, normal in targets:
        t = Target(np.array(pos), np.array(normal), 0.15, sticky=normal[2] == 0.0)
        row = {"target": pos, "surface": "floor" if normal[2] else "board"}
        try:
            p = today.plan(t, home)
            s = score(today.arm, lambda tau, p=p: p.sample(p.t_release + tau)[:2], t.position, t.plane,
                      today.projectile, window)
            row["today"] = {"mm_per_ms": s.sensitivity_mm_per_ms, "worst_m": s.worst_m}
            r = p.release
            m1 = method_one(today.arm, r.q + r.qd * window.start, t.position, t.plane, today.projectile,
                            r.elevation_rad, window, today.settings.motion.velocity)
            if m1 is not None:
                s1 = score(today.arm, m1.at, t.position, t.plane, today.projectile, window)
                row["method_one"] = {"mm_per_ms": s1.sensitivity_mm_per_ms, "worst_m": s1.worst_m}
            rng = np.random.default_rng(len(rows))
            best = None
            for _ in range(8):
                q0 = np.asarray(today.settings.seed_q) + rng.uniform(-math.pi / 2, math.pi / 2, 6)
                q0[0] = math.atan2(pos[1], pos[0])
                m = method_one(today.arm, q0, t.position, t.plane, today.projectile, r.elevation_rad, window,
                               today.settings.motion.velocity)
                if m is not None:
                    sm = score(today.arm, m.at, t.position, t.plane, today.projectile, window)
                    if math.isfinite(sm.worst_m) and (best is None or sm.worst_m < best.worst_m):
                        best = sm
            if best is not None:
                row["method_one_random"] = {"mm_per_ms": best.sensitivity_mm_per_ms, "worst_m": best.worst_m}
        except PlanRefused as e:
            row["today"] = {"refused": str(e)}
        t1 = time.perf_counter()
        try:
            pm = mapped.plan(t, home)
            row["map_plan_ms"] = (time.perf_counter() - t1) * 1e3
            sm = score(mapped.arm, lambda tau, p=pm: p.sample(p.t_release + tau)[:2], t.position, t.plane,
                       mapped.projectile, window)
            row["map"] = {"mm_per_ms": sm.sensitivity_mm_per_ms, "worst_m": sm.worst_m,
                          "window": pm.robustness.window is not None, "note": pm.robustness.note}
        except PlanRefused as e:
            row["map"] = {"refused": str(e)}
        rows.append(row)
        C.log(row)

    def column(kind, key, surface=None):
        return [r[kind].get(key) for r in rows if kind in r and (surface is None or r["surface"] == surface)]

    figures = {}
    for kind in ("today", "method_one", "method_one_random", "map"):
        figures[kind] = {"mm_per_ms": stats(column(kind, "mm_per_ms")), "worst_m": stats(column(kind, "worst_m")),
                         **{f"{s}_mm_per_ms": stats(column(kind, "mm_per_ms", s)) for s in ("floor", "board")}}
    windows = sum(1 for r in rows if r.get("map", {}).get("window"))

    # executed throws: a subset, the gripper early, on time and late
    sim_targets = targets[::4] if not a.quick else targets[:2]
    executed = {"today": [], "map": []}
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        for kind, r in (("today", base_rig), ("map", rig)):
            with Session(r, out_dir=tmp, verb="bench") as s:
                for pos, normal in sim_targets:
                    t = Target(np.array(pos), np.array(normal), 0.15, sticky=normal[2] == 0.0)
                    for ms in OFFSETS_MS:
                        s.devices.truth.release_offset_s = ms / 1e3
                        try:
                            land = s.throw(t).landing_truth
                            err = None if land is None else float(np.linalg.norm(np.asarray(land) - t.position))
                        except PlanRefused:
                            err = None
                        executed[kind].append({"target": pos, "offset_ms": ms, "error_m": err})
                        s.move_to(r.arm.home_q_rad, "home")
    sim = {k: {"throws": len(v), "missed": sum(1 for x in v if x["error_m"] is None),
               "worst_m": max((x["error_m"] for x in v if x["error_m"] is not None), default=None),
               "within_2cm": sum(1 for x in v if x["error_m"] is not None and x["error_m"] <= TARGET_WORST_M)}
           for k, v in executed.items()}
    med = figures["map"]["mm_per_ms"]["median"]
    C.emit(C.result(
        "robust_release", a.quick, targets=len(targets), map_points=len(robust.entries),
        map_windows=sum(1 for e in robust.entries if e.state is not None), map_build_s=round(build_s, 1),
        map_plan_ms=stats([r.get("map_plan_ms") for r in rows]), planned_with_window=windows,
        figures=figures, ratio_median_today_over_map=(round(figures["today"]["mm_per_ms"]["median"] / med, 1)
                                                      if med else None),
        executed=sim, executed_throws=executed, rows=rows,
        target_median_mm_per_ms=TARGET_MEDIAN_MM_PER_MS, target_worst_m=TARGET_WORST_M,
        meets_target=bool(med is not None and med <= TARGET_MEDIAN_MM_PER_MS
                          and figures["map"]["worst_m"]["max"] is not None
                          and figures["map"]["worst_m"]["max"] <= TARGET_WORST_M)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
