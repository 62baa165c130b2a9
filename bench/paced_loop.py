"""The wall-clock-paced loop: period error of a 500 Hz loop on the paced simulated cell, recording on vs off.

A rig with `sim.paced = true` (each `clock.wait_until` steps the physics, then sleeps/spins to the wall clock).
The arm tracks a slow smooth trajectory (each joint 0.1 rad out and back, 1-cos profile, 4 s period) from home,
for 20 s with recording on and 20 s with it off (`--quick`: 4 s each), **interleaved in the same run**: one
session's devices, and `SEGMENT_S` (2 s) `Loop.run` segments alternating between

* recording on: the session's own Loop (`Session(rig).loop`, joint states to the MCAP recorder);
* recording off: a Loop on the same devices with no `record` (it builds nothing to record; the session's
  writer process stays up, idle);

each segment continuing the trajectory where the last one ended. Machine load drifts on this VM within
seconds; back-to-back 20 s runs of the two modes gave work-p99 ratios from 0.76 to 1.41 for the same code.

Each segment is profiled: `work_us` is `LoopResult.work_s`, the loop's own work per cycle (from the end of
its wait, where the paced physics runs, to the end of the cycle), and `work_p99_ratio_on_over_off` compares
the two modes at real time — recording at the rate a session really records, where `loop_work.py`'s lock-step
throws run ~15× faster than real time.

Every cycle an `on_cycle` callback stamps `time.perf_counter()`; the cycle's error is that stamp minus its
ideal instant on the segment's grid (the paced clock re-anchors its wall grid at each run's first wait:
grid start + k * period, else the first stamp). The stamp is taken after the cycle's work, so the error is
"deadline overshoot + loop work"; the loop's own lateness at cycle start (`LoopResult.max_late_s`,
`missed_deadlines`) is reported too. Also reported: the spacing of consecutive stamps within segments, the
loop's cycle time (`cycle_time_ms`, with its p99 ratio on/off: what a late or slow cycle does to the period the
robot sees), and that spacing minus the period (jitter). Missed cycles: error > one period.

The loops are built with the safety stop on missed deadlines disabled (`max_missed_streak` huge) so that one
stall does not end the measurement; `longest_miss_streak` and `session_would_stop` (a streak reaching the
session's own limit, the rig's `missed_deadline_streak`) say whether a real session would have stopped the arm.

Baseline (`platform_sleep_only`): the same 500 Hz grid, 20 s, paced by the library's own `sleep_until_wall`
with no simulation, no loop and no recorder: what this machine's sleep/wake-up gives.

    /work/venv/bin/python bench/paced_loop.py [--quick]
"""
from __future__ import annotations

import gc
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_P99_MS = 0.25
TARGET_WORK_RATIO = 1.10     # issue 5: loop p99 with recording on ≤ 1.10 × off, here at real time
SEGMENT_S = 2.0              # length of one Loop.run; the two modes alternate segment by segment


def streaks(err, period: float) -> int:
    longest = cur = 0
    for late in (err > period):
        cur = cur + 1 if late else 0
        longest = max(longest, cur)
    return longest


def stats(err, jitter, period: float, limit: int) -> dict:
    a = np.abs(err)
    longest = streaks(err, period)
    return {
        "cycles": int(err.size),
        "error_ms": C.pct(a, 1e3, 4),
        "signed_error_min_ms": round(float(err.min()) * 1e3, 4) if err.size else None,
        "jitter_ms": C.pct(jitter, 1e3, 4),
        "missed_cycles": int((err > period).sum()),
        "over_0p25ms": int((a > 0.25e-3).sum()),
        "over_1ms": int((a > 1e-3).sum()),
        "longest_miss_streak": longest,
        "session_would_stop": longest >= limit,
    }


def sleep_only(duration: float, period: float, limit: int) -> dict:
    stamps = C.sleep_only_stamps(duration, period)
    return stats(stamps - (stamps[0] + np.arange(stamps.size) * period), np.abs(np.diff(stamps) - period),
                 period, limit)


