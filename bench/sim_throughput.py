"""Simulated throws per second, lock-step: N whole `Session.throw` calls on the built-in simulated rig.

Each throw is the normal session throw (plan, execute at 500 Hz with the physics stepped in lock-step, hold
until landing, recording on), back to back over a fixed target list, starting from home. Reported: throws per
wall second, simulated seconds per wall second (real-time factor; sim time from the cell's clock) and wall
time per throw. Session set-up and close (MuJoCo model build, recorder start, MCAP footer) are timed
separately and are not in the rates; so is waiting for the recorder to drain its queue after the last throw
(`recorder_drain_s`; `real_time_factor_incl_drain` counts it).

For comparison (`recording_off`): the same throws again, from home, on the same devices through an Executor
with no `record` and no camera (what `Session.throw` executes, nothing recorded).

    /work/venv/bin/python bench/sim_throughput.py [--quick] [--timestep S]
"""
from __future__ import annotations

import gc
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_RTF = 20.0


def rates(wall, sim) -> dict:
    w, s = float(np.sum(wall)), float(np.sum(sim))
    return {"throws": len(wall), "throws_per_s": round(len(wall) / w, 3) if w else None,
            "real_time_factor": round(s / w, 2) if w else None,
            "wall_per_throw_ms": C.pct(wall, 1e3, 1), "sim_per_throw_s": C.pct(sim, 1.0, 3),
            "wall_total_s": round(w, 3), "sim_total_s": round(s, 3)}


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--timestep", type=float, help="[sim] timestep_s (default: the built-in rig's)")
    a = p.parse_args()
    C.claim_stdout()
    from throwctl.plan.throw import PlanRefused
    from throwctl.rig import Rig
    from throwctl.execute import target_from
    from throwctl.session import Session

    n = 4 if a.quick else 20
    # The throw simulation itself: the landing camera's 720p renders (~0.13 s wall each, 4 per throw) are left
    # out here; bench/landing_detect.py measures rendering and detection on their own.
    rig = Rig.model_validate({"camera": {"type": "none"},
                              **({} if a.timestep is None else {"sim": {"timestep_s": a.timestep}})})
    home = list(rig.arm.home_q_rad)
    targets = C.throw_targets(n)
    wall, sim, refused = [], [], []
    off_wall, off_sim = [], []
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        t0 = time.perf_counter()
        session = Session(rig, out_dir=tmp, verb="bench")
        setup_s = time.perf_counter() - t0
        try:
            dev = session.devices
            clock = dev.clock
            gc.collect()
            for i, (p, nrm, sticky) in enumerate(targets):
                tg = target_from(rig, p, nrm, sticky)
                s0, w0 = clock.now(), time.perf_counter()
                try:
                    session.throw(tg)
                except PlanRefused as e:
                    refused.append({"target": p, "recording": True, "reason": str(e)})
                    continue
                wall.append(time.perf_counter() - w0)
                sim.append(clock.now() - s0)
                C.log(f"throw {i}: {wall[-1] * 1e3:.0f} ms wall, {sim[-1]:.2f} s sim")
            t1 = time.perf_counter()
            session.flush()
            drain_s = time.perf_counter() - t1
            hits = sum(t.hit for t in session.throws)
            errs = [t.error_m for t in session.throws if t.error_m is not None]

            # recording off: same targets from home on the same devices
            quiet = C.quiet_executor(session)
            dev.arm.move_to(home)
            gc.collect()
            for p, nrm, sticky in targets:
                tg = target_from(rig, p, nrm, sticky)
                s0, w0 = clock.now(), time.perf_counter()
                try:
                    C.throw_unrecorded(session, quiet, tg)
                except PlanRefused as e:
                    refused.append({"target": p, "recording": False, "reason": str(e)})
                    continue
                off_wall.append(time.perf_counter() - w0)
                off_sim.append(clock.now() - s0)
        finally:
            t1 = time.perf_counter()
            stats = session.close()
            close_s = time.perf_counter() - t1
    on = rates(wall, sim)
    off = rates(off_wall, off_sim)
    rtf = on["real_time_factor"]
    C.emit(C.result(
        "sim_throughput", a.quick,
        throws=on["throws"], throws_per_s=on["throws_per_s"], real_time_factor=rtf,
        wall_per_throw_ms=on["wall_per_throw_ms"], sim_per_throw_s=on["sim_per_throw_s"],
        wall_total_s=on["wall_total_s"], sim_total_s=on["sim_total_s"],
        recorder_drain_s=round(drain_s, 4),
        real_time_factor_incl_drain=round(on["sim_total_s"] / (on["wall_total_s"] + drain_s), 2)
        if on["wall_total_s"] else None,
        session_setup_s=round(setup_s, 3), session_close_s=round(close_s, 3),
        target_real_time_factor=TARGET_RTF, meets_target=rtf is not None and rtf >= TARGET_RTF,
        hits=f"{hits}/{len(session.throws)}", mean_error_cm=round(100 * float(np.mean(errs)), 2) if errs else None,
        recorder={"messages": stats.total, "dropped": stats.dropped_total, "bytes": stats.bytes},
        recording_off=off,
        rtf_ratio_off_over_on=round(off["real_time_factor"] / rtf, 2) if rtf and off["real_time_factor"] else None,
        refused=refused, timestep_s=rig.sim.timestep_s, period_s=rig.arm.period_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
