"""The RTDE loop against the UR emulator, 500 Hz: cycle period error and missed cycles, next to the in-process sim.

Two runs of the same trajectory and the same duration, 30 s each (`--quick`: 3 s), recording on in both:

* **rtde**: the UR emulator (`python -m drivers.ur5e.emulator`) in a child process on a free 127.0.0.20–60
  address (`tests/integration/emulators.py`). The devices come from the RTDE rig: `ur5e.rtde` arm and
  `gripper.ur_io` gripper, no camera, opened with `drivers.registry.open_devices`. So the genuine ur_rtde client
  drives the emulator over loopback, and the loop is paced by the robot's own timestamps (`RobotClock`).
* **sim_paced**: the built-in rig with `sim.paced = true`. The in-process MuJoCo cell is paced to the wall
  clock (`SimClock`).

In each run, one `Loop.run` tracks a slow smooth trajectory: each joint a ±0.1 rad sine about home, 4 s
period (alternating signs, starting at home). The loop records through a `throwctl.record.writer.Recorder`
(`record=recorder.write`, as a Session does). `max_missed_streak` is huge, so a stall does not end the
measurement. The loop's clock is wrapped (`LatenessTap`) so that the lateness it sees each cycle is kept.
`loop_longest_miss_streak` is the longest run of cycles the loop itself counted as missed.
`session_would_stop` is set when that streak reaches the rig's `missed_deadline_streak`, the rule a real
session stops the arm by. `longest_miss_streak` is the same count on the wall grid (below). On RTDE it can be
longer, because it also counts time the emulator's own clock fell behind the wall clock.

Period error. Every cycle, `on_cycle` stamps `time.perf_counter()`. That is the host wall time at the end of
the cycle's work, so the stamp is "start of cycle + work". The error is that stamp minus the ideal grid
g + k × 2 ms. The grid start g is the lower envelope min_k(stamp_k − k × 2 ms): the grid through the earliest
cycle, so every error is ≥ 0. A first-stamp anchor does not work on RTDE: cycle 0's work is the longest
(first calls; before `RtdeArm.prepare_servo` armed the controller watchdog ahead of the loop, cycle 0 also held
that blocking round trip of several ms), and until the loop started at the clock's next instant (not its
current one) cycle 0 also had an arbitrary phase against the robot's 2 ms samples. Cycle 1 can therefore start
late, and the loop catches up over the next cycle or two. Both stamps may lie off the grid that the rest of
the run keeps. The lower envelope is a sound bound: a cycle cannot end before the robot published its sample
(RTDE) or before its wall deadline (paced sim). `first_stamp_offset_ms` and `cycle1_offset_ms` tell how far
those two stamps lie from it.

One exception: when the emulator's own process stalls past its next cycle's instant, its physics thread
pauses the robot clock and re-anchors its schedule (`drivers/ur5e/emulator/physics.py`; it never races to
catch up). From then on the robot clock, and with it every later cycle, runs that much behind the wall grid
for good, while the loop itself is not late at all. A real controller does not stall. So the grid is
re-started at each pause, at the host instant the emulator logged for it (`clock_stall_log` in its status;
`perf_counter` is the same clock in both processes); the new stretch's grid is its own lowest offset. The
count and total length of the pauses are reported (`controller.clock_stalls`, `controller.clock_stalled_ms`),
and the grid's shift at each (`grid_reanchors`, `grid_reanchor_shifts_ms`). A pause still shows as one long
stamp gap in the jitter max. It is not counted as a period error, and the loop's robot-clock lateness does not
see it either; the cycles the controller ran without a new setpoint around it are counted.

The figures are error p50/p99/max. Jitter is the stamp spacing minus 2 ms, which does not depend on
any anchor. A cycle is **missed on the wall grid** when its error exceeds one period. The loop's own
robot-clock figures are reported too: `loop_missed_deadlines` (the clock had passed the next instant when the
cycle started) and `loop_max_late_ms`. `missed_share` is the larger of the two counts over the cycles.
`controller_missed` is the third view, the controller's own: the servoJ cycles the emulator ran during the
loop and those in which no new servoJ package had arrived (read from its dashboard before and after), i.e.
setpoints the arm really went without, whatever made them late.
`first_cycle_work_ms` is cycle 0's work.

CPU share, over the rtde run only (from the loop's start to its return): the utime + stime from
/proc/<pid>/stat of the emulator process, of this client process (all its threads: loop, ur_rtde receive,
recorder feeder) and of the recorder's writer subprocess. Each is reported as a share of one core (1.0 = one
core fully busy). The same is reported for the client and writer in the sim run.
`machine.other_processes` counts the emulator and the writer as "other" (they are separate processes).
`other_cpu_share_excl_children` takes out this bench's reaped children as well.

Scheduling, as a real cell runs its loop (`--no-realtime`: normal scheduling everywhere, for comparison).
The client's loop runs with `Loop(realtime=Realtime(...))` (`throwctl/control/realtime.py`): its thread under
SCHED_FIFO 50 on the second CPU, the ur_rtde client's threads at 51 on the first (`Realtime`'s default: another
CPU than the loop's), garbage collection off for the run. The emulator runs with `--realtime 60 --cpu 0`: every emulator thread under SCHED_FIFO 60 on the first
CPU. Where SCHED_FIFO is not permitted, both fall back to normal scheduling, and `realtime` in the line says
so. The sim run uses the same client settings. On one CPU nothing is pinned. `--helpers-with-loop` puts the
client's threads on the loop's CPU instead (`Realtime.helper_cpu`), for comparison: the loop's own work doubles
and the missed cycles multiply (bench/README.md has the figures).

The platform floor (`platform_floor`, after both runs, nothing else of this bench running): a loop that only
waits for each instant of the same 2 ms grid (`sleep_until_wall`, as the paced sim clock waits) under the
client's scheduling, for the same duration, judged by the same period error. It is what this machine's
sleep/wake-up alone gives: a loop that talks to a robot cannot do better, so read the RTDE figures beside it.

Targets: rtde p99 ≤ 0.5 ms and missed share ≤ 0.1 %.

    /work/venv/bin/python bench/rtde_loop.py [--quick] [--no-realtime] [--helpers-with-loop]
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "integration"))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

RT_PRIORITY = 50        # SCHED_FIFO priority of the client's control thread (its ur_rtde threads: + 1)
EMULATOR_RT_PRIORITY = 60   # every emulator thread: the robot outranks its client, as separate hardware would
TARGET_P99_MS = 0.5
TARGET_MISSED_SHARE = 0.001
EMULATOR_VERSION = "5.15"
_TICK = os.sysconf("SC_CLK_TCK")


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of process `pid` (all its threads), in seconds; None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()      # after "pid (comm) ": state is field 0
    return (int(fields[11]) + int(fields[12])) / _TICK


class CpuMeter:
    """CPU seconds of named processes between `start()` and `stop()`, as shares of one core."""

    def __init__(self, pids: dict[str, int | None]):
        self.pids = {k: v for k, v in pids.items() if v is not None}

    def start(self) -> None:
        self.c0 = {k: proc_cpu_s(p) for k, p in self.pids.items()}
        self.w0 = time.perf_counter()

    def stop(self) -> dict:
        wall = time.perf_counter() - self.w0
        out = {"wall_s": round(wall, 3)}
        for k, p in self.pids.items():
            c1, c0 = proc_cpu_s(p), self.c0[k]
            cpu = None if c0 is None or c1 is None else c1 - c0
            out[f"{k}_cpu_s"] = None if cpu is None else round(cpu, 2)
            out[f"{k}_core_share"] = None if cpu is None or wall <= 0 else round(cpu / wall, 3)
        return out


def longest_streak(flags) -> int:
    longest = cur = 0
    for f in flags:
        cur = cur + 1 if f else 0
        longest = max(longest, cur)
    return longest


def grid_offsets(stamps: np.ndarray, period: float, pauses=()) -> tuple[np.ndarray, list[float]]:
    """Error of each stamp against its ideal grid instant, and the grid's shift (s) at each robot-clock pause.

    offset_k = stamp_k − k·period. The stamps are cut into stretches at the host instants (`pauses`) at which
    the emulator paused its clock; a stretch's grid start is its lowest offset, leaving out its first two
    cycles (they may still answer samples from before the pause)."""
    offset = stamps - np.arange(stamps.size) * period
    cuts = sorted({int(np.searchsorted(stamps, w)) for w in pauses} - {0, stamps.size})
    starts = [0, *cuts]
    g = np.empty_like(offset)
    for a, b in zip(starts, [*cuts, stamps.size]):
        g[a:b] = offset[a + 2:b].min() if b - a > 2 else offset[a:b].min()
    return offset - g, [float(g[j] - g[j - 1]) for j in cuts]


def period_stats(stamps: np.ndarray, period: float, pauses=()) -> dict:
    """Period error of the stamps against the grid through the earliest cycle(s), g + k·period (see the doc)."""
    if stamps.size < 2:
        return {}
    err, shifts = grid_offsets(stamps, period, pauses)
    late = err > period
    return {
        "error_ms": C.pct(err, 1e3, 4),
        "first_stamp_offset_ms": round(float(err[0]) * 1e3, 4),
        "cycle1_offset_ms": round(float(err[1]) * 1e3, 4),
        "grid_reanchors": len(shifts),
        "grid_reanchor_shifts_ms": [round(x * 1e3, 2) for x in shifts],
        "jitter_ms": C.pct(np.abs(np.diff(stamps) - period), 1e3, 4),
        "missed_cycles": int(late.sum()),
        "longest_miss_streak": longest_streak(late),
        "over_0p5ms": int((err > 0.5e-3).sum()),
        "over_1ms": int((err > 1e-3).sum()),
        "wall_s": round(float(stamps[-1] - stamps[0]), 3),
    }


class LatenessTap:
    """The devices' clock, with each `lateness()` the loop asks for (once per cycle) kept in `late[]`. Then the
    session's own stop rule (that many missed periods in a row) can be checked per cycle."""

    def __init__(self, clock, n: int):
        self.clock, self.late, self.n = clock, np.zeros(n), 0

    def now(self) -> float:
        return self.clock.now()

    def wait_until(self, t: float) -> None:
        self.clock.wait_until(t)

    def lateness(self, t: float) -> float:
        late = self.clock.lateness(t)
        if self.n < self.late.size:
            self.late[self.n] = late
            self.n += 1
        return late

    def __getattr__(self, name):
        return getattr(self.clock, name)