class Mode:
    """One mode's segments, collected: per-cycle errors, jitter, work, and the loop's own lateness counts."""

    def __init__(self, loop):
        self.loop = loop
        self.err, self.jitter, self.work, self.cycle_time = [], [], [], []
        self.missed = 0
        self.max_late = 0.0
        self.anchors = {"clock": 0, "first_stamp": 0}
        self.error: str | None = None

    def segment(self, clock, sample, t0: float, duration: float) -> None:
        from throwctl.control.loop import DeadlineMissed
        stamp = C.CycleStamps(duration, self.loop.period)
        gc.collect()
        try:
            res = self.loop.run(lambda t: sample(t0 + t), duration, on_cycle=stamp, profile=True)
        except DeadlineMissed as e:             # cannot happen with the streak limit this large
            self.error = str(e)
            return
        s = stamp.values
        anchor, how = getattr(clock, "_wall0", None), "clock"
        if anchor is None or not s.size or abs(anchor - s[0]) > 0.05:
            anchor, how = (s[0] if s.size else 0.0), "first_stamp"
        self.anchors[how] += 1
        self.err.append(s - (anchor + np.arange(s.size) * self.loop.period))
        self.cycle_time.append(np.diff(s))
        self.jitter.append(np.abs(self.cycle_time[-1] - self.loop.period))
        self.work.append(res.work_s)
        self.missed += res.missed_deadlines
        self.max_late = max(self.max_late, res.max_late_s)

    def result(self, limit: int) -> dict:
        cat = (lambda xs: np.concatenate(xs) if xs else np.zeros(0))
        out = stats(cat(self.err), cat(self.jitter), self.loop.period, limit)
        out.update({"segments": len(self.err), "loop_missed_deadlines": self.missed,
                    "loop_max_late_ms": round(self.max_late * 1e3, 4), "deadline_missed_error": self.error,
                    "grid_anchor": self.anchors, "work_us": C.pct(cat(self.work), 1e6, 2),
                    "cycle_time_ms": C.pct(cat(self.cycle_time), 1e3, 4)})
        return out


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from throwctl.control.loop import Loop
    from throwctl.rig import Rig
    from throwctl.session import Session

    duration = 4.0 if a.quick else 20.0
    segment = SEGMENT_S
    base = Rig()
    rig = base.model_copy(update={"sim": base.sim.model_copy(update={"paced": True})})
    sample = C.slow_sampler(rig.arm.home_q_rad)
    period = rig.arm.period_s
    limit = rig.arm.missed_deadline_streak

    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        session = Session(rig, out_dir=tmp, verb="bench")
        try:
            dev = session.devices
            on = Mode(session.executor.loop)              # (a bench's look inside: the session's own loop)
            off = Mode(Loop(dev.arm, dev.gripper, dev.clock))       # nothing recorded, nothing built to record
            for mode in (on, off):
                mode.loop.max_missed_streak = 10 ** 9                # measure through stalls: see session_would_stop
            C.log(f"paced_loop: {duration} s at {1 / period:.0f} Hz recording on and {duration} s off, "
                  f"alternating {segment} s segments")
            t = 0.0
            for k in range(int(math.ceil(duration / segment - 1e-9))):
                for mode in (on, off) if k % 2 == 0 else (off, on):  # each mode first in half the pairs
                    mode.segment(dev.clock, sample, t, segment)
                    t += segment
        finally:
            stats_ = session.close()
    on_r, off_r = on.result(limit), off.result(limit)
    on_r["recorder"] = {"messages": stats_.total, "dropped": stats_.dropped_total}

    C.log(f"paced_loop: platform baseline (sleep only), {duration} s")
    try:
        base_line = sleep_only(duration, period, limit)
    except ImportError as e:
        base_line = {"error": str(e)}

    e = on_r["error_ms"]
    w_on, w_off = on_r["work_us"].get("p99"), off_r["work_us"].get("p99")
    c_on, c_off = on_r["cycle_time_ms"].get("p99"), off_r["cycle_time_ms"].get("p99")
    C.emit(C.result(
        "paced_loop", a.quick,
        duration_s=duration, segment_s=segment, rate_hz=round(1 / period), cycles=on_r["cycles"],
        p50_ms=e["p50"], p99_ms=e["p99"], max_ms=e["max"], missed_cycles=on_r["missed_cycles"],
        session_would_stop=on_r["session_would_stop"],
        recording_on=on_r, recording_off=off_r, platform_sleep_only=base_line,
        work_p99_us={"recording_on": w_on, "recording_off": w_off},
        work_p99_ratio_on_over_off=round(w_on / w_off, 3) if w_on and w_off else None,
        target_work_ratio=TARGET_WORK_RATIO,
        cycle_time_p99_ratio_on_over_off=round(c_on / c_off, 3) if c_on and c_off else None,
        gil_switch_interval_s=sys.getswitchinterval(),
        target_p99_ms=TARGET_P99_MS, meets_target=e["p99"] <= TARGET_P99_MS and not on_r["session_would_stop"],
        trajectory=f"each joint {C.AMPLITUDE_RAD} rad out and back from home, 1-cos, {C.CYCLE_S} s period"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
