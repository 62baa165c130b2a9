"""The wall-clock-paced loop: period error of a 500 Hz loop on the paced simulated cell.

A rig with `sim.paced = true` (each `clock.wait_until` steps the physics, then sleeps/spins to the wall clock).
The arm tracks a slow smooth trajectory (each joint 0.1 rad out and back, 1-cos profile, 4 s period) from home
for 20 s (`--quick`: 3 s) in one `Loop.run` (paced clock). Two runs, each on freshly opened devices (the paced
clock anchors its wall-clock grid at its first wait):

* recording on: the session's own Loop (`Session(rig).loop`, joint states to the MCAP recorder);
* recording off: a Loop on freshly opened devices with no `record` (it builds nothing to record).

Each run is profiled too: `work_us` is `LoopResult.work_s`, the loop's own work per cycle (from the end of
its wait, where the paced physics runs, to the end of the cycle), and `work_p99_ratio_on_over_off` compares
the two at real time — recording at the rate a session really records, where `loop_work.py`'s lock-step
throws run ~15× faster than real time and so load the writer process 15× as much.

Every cycle an `on_cycle` callback stamps `time.perf_counter()`; the cycle's error is that stamp minus its
ideal instant on the grid (grid start + k * period; the grid start is the clock's own wall anchor, else the
first stamp). The stamp is taken after the cycle's work, so the error is "deadline overshoot + loop work";
the loop's own lateness at cycle start (`LoopResult.max_late_s`, `missed_deadlines`) is reported too.
Also reported: the spacing of consecutive stamps minus the period (jitter). Missed cycles: error > one period.

The loops are built with the safety stop on missed deadlines disabled (`max_missed_streak` huge) so that one
stall does not end the measurement; `longest_miss_streak` and `session_would_stop` (a streak reaching the
session's own limit, 5) say whether a real session would have stopped the arm.

Baseline (`platform_sleep_only`): the same 500 Hz grid, same duration, paced by the library's own
`sleep_until_wall` with no simulation, no loop and no recorder: what this machine's sleep/wake-up gives.

    /work/venv/bin/python bench/paced_loop.py [--quick]
"""
from __future__ import annotations

import gc
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_P99_MS = 0.25
TARGET_WORK_RATIO = 1.10     # issue 5: loop p99 with recording on ≤ 1.10 × off, here at real time
def streaks(err, period: float) -> int:
    longest = cur = 0
    for late in (err > period):
        cur = cur + 1 if late else 0
        longest = max(longest, cur)
    return longest


def stats(s, anchor: float, period: float, limit: int) -> dict:
    err = s - (anchor + np.arange(s.size) * period)
    jitter = np.abs(np.diff(s) - period)
    a = np.abs(err)
    longest = streaks(err, period)
    return {
        "cycles": int(s.size),
        "error_ms": C.pct(a, 1e3, 4),
        "signed_error_min_ms": round(float(err.min()) * 1e3, 4) if s.size else None,
        "jitter_ms": C.pct(jitter, 1e3, 4),
        "missed_cycles": int((err > period).sum()),
        "over_0p25ms": int((a > 0.25e-3).sum()),
        "over_1ms": int((a > 1e-3).sum()),
        "longest_miss_streak": longest,
        "session_would_stop": longest >= limit,
        "wall_s": round(float(s[-1] - s[0]), 3) if s.size > 1 else 0.0,
    }


def sleep_only(duration: float, period: float, limit: int) -> dict:
    from drivers.sim.backends import sleep_until_wall
    n = int(math.ceil(duration / period - 1e-9)) + 1
    stamps = np.zeros(n)
    wall = time.perf_counter
    gc.collect()
    w0 = wall()
    for k in range(n):
        sleep_until_wall(w0 + k * period)
        stamps[k] = wall()
    return stats(stamps, w0, period, limit)


def run(loop, clock, sample, duration: float) -> dict:
    from throwctl.control.loop import DeadlineMissed
    limit = loop.max_missed_streak
    loop.max_missed_streak = 10 ** 9                 # measure through stalls; see session_would_stop
    stamp = C.CycleStamps(duration, loop.period)
    gc.collect()
    error = None
    res = None
    try:
        res = loop.run(sample, duration, on_cycle=stamp, profile=True)
    except DeadlineMissed as e:
        error = str(e)
    finally:
        loop.max_missed_streak = limit
    s = stamp.values
    anchor = getattr(clock, "_wall0", None)
    anchor_src = "clock"
    if anchor is None or not s.size or abs(anchor - s[0]) > 0.05:
        anchor, anchor_src = (s[0] if s.size else 0.0), "first_stamp"
    out = stats(s, anchor, loop.period, limit)
    out.update({
        "loop_missed_deadlines": None if res is None else res.missed_deadlines,
        "loop_max_late_ms": None if res is None else round(res.max_late_s * 1e3, 4),
        "deadline_missed_error": error,
        "grid_anchor": anchor_src,
        # the loop's own work per cycle, wall clock from the end of its wait to the end of the cycle
        "work_us": C.pct(res.work_s if res is not None else [], 1e6, 2),
    })
    return out


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from drivers.registry import open_devices
    from throwctl.control.loop import Loop
    from throwctl.rig import Rig
    from throwctl.session import Session

    duration = 3.0 if a.quick else 20.0
    base = Rig()
    rig = base.model_copy(update={"sim": base.sim.model_copy(update={"paced": True})})
    sample = C.slow_sampler(rig.arm.home_q_rad)
    period = rig.arm.period_s

    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        session = Session(rig, out_dir=tmp, verb="bench")
        try:
            C.log(f"paced_loop: recording on, {duration} s at {1 / period:.0f} Hz")
            on = run(session.loop, session.devices.clock, sample, duration)
        finally:
            stats = session.close()
    on["recorder"] = {"messages": stats.total, "dropped": stats.dropped_total}

    dev = open_devices(rig.model_dump())
    try:
        loop = Loop(dev.arm, dev.gripper, dev.clock)          # nothing recorded, nothing built to record
        C.log(f"paced_loop: recording off, {duration} s")
        off = run(loop, dev.clock, sample, duration)
    finally:
        dev.arm.stop()
        dev.close()

    C.log(f"paced_loop: platform baseline (sleep only), {duration} s")
    try:
        base_line = sleep_only(duration, period, 5)
    except ImportError as e:
        base_line = {"error": str(e)}

    e = on["error_ms"]
    C.emit(C.result(
        "paced_loop", a.quick,
        duration_s=duration, rate_hz=round(1 / period), cycles=on["cycles"],
        p50_ms=e["p50"], p99_ms=e["p99"], max_ms=e["max"], missed_cycles=on["missed_cycles"],
        session_would_stop=on["session_would_stop"],
        recording_on=on, recording_off=off, platform_sleep_only=base_line,
        work_p99_us={"recording_on": on["work_us"].get("p99"), "recording_off": off["work_us"].get("p99")},
        work_p99_ratio_on_over_off=(round(on["work_us"]["p99"] / off["work_us"]["p99"], 3)
                                    if on["work_us"].get("p99") and off["work_us"].get("p99") else None),
        target_work_ratio=TARGET_WORK_RATIO,
        gil_switch_interval_s=sys.getswitchinterval(),
        target_p99_ms=TARGET_P99_MS, meets_target=e["p99"] <= TARGET_P99_MS and not on["session_would_stop"],
        trajectory=f"each joint {C.AMPLITUDE_RAD} rad out and back from home, 1-cos, {C.CYCLE_S} s period"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