def timed_run(dev, recorder, sample, duration: float, limit: int, meter: CpuMeter, realtime=None) -> dict:
    """One recorded `Loop.run` of `sample` for `duration` on `dev`; period error, loop lateness, CPU shares."""
    from throwctl.control.loop import DeadlineMissed, Loop
    period = dev.arm.period_s
    stamp = C.CycleStamps(duration, period)
    tap = LatenessTap(dev.clock, stamp.all.size)
    loop = Loop(dev.arm, dev.gripper, tap, record=recorder.write, max_missed_streak=10 ** 9, realtime=realtime)
    counters = getattr(dev.truth, "counters", None)             # the emulator's own (RTDE only)
    before = counters() if counters else None
    gc.collect()
    res, error = None, None
    meter.start()
    try:
        res = loop.run(sample, duration, on_cycle=stamp, profile=True)
    except DeadlineMissed as e:        # cannot happen with the streak limit this large; kept for clarity
        error = str(e)
    finally:
        cpu = meter.stop()
        dev.arm.stop()
    out = {"cycles": stamp.n, "period_s": period}
    pauses = ()
    if counters:
        after = counters()
        d = {k: after[k] - before[k] for k in dev.truth.COUNTERS}
        cycles, without = d["servo_cycles"], d["servo_cycles_without_new_target"]
        out["controller"] = {"servo_cycles": cycles, "without_new_setpoint": without,
                             "share": round(without / cycles, 6) if cycles else None,
                             "clock_stalls": d["clock_stalls"],
                             "clock_stalled_ms": round(d["clock_stalled_s"] * 1e3, 2)}
        pauses = [w for w, _ in after["clock_stall_log"] if w > meter.w0]
        if len(pauses) < d["clock_stalls"]:      # the log keeps the latest STALL_LOG: the grid misses the rest
            out["controller"]["stalls_not_in_log"] = d["clock_stalls"] - len(pauses)
    out.update(period_stats(stamp.values, period, pauses))
    loop_missed = None if res is None else res.missed_deadlines
    out.update({
        "loop_missed_deadlines": loop_missed,
        "loop_max_late_ms": None if res is None else round(res.max_late_s * 1e3, 4),
        "work_us": None if res is None else C.pct(res.work_s, 1e6, 1),
        "first_cycle_work_ms": None if res is None else round(float(res.work_s[0]) * 1e3, 3),
        "deadline_missed_error": error,
        "realtime": None if res is None else res.realtime,
        "cpu": cpu,
    })
    loop_streak = longest_streak(tap.late[:tap.n] >= period - 1e-9)   # the loop's own missed test
    missed = max(out.get("missed_cycles", 0), loop_missed or 0)
    out["missed_share"] = round(missed / max(stamp.n, 1), 6)
    out["loop_longest_miss_streak"] = loop_streak
    out["session_streak_limit"] = limit
    out["session_would_stop"] = loop_streak >= limit
    return out


