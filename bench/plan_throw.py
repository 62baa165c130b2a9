"""Planning a throw end to end: `planner_for(rig).plan(target, home_q)` over fixed reachable targets.

End to end (flight solve + release state + IK + Ruckig + envelope check): each call timed on its own with
perf_counter_ns, after warm-up, garbage collector on (collected once before timing).

Per stage: separate, instrumented runs of the same `Planner.plan` calls. For the duration of those runs only,
this process wraps the planner's pieces where `plan_throw` looks them up (module globals of
throwctl.plan.throw / throwctl.plan.envelope, and two SerialArm / JointTrajectory methods) in a timer that
keeps a call stack, so every stage gets its *exclusive* time (time in nested stages is not counted twice) and
whatever is left over is `plan_throw_body`. No library file is changed; the originals are put back after.
Stages the library no longer has are skipped and listed under `stages.missing`.

    /work/venv/bin/python bench/plan_throw.py [--quick]
"""
from __future__ import annotations

import gc
import importlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_MEDIAN_MS = 1.0

# (module, owner attribute or None, attribute, stage name): innermost stages listed like any other; the timer's
# call stack makes each exclusive.
STAGES = [
    ("throwctl.plan.planner", None, "plan_throw", "plan_throw_body"),  # root: what no other stage covers
    ("throwctl.plan.throw", None, "_check_target", "check_target"),
    ("throwctl.plan.throw", None, "_candidates", "candidates_rank"),   # jacobian + pinv + drag-free ranking
    ("throwctl.plan.throw", None, "_poses_towards", "release_poses"),  # heading-0 poses turned (or solved: ik)
    ("throwctl.plan.kinematics", "SerialArm", "ik_rows", "ik"),
    ("throwctl.plan.throw", None, "solve_velocity", "solve_velocity"),  # drag flight root-find
    ("throwctl.plan.throw", None, "_release_state", "release_state"),  # qd map, jdot_qd, pinv, accel share
    ("throwctl.plan.throw", None, "fly", "timing_probe_fly"),          # the sensitivity flights
    ("throwctl.plan.throw", None, "reach", "ruckig_reach"),            # approach + swing
    ("throwctl.plan.throw", None, "brake", "ruckig_brake"),
    ("throwctl.plan.envelope", None, "check", "envelope_check"),       # rest of the envelope check
    ("throwctl.plan.trajectory", "JointTrajectory", "sample_segments", "envelope_sample_segments"),
    ("throwctl.plan.kinematics", "SerialArm", "heights_and_radii", "envelope_heights_radii"),
]


class StageTimer:
    """Wraps callables; per plan, exclusive nanoseconds and call counts per stage."""

    def __init__(self):
        self.stack: list[list] = []          # [stage, start_ns, child_ns]
        self.ns: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        self.patched: list[tuple[object, str, object]] = []
        self.missing: list[str] = []

    def wrap(self, stage: str, fn):
        clock, stack, ns, calls = time.perf_counter_ns, self.stack, self.ns, self.calls

        def timed(*args, **kwargs):
            frame = [stage, clock(), 0]
            stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - frame[1]
                stack.pop()
                ns[stage] = ns.get(stage, 0) + dt - frame[2]
                calls[stage] = calls.get(stage, 0) + 1
                if stack:
                    stack[-1][2] += dt
        return timed

    def install(self):
        for mod_name, owner, attr, stage in STAGES:
            try:
                obj = importlib.import_module(mod_name)
                if owner is not None:
                    obj = getattr(obj, owner)
                orig = obj.__dict__[attr] if owner is not None else getattr(obj, attr)
            except (ImportError, AttributeError, KeyError):
                self.missing.append(f"{mod_name}:{owner + '.' if owner else ''}{attr}")
                continue
            setattr(obj, attr, self.wrap(stage, orig))
            self.patched.append((obj, attr, orig))

    def uninstall(self):
        for obj, attr, orig in reversed(self.patched):
            setattr(obj, attr, orig)
        self.patched.clear()

    def take(self) -> tuple[dict, dict]:
        ns, calls = dict(self.ns), dict(self.calls)
        self.ns.clear()
        self.calls.clear()
        return ns, calls


def instrumented_round(timer: StageTimer, planner, targets, home, out: dict) -> None:
    """One pass over `targets` with the stage timers installed; per-plan records appended to `out`."""
    clock = time.perf_counter_ns
    timer.install()
    try:
        timer.take()
        for tg in targets:
            t0 = clock()
            planner.plan(tg, home)
            out["totals"].append(clock() - t0)
            ns, calls = timer.take()
            out["ns"].append(ns)
            out["calls"].append(calls)
    finally:
        timer.uninstall()


