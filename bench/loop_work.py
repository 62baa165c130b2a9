"""The control loop's own work per cycle (excluding the physics step), recording on vs recording off.

Lock-step simulated cell (built-in rig). Recording on: `Session(rig, profile=True).throw(...)`, the normal
session, whose Loop writes joint states to the MCAP recorder (its writer process running). Recording off: an
`Executor` built here on the *same* session's devices with no `record` and no camera (it builds nothing to
record), running the same plan the same way as `Session.throw` (throwctl.execute: place the board, grasp, run
the throw with `profile=True` and the release timed the same way, hold until landing) but recording nothing. The
kinds alternate throw by throw over a fixed target list; before every throw the arm is moved home
(`arm.move_to`, not timed), so every kind runs the same trajectories.

A third kind, interleaved the same way, says where the difference lies: the normal session throw with
everything recorded except the control-rate joint states (the loop's cycle journal switched off for that throw,
so each cycle reads `arm.state()` as with recording off; gripper events, object poses, plan, camera and
result are still recorded).

`LoopResult.work_s` is each cycle's wall time from the end of `clock.wait_until` (where lock-step physics runs)
to the end of the cycle: read state, look the setpoint up (the loop samples a run before it starts), servo,
release check, the journal row's stamp, record calls and `on_cycle`. Only the throw
itself is profiled (not the hold-until-landing that follows it).

    /work/venv/bin/python bench/loop_work.py [--quick]
"""
from __future__ import annotations

import gc
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_P99_US = 100.0
TARGET_RATIO = 1.10        # issue 5: loop p99 with recording on ≤ 1.10 × recording off


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from throwctl.plan.throw import PlanRefused
    from throwctl.rig import Rig
    from throwctl.execute import target_from
    from throwctl.session import Session

    n = 3 if a.quick else 16
    rig = Rig()
    on_work, off_work, except_joints_work, refused = [], [], [], []
    normal = []                                     # the recorded throws' results
    on_cycles = off_cycles = 0
    off_landed = 0
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        session = Session(rig, out_dir=tmp, verb="bench", profile=True)
        try:
            dev = session.devices
            quiet = C.quiet_executor(session)                    # records nothing, builds nothing to record
            home = list(rig.arm.home_q_rad)
            gc.collect()
            for i, (p, nrm, sticky) in enumerate(C.throw_targets(n)):
                tg = target_from(rig, p, nrm, sticky)
                # recording on: the normal session throw
                dev.arm.move_to(home)
                try:
                    r = session.throw(tg)
                    normal.append(r)
                    on_work.append(r.loop.work_s)
                    on_cycles += r.loop.cycles
                except PlanRefused as e:
                    refused.append({"target": p, "recording": True, "reason": str(e)})
                # recording on except the joint states: the same session throw without the per-cycle write
                dev.arm.move_to(home)
                loop = session.executor.loop               # (a bench's look inside: what the journal costs)
                journal, loop.journal = loop.journal, None
                try:
                    except_joints_work.append(session.throw(tg).loop.work_s)
                except PlanRefused:
                    pass                                   # (refused in the first kind too: counted there)
                finally:
                    loop.journal = journal
                # recording off: same devices, nothing recorded
                dev.arm.move_to(home)
                try:
                    res, landing = C.throw_unrecorded(session, quiet, tg)
                    off_work.append(res.work_s)
                    off_cycles += res.cycles
                    off_landed += landing is not None
                except PlanRefused as e:
                    refused.append({"target": p, "recording": False, "reason": str(e)})
                C.log(f"throw {i}: target {p} on p99 {np.percentile(on_work[-1], 99) * 1e6:.1f} us, "
                      f"off p99 {np.percentile(off_work[-1], 99) * 1e6:.1f} us")
            hits = sum(t.hit for t in normal)
            landed = sum(t.landing_truth is not None for t in normal)
        finally:
            stats = session.close()
    on = np.concatenate(on_work) if on_work else np.zeros(0)
    off = np.concatenate(off_work) if off_work else np.zeros(0)
    except_joints = np.concatenate(except_joints_work) if except_joints_work else np.zeros(0)
    s_on, s_off, s_except_joints = C.pct(on, 1e6, 2), C.pct(off, 1e6, 2), C.pct(except_joints, 1e6, 2)
    ratio = round(s_on["p99"] / s_off["p99"], 3) if on.size and off.size else None
    ratio_except_joints = (round(s_except_joints["p99"] / s_off["p99"], 3) if except_joints.size and off.size
                           else None)
    C.emit(C.result(
        "loop_work", a.quick,
        throws_per_mode=n, cycles={"recording_on": int(on.size), "recording_off": int(off.size)},
        p50_us=s_on.get("p50"), p99_us=s_on.get("p99"), max_us=s_on.get("max"),
        recording_on_us=s_on, recording_off_us=s_off, p99_ratio_on_over_off=ratio,
        recording_on_except_joint_states_us=s_except_joints,
        p99_ratio_on_except_joint_states_over_off=ratio_except_joints,
        p999_us={"recording_on": round(float(np.percentile(on, 99.9)) * 1e6, 2) if on.size else None,
                 "recording_off": round(float(np.percentile(off, 99.9)) * 1e6, 2) if off.size else None},
        over_100us={"recording_on": int((on > 100e-6).sum()), "recording_off": int((off > 100e-6).sum())},
        target_p99_us=TARGET_P99_US, target_ratio=TARGET_RATIO,
        meets_target=bool(on.size) and s_on["p99"] <= TARGET_P99_US,
        landed_recorded=f"{landed}/{len(on_work)}",
        hits_recorded=f"{hits}/{len(on_work)} (a hit needs the camera's landing: floor targets are not sticky, "
                      "the ball rolls on)",
        landed_unrecorded=f"{off_landed}/{len(off_work)}",
        recorder={"messages": stats.total, "dropped": stats.dropped_total},
        refused=refused, clock="lock-step sim (physics excluded from work_s)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