def recorder_for(tmp: str, name: str, backends: dict):
    from throwctl.record.writer import Recorder
    meta = {"session": {"verb": "bench", "rig": name, "clock": "bench"}, "backends": dict(backends)}
    return Recorder(Path(tmp) / f"{name}.mcap", meta)


def close_recorder(recorder) -> dict:
    st = recorder.close()
    return {"messages": st.total, "dropped": st.dropped_total, "bytes": st.bytes}


def rtde_rig(host: str):
    from throwctl.rig import load_rig
    return load_rig().with_backend("rtde", host)


def realtime_setup(enabled: bool, helpers_with_loop: bool = False):
    """(client `Realtime` or None, emulator CLI args): SCHED_FIFO for both, each on its own CPU when there are
    two or more (the emulator and the ur_rtde client's threads on the first, the control thread on the second;
    with `helpers_with_loop` the client's threads on the second too)."""
    if not enabled:
        return None, []
    from throwctl.control.realtime import Realtime
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    two = len(cpus) >= 2
    client = Realtime(priority=RT_PRIORITY, cpu=cpus[1] if two else None,
                      helper_cpu=cpus[1] if two and helpers_with_loop else None)
    emu = ["--realtime", str(EMULATOR_RT_PRIORITY)] + (["--cpu", str(cpus[0])] if two else [])
    return client, emu


