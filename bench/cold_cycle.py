"""The same per-cycle work run hot and run once per control period: what this machine's caches cost a 500 Hz loop.

The work is a cycle-sized pure computation: `JointTrajectory.sample(t)` of a planned throw and
`JointLimits.check(q, qd)` on the result (no I/O, no recording), which is what each cycle of the loop computed
until the loop took to sampling and checking a whole run before its first cycle (the driver still checks each
setpoint). It runs in three ways, interleaved in blocks of
250 cycles so that a slow phase of the host hits all three alike:

* `back_to_back`: cycle after cycle with no pause (what a micro-benchmark measures);
* `period_sleep`: once every 2 ms, sleeping in between (`sleep_until_wall`, as the paced loop waits);
* `period_spin`: once every 2 ms, busy-waiting in between, so the core never idles.

The same code at the same point of the same trajectory: a ratio above 1 is what the time between cycles costs
(caches and predictors refilled after the core slept, or after another guest ran on its sibling), not the code.
It runs under the control loop's scheduling (SCHED_FIFO 50 on the second CPU, when permitted). Not judged
against a target: it is the yardstick for the per-cycle figures of `loop_work`, `paced_loop` and `rtde_loop`.

    /work/venv/bin/python bench/cold_cycle.py [--quick]
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

BLOCK = 250
PERIOD_S = 0.002


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from drivers.sim.backends import sleep_until_wall
    from drivers.ur5e import spec
    from throwctl.control.realtime import Realtime, RealtimeSection
    from throwctl.rig import Rig
    from throwctl.session import Planner, target_from

    rig = Rig()
    plan = Planner(rig).plan(target_from(rig, (1.7, 0.0, 0.0)), list(rig.arm.home_q_rad))
    traj, limits = plan.trajectory, spec.limits()       # the limits every arm checks each setpoint against
    n_blocks = 4 if a.quick else 24
    steps = np.arange(BLOCK) * PERIOD_S % traj.duration
    wall = time.perf_counter
    modes = ("back_to_back", "period_sleep", "period_spin")
    times = {m: [] for m in modes}

    def work(t: float) -> float:
        w0 = wall()
        q, qd, _ = traj.sample(t)
        limits.check(q, qd)
        return wall() - w0

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    rt_config = Realtime(cpu=cpus[1] if len(cpus) >= 2 else None)
    with RealtimeSection(rt_config) as rt:
        for _ in range(n_blocks):
            for mode in modes:
                out = np.zeros(BLOCK)
                w0 = wall()
                for k, t in enumerate(steps):
                    due = w0 + (k + 1) * PERIOD_S
                    if mode == "period_sleep":
                        sleep_until_wall(due)
                    elif mode == "period_spin":
                        while wall() < due:
                            pass
                    out[k] = work(t)
                times[mode].append(out)
    stats = {m: C.pct(np.concatenate(times[m]), 1e6, 2) for m in modes}
    hot = stats["back_to_back"]
    C.emit(C.result(
        "cold_cycle", a.quick, cycles_per_mode=n_blocks * BLOCK, period_ms=PERIOD_S * 1e3,
        work="JointTrajectory.sample + JointLimits.check of a planned throw",
        us=stats, realtime=rt.note,
        ratio_p50={m: round(stats[m]["p50"] / hot["p50"], 2) for m in modes[1:]},
        ratio_p99={m: round(stats[m]["p99"] / hot["p99"], 2) for m in modes[1:]},
        meets_target=None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
