"""One batch of simulated throws three ways: a plain loop in one process, Ray with 1 worker, Ray with 2 workers.

The batch: the 34 plan targets of the built-in cell × ball and box × 3 seeds = 204 throws (`--quick`: 12 targets
× ball × 1 seed), each a whole executed throw (plan, the 500 Hz loop in lock-step, hold until landing) with
recording off and no camera, as `throwctl sweep` runs them (throwctl.scale). Ray is started once, locally, with
2 CPUs, before the timed runs (its start-up is reported apart, `ray_init_s`); each Ray run builds its actors
(and their simulated cells) inside its timing, as a sweep does.

Reported per way: wall seconds and throws per second; `ray_overhead_ms_per_throw` = (Ray 1 worker − one
process) / throws; `speedup_2_workers` = the 2-worker rate over the one-process rate (target ≥ 1.7); and whether
all three gave the same outcomes (to 1e-9).

    /work/venv/bin/python bench/sweep.py [--quick]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

TARGET_SPEEDUP = 1.7


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    import ray

    from calibration.in_force import in_force
    from throwctl.rig import Rig
    from throwctl.scale.batch import expand, run_local
    from throwctl.scale.on_ray import run_on_ray

    rig = Rig.model_validate({"camera": {"type": "none"}})
    targets = [(p, n) for p, n, _ in C.plan_targets()]
    specs = (expand(targets[:12], ["ball"], [0]) if a.quick else expand(targets, ["ball", "box"], [0, 1, 2]))
    data, cal = rig.model_dump(), in_force(rig).values

    def timed(run):
        t0 = time.perf_counter()
        out = run()
        return out, time.perf_counter() - t0

    C.log(f"sweep: {len(specs)} throws in one process")
    local, local_s = timed(lambda: run_local(specs, data, cal))
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    ray_init_s = time.perf_counter() - t0
    try:
        C.log("sweep: Ray, 1 worker")
        one, one_s = timed(lambda: run_on_ray(specs, data, cal, workers=1))
        C.log("sweep: Ray, 2 workers")
        two, two_s = timed(lambda: run_on_ray(specs, data, cal, workers=2))
    finally:
        ray.shutdown()
    n = len(specs)
    same = all(x.same_result(y) and x.same_result(z) for x, y, z in zip(local, one, two))
    speedup = local_s / two_s
    statuses = {s: sum(o.status == s for o in local) for s in ("ok", "refused", "failed")}
    C.emit(C.result(
        "sweep", a.quick, throws=n, outcomes=statuses,
        one_process={"wall_s": round(local_s, 3), "throws_per_s": round(n / local_s, 2)},
        ray_1_worker={"wall_s": round(one_s, 3), "throws_per_s": round(n / one_s, 2)},
        ray_2_workers={"wall_s": round(two_s, 3), "throws_per_s": round(n / two_s, 2)},
        ray_init_s=round(ray_init_s, 2), ray_overhead_ms_per_throw=round((one_s - local_s) / n * 1e3, 2),
        speedup_2_workers=round(speedup, 3), target_speedup=TARGET_SPEEDUP,
        meets_target=speedup >= TARGET_SPEEDUP, same_outcomes=same))
    return 0


if __name__ == "__main__":
    sys.exit(main())
