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

Then two more works, back to back and once every 2 ms sleeping, interleaved with each other, price what
recording adds to a cycle (issue 5's recording on/off ratio) on a real simulated arm (`SimArm`): `state`, the
measured state read the way a loop that records nothing reads it (`arm.state()`: two fresh arrays), and
`journal_state`, the way a recording loop does (the cycle's row of a real `Recorder`'s cycle journal looked up,
`arm.state_into` its q and qd views, the row stamped; writer process running). Compare the difference with
`loop_work`'s p99 with recording off: a 1.10 ratio leaves a tenth of it.

All of it runs under the control loop's scheduling (SCHED_FIFO 50 on the second CPU, when permitted). Not judged
against a target: it is the yardstick for the per-cycle figures of `loop_work`, `paced_loop` and `rtde_loop`.

    /work/venv/bin/python bench/cold_cycle.py [--quick]
"""
from __future__ import annotations

import os
import sys
import tempfile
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
    from drivers.registry import open_devices
    from drivers.ur5e import spec
    from throwctl.control.realtime import Realtime, RealtimeSection
    from throwctl.record.journal import T_MEASURED
    from throwctl.record.writer import Recorder
    from throwctl.rig import Rig
    from throwctl.execute import target_from
    from throwctl.plan.planner import planner_for

    rig = Rig()
    plan = planner_for(rig).plan(target_from(rig, (1.7, 0.0, 0.0)), list(rig.arm.home_q_rad))
    traj, limits = plan.trajectory, spec.limits()       # the limits every arm checks each setpoint against
    n_blocks = 4 if a.quick else 24
    steps = np.arange(BLOCK) * PERIOD_S % traj.duration
    wall = time.perf_counter
    modes = ("back_to_back", "period_sleep", "period_spin")
    runs = [("sample_check", m) for m in modes] + [(w, m) for w in ("state", "journal_state")
                                                    for m in modes[:2]]
    times: dict[tuple[str, str], list] = {r: [] for r in runs}

    def sample_check(k: int) -> float:
        w0 = wall()
        q, qd, _ = traj.sample(steps[k])
        limits.check(q, qd)
        return wall() - w0

    def blocks(works: dict, group: list[tuple[str, str]]) -> None:
        for _ in range(n_blocks):
            for name, mode in group:
                work, out = works[name], np.zeros(BLOCK)
                w0 = wall()
                for k in range(BLOCK):
                    due = w0 + (k + 1) * PERIOD_S
                    if mode == "period_sleep":
                        sleep_until_wall(due)
                    elif mode == "period_spin":
                        while wall() < due:
                            pass
                    out[k] = work(k)
                times[(name, mode)].append(out)

    def recording_works(arm, rec) -> dict:
        def state(k: int) -> float:
            w0 = wall()
            arm.state()
            return wall() - w0

        run = rec.cycles([traj.sample(t) for t in steps] * (2 * n_blocks), 0)     # one row per timed cycle
        run.start(0.0, PERIOD_S)
        rows = iter(run.cells)

        def journal_state(k: int) -> float:
            w0 = wall()
            row, q, qd = next(rows)
            row[T_MEASURED] = arm.state_into(q, qd).t
            return wall() - w0
        return {"state": state, "journal_state": journal_state, "run": run}

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    rt_config = Realtime(cpu=cpus[1] if len(cpus) >= 2 else None)
    with RealtimeSection(rt_config) as rt:
        blocks({"sample_check": sample_check}, runs[:3])
        # then what recording adds, with a simulated arm and a recorder (its writer process) up only for these
        dev = open_devices(rig.device_set())
        try:
            with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp, \
                    Recorder(Path(tmp) / "cold.mcap", metadata={}) as rec:
                works = recording_works(dev.arm, rec)
                blocks(works, runs[3:])
                recorded, dropped = works["run"].close()
        finally:
            dev.close()
    pct = {r: C.pct(np.concatenate(times[r]), 1e6, 2) for r in runs}
    stats = {m: pct[("sample_check", m)] for m in modes}
    hot = stats["back_to_back"]
    C.emit(C.result(
        "cold_cycle", a.quick, cycles_per_mode=n_blocks * BLOCK, period_ms=PERIOD_S * 1e3,
        work="JointTrajectory.sample + JointLimits.check of a planned throw",
        us=stats, realtime=rt.note,
        state_read_us={w: {m: pct[(w, m)] for m in modes[:2]} for w in ("state", "journal_state")},
        journal_rows={"recorded": recorded, "dropped": dropped},
        ratio_p50={m: round(stats[m]["p50"] / hot["p50"], 2) for m in modes[1:]},
        ratio_p99={m: round(stats[m]["p99"] / hot["p99"], 2) for m in modes[1:]},
        meets_target=None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