def run_rtde(tmp: str, duration: float, realtime: bool, helpers_with_loop: bool) -> dict:
    from drivers.registry import open_devices
    from emulators import EmulatorProcess          # tests/integration/emulators.py
    client_rt, emu_args = realtime_setup(realtime, helpers_with_loop)
    emu = EmulatorProcess(*emu_args, version=EMULATOR_VERSION)
    try:
        C.log(f"rtde_loop: emulator {EMULATOR_VERSION} on {emu.host} (pid {emu.proc.pid})")
        rig = rtde_rig(emu.host)
        home = list(rig.arm.home_q_rad)
        dev = open_devices(rig.device_set())
        try:
            q0 = dev.arm.state().q
            if np.max(np.abs(q0 - home)) > 1e-3:
                C.log("rtde_loop: moving home first (not timed)")
                dev.arm.move_to(home)
            recorder = recorder_for(tmp, "rtde", dev.backends)
            try:
                meter = CpuMeter({"emulator": emu.proc.pid, "client": os.getpid(),
                                  "writer": recorder._proc.pid})
                C.log(f"rtde_loop: rtde, {duration} s at {1 / rig.arm.period_s:.0f} Hz, recording on")
                out = timed_run(dev, recorder, C.slow_sampler(home), duration, rig.arm.missed_deadline_streak,
                                meter, client_rt)
            finally:
                rec = close_recorder(recorder)
        finally:
            dev.close()
    finally:
        emu.stop()
    out["recorder"] = rec
    out["emulator"] = {"host": emu.host, "version": EMULATOR_VERSION, "args": emu_args,
                       "scheduling": next((x.split("scheduling: ", 1)[1] for x in emu.lines
                                           if "scheduling: " in x), "normal scheduling"),
                       "errors": [x for x in emu.lines if "Traceback" in x or "Error" in x][:5]}
    return out