def summarise_stages(rec: dict, missing: list) -> dict:
    per_plan_ns, per_plan_calls, totals = rec["ns"], rec["calls"], rec["totals"]
    names = [s for *_, s in STAGES if any(s in p for p in per_plan_ns)]
    # Planner.plan's own work outside plan_throw (np.asarray of q) is folded into the body.
    for p, tot in zip(per_plan_ns, totals):
        p["plan_throw_body"] = p.get("plan_throw_body", 0) + tot - sum(p.values())
    if "plan_throw_body" not in names:
        names.append("plan_throw_body")
    mat = np.array([[p.get(s, 0) for s in names] for p in per_plan_ns], float) * 1e-6   # ms
    mean = mat.mean(axis=0)
    med = np.median(mat, axis=0)
    total_mean = float(np.mean(totals)) * 1e-6
    order = np.argsort(-mean)
    calls = {s: round(float(np.mean([c.get(s, 0) for c in per_plan_calls])), 2) for s in names}
    groups = {
        "ik_and_candidates": ("candidates_rank", "release_poses", "ik"),
        "flight_solve_velocity": ("solve_velocity",),
        "release_state_and_timing_probe": ("release_state", "timing_probe_fly"),
        "ruckig": ("ruckig_reach", "ruckig_brake"),
        "envelope_check": ("envelope_check", "envelope_sample_segments", "envelope_heights_radii"),
        "plan_body_and_checks": ("plan_throw_body", "check_target"),
    }
    idx = {s: i for i, s in enumerate(names)}
    return {
        "mean_ms": {names[i]: round(float(mean[i]), 4) for i in order},
        "median_ms": {names[i]: round(float(med[i]), 4) for i in order},
        "share_of_mean": {names[i]: round(float(mean[i]) / total_mean, 3) for i in order},
        "calls_per_plan": calls,
        "groups_mean_ms": {g: round(sum(float(mean[idx[s]]) for s in ss if s in idx), 4)
                           for g, ss in groups.items()},
        "groups_share": {g: round(sum(float(mean[idx[s]]) for s in ss if s in idx) / total_mean, 3)
                         for g, ss in groups.items()},
        "instrumented_plan_median_ms": round(float(np.median(totals)) * 1e-6, 4),
        "instrumented_plan_mean_ms": round(total_mean, 4),
        "plans": len(totals),
        "missing": missing,
        "note": "exclusive time per stage (nested stages subtracted); stage means add up to the instrumented "
                "mean, shares are of it. Instrumented rounds alternate with the clean timing rounds (same "
                "load). Wrapper overhead is roughly 0.5 us per wrapped call.",
    }


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from throwctl.plan.throw import PlanRefused
    from throwctl.rig import Rig
    from throwctl.execute import target_from
    from throwctl.plan.planner import planner_for

    rig = Rig()
    planner = planner_for(rig)
    home = np.array(rig.arm.home_q_rad)
    ok, refused = [], []
    for p, n, _ in C.plan_targets():
        tg = target_from(rig, p, n)
        try:
            planner.plan(tg, home)
            ok.append(tg)
        except PlanRefused as e:
            refused.append({"target": p, "normal": n, "reason": str(e)})
    if refused:
        C.log("refused targets:", refused)

    rounds = 3 if a.quick else 60                    # x 34 targets: 102 / 2040 timed plans
    stage_every = 1 if a.quick else 3                # an instrumented round after every 3rd clean round
    warm = 1 if a.quick else 5
    timer = StageTimer()
    rec = {"ns": [], "calls": [], "totals": []}
    stage_error = None
    for _ in range(warm):
        for tg in ok:
            planner.plan(tg, home)
    try:                                             # warm the wrappers once
        instrumented_round(timer, planner, ok, home, {"ns": [], "calls": [], "totals": []})
    except Exception as e:                           # keep the end-to-end figure whatever happens here
        stage_error = f"{type(e).__name__}: {e}"
    gc.collect()
    C.log(f"plan_throw: timing {rounds * len(ok)} plans over {len(ok)} targets")
    clock = time.perf_counter_ns
    times = []
    for r in range(rounds):
        for tg in ok:
            t0 = clock()
            planner.plan(tg, home)
            times.append(clock() - t0)
        if stage_error is None and r % stage_every == stage_every - 1:
            try:
                instrumented_round(timer, planner, ok, home, rec)
            except Exception as e:
                stage_error = f"{type(e).__name__}: {e}"
    e2e = C.pct(times, 1e-6)
    stages = None
    if stage_error is None:
        try:
            stages = summarise_stages(rec, sorted(set(timer.missing)))
        except Exception as e:
            stage_error = f"{type(e).__name__}: {e}"
    if stage_error:
        C.log("stage breakdown failed:", stage_error)

    C.emit(C.result(
        "plan_throw", a.quick,
        plans=len(times), targets=len(ok), refused=refused, warmup_rounds=warm,
        median_ms=e2e["p50"], p90_ms=e2e["p90"], p99_ms=e2e["p99"], max_ms=e2e["max"], mean_ms=e2e["mean"],
        target_median_ms=TARGET_MEDIAN_MS, meets_target=e2e["p50"] <= TARGET_MEDIAN_MS,
        stages=stages, stage_error=stage_error, gc="enabled (collected once before timing)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