def run_sim(tmp: str, duration: float, realtime: bool) -> dict:
    from drivers.registry import open_devices
    from throwctl.rig import Rig
    base = Rig()
    rig = base.model_copy(update={"sim": base.sim.model_copy(update={"paced": True})})
    dev = open_devices(rig.device_set())
    try:
        recorder = recorder_for(tmp, "sim", dev.backends)
        try:
            meter = CpuMeter({"client": os.getpid(), "writer": recorder._proc.pid})
            C.log(f"rtde_loop: sim (paced), {duration} s, recording on")
            out = timed_run(dev, recorder, C.slow_sampler(rig.arm.home_q_rad), duration,
                            rig.arm.missed_deadline_streak, meter, realtime_setup(realtime)[0])
        finally:
            rec = close_recorder(recorder)
    finally:
        dev.close()
    out["recorder"] = rec
    return out


def _ur_rtde_version():
    import importlib.metadata as md
    try:
        return md.version("ur-rtde")
    except md.PackageNotFoundError:
        return None


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--no-realtime", action="store_true",
                   help="normal scheduling for the client and the emulator (the pre-realtime comparison)")
    p.add_argument("--helpers-with-loop", action="store_true",
                   help="the ur_rtde client's threads on the loop's CPU instead of another")
    a = p.parse_args()
    C.claim_stdout()
    # SIGTERM (e.g. a killed run_all.sh) unwinds like Ctrl-C, so the finally blocks kill the emulator
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    t0 = os.times()
    duration = 3.0 if a.quick else 30.0
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        rtde = run_rtde(tmp, duration, not a.no_realtime, a.helpers_with_loop)
        sim = run_sim(tmp, duration, not a.no_realtime)
    C.log(f"rtde_loop: platform floor (sleep only, the client's scheduling), {duration} s")
    stamps = C.sleep_only_stamps(duration, rtde["period_s"], realtime_setup(not a.no_realtime)[0])
    floor, n_floor = period_stats(stamps, rtde["period_s"]), stamps.size

    def p99(x):
        return (x.get("error_ms") or {}).get("p99")
    r99, s99 = p99(rtde), p99(sim)
    ratio = round(r99 / s99, 2) if r99 is not None and s99 else None
    e = rtde.get("error_ms") or {}
    meets = (r99 is not None and r99 <= TARGET_P99_MS and rtde["missed_share"] <= TARGET_MISSED_SHARE
             and rtde["deadline_missed_error"] is None)
    out = C.result(
        "rtde_loop", a.quick,
        duration_s=duration, rate_hz=round(1 / rtde["period_s"]), cycles=rtde["cycles"],
        p50_ms=e.get("p50"), p99_ms=r99, max_ms=e.get("max"),
        missed_cycles=rtde.get("missed_cycles"), loop_missed_deadlines=rtde["loop_missed_deadlines"],
        loop_max_late_ms=rtde["loop_max_late_ms"], missed_share=rtde["missed_share"],
        controller_missed=rtde["controller"],
        session_would_stop=rtde["session_would_stop"],
        sim_p99_ms=s99, p99_ratio_rtde_over_sim=ratio,
        platform_floor_p99_ms=p99(floor), platform_floor_missed_share=round(floor["missed_cycles"] / n_floor, 5),
        platform_floor=floor,
        cpu_core_share={"emulator": rtde["cpu"].get("emulator_core_share"),
                        "client": rtde["cpu"].get("client_core_share"),
                        "writer": rtde["cpu"].get("writer_core_share"),
                        "sim_client": sim["cpu"].get("client_core_share"),
                        "sim_writer": sim["cpu"].get("writer_core_share")},
        realtime={"client": rtde.get("realtime"), "emulator": rtde["emulator"]["scheduling"],
                  "sim_client": sim.get("realtime")},
        rtde=rtde, sim_paced=sim,
        ur_rtde=_ur_rtde_version(), gil_switch_interval_s=sys.getswitchinterval(),
        target_p99_ms=TARGET_P99_MS, target_missed_share=TARGET_MISSED_SHARE, meets_target=meets,
        trajectory=f"each joint {C.AMPLITUDE_RAD} rad out and back from home, 1-cos, {C.CYCLE_S} s period")
    C.exclude_children(out, t0)     # the emulator and the writers are our children, not "other processes"
    C.emit(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
