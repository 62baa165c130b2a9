"""The delta's EGM loop against the IRC5 emulator, 250 Hz: cycle period error and missed cycles, next to the paced sim.

The delta counterpart of `rtde_loop.py` (issue 17). Two runs of the same trajectory and the same duration,
30 s each (`--quick`: 3 s), recording on in both, then the platform floor:

* **egm**: `python -m drivers.delta.emulator` (the IRC5 emulator, MuJoCo plant) in a child process on a free
  127.0.0.150–169 address, RWS on 8080 there, EGM sent to 127.0.0.1 on a free UDP port 16510 + i
  (`--pc-host 127.0.0.1`), scheduled as rtde_loop schedules its emulator (`rtde_loop.realtime_setup`: every
  emulator thread under SCHED_FIFO 60 where permitted, on the first CPU; the tests leave it unpinned, since
  there the UR tests' FIFO emulators hold CPU 0, but nothing else runs during a bench).
  The devices come from the built-in delta cell over EGM, `load_rig(cell="delta").with_backend("egm", host)` with
  the matching ports and `realtime = true` in its `[arm]`, opened with `drivers.registry.open_devices`: the
  genuine abb-robot-client's EGM and RWS, `gripper.egm`, and the emulator's truth stream (50 Hz UDP, as a
  session has it). The loop is paced by the controller's own clock (`EgmClock`, feedBack.time).
* **sim_paced**: the built-in delta cell (`delta.sim`) with `sim.paced = true`, the in-process MuJoCo cell paced
  to the wall clock, under the same client scheduling.

Each run is one `Loop.run` of a slow smooth trajectory: each upper arm a 1 − cos excursion of `AMPLITUDE_RAD`
from home and back (alternating signs), `CYCLE_S` period, from rest. The loop records through a
`throwctl.record.writer.Recorder` (`record=recorder.write`, as a Session does), `max_missed_streak` huge so a
stall does not end the measurement, its clock wrapped (`rtde_loop.LatenessTap`) to keep each cycle's lateness,
the client scheduled as rtde_loop's (SCHED_FIFO 50 on the second CPU, the driver's threads on the first, GIL
switch interval 0.5 ms).

Period error, as in rtde_loop: each cycle's `on_cycle` `perf_counter()` stamp minus its instant on the wall grid
g + k × 4 ms, g the grid through the earliest cycle (lower envelope; every error ≥ 0). When the emulator's cycle
thread is held past its next instant it pauses controller time and re-anchors (`drivers/delta/emulator/egm.py`,
counted as `stalls` in its stats line); from then on every cycle is that much behind the wall grid although the
loop is not late. The delta emulator keeps no log of those instants, so they are found from the samples: each
cycle also keeps the newest sample's controller time and the host time the driver read it; (read − controller
time) steps up by the pause for good, whatever the client's own lateness does (a late loop reads a newer
sample). A step of more than one period that holds for the next 10 cycles restarts the grid there
(`grid_reanchors`, `grid_reanchor_shifts_ms`; `emulator_stats.stalls` is the emulator's own count). Missed
cycles: error > one period on the wall grid, and the loop's own robot-clock `loop_missed_deadlines`;
`missed_share` is the larger over the cycles.

The emulator's own stats line (it prints one on exit: datagrams sent, its send offset from its 4 ms grid, its
period error, stalls, EgmSensor received / ignored / rejected, RWS requests) is kept raw and parsed
(`emulator_stats`; over the emulator's life: connect, the run, the stop). The driver's own counts
(`arm.stats`: received, stale, lost, undecodable, sent) are taken before and after the timed run. The EGM
error is also split where the driver read the cycle's sample (`sample_read_offset_ms`: the emulator's send
lateness, delivery and the wake-up; `read_to_stamp_us`: the cycle's work up to `on_cycle`).

CPU share over each timed run (utime + stime from /proc/<pid>/stat, share of one core): the emulator, this
client (loop, truth reader, recorder feeder) and the recorder's writer process. `platform_floor`: a loop that only
sleeps to the same 4 ms grid under the client's scheduling, for the same duration, judged the same way.

Targets (issue 17): egm p99 ≤ 1 ms and missed share ≤ 0.1 %.

    /work/venv/bin/python bench/egm_loop.py [--quick] [--no-realtime]
"""
from __future__ import annotations

import math
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _common as C  # noqa: E402
import rtde_loop as R  # noqa: E402  (its CpuMeter, LatenessTap, period stats, recorder helpers)
from delta_emulator import RWS_PORT, DeltaEmulator  # noqa: E402  (tests/integration, on rtde_loop's path)

import numpy as np  # noqa: E402

TARGET_P99_MS = 1.0
TARGET_MISSED_SHARE = 0.001
HOSTS = [f"127.0.0.{i}" for i in range(150, 170)]     # clear of the tests' .20–.65, .200–.240, .241, .250
EGM_PORT_BASE = 16510                                  # + the host's index, on 127.0.0.1 (--pc-host)
PC_HOST = "127.0.0.1"
AMPLITUDE_RAD = 0.1
CYCLE_S = 4.0
PAUSE_PERSIST = 10                                     # cycles a controller-clock step must hold to count


def delta_sampler(home):
    """(q, qd, qdd) at trajectory time t: each upper arm out and back from home (1 − cos), alternating signs."""
    home = np.asarray(home, float)
    w = 2 * math.pi / CYCLE_S
    amp = AMPLITUDE_RAD * np.array([(-1.0) ** i for i in range(home.size)])

    def sample(t: float):
        c, s = math.cos(w * t), math.sin(w * t)
        return ((home + 0.5 * amp * (1 - c)).tolist(), (0.5 * amp * w * s).tolist(),
                (0.5 * amp * w * w * c).tolist())
    return sample


# --------------------------------------------------------------------------------------------- the emulator
_NUM = r"([-+0-9.naif]+)"
_STATS = {
    "sent": rf"sent {_NUM} EgmRobot", "send_errors": rf"\({_NUM} send errors\)",
    "send_offset_p50_ms": rf"grid p50 {_NUM} ms", "send_offset_p99_ms": rf"grid p50 [^,]*? p99 {_NUM} ms",
    "send_offset_max_ms": rf"grid p50 [^,]*? max {_NUM} ms",
    "period_error_p50_ms": rf"period error p50 {_NUM} ms", "period_error_p99_ms": rf"period error p50 [^,]*? p99 {_NUM}",
    "stalls": rf", {_NUM} stalls", "stalled_ms": rf"stalls \({_NUM} ms\)",
    "sensor_received": rf"EgmSensor received {_NUM}", "sensor_ignored": rf"ignored {_NUM}",
    "sensor_rejected": rf"rejected {_NUM}", "rws_requests": rf"RWS requests {_NUM}",
}


def parse_stats(line: str | None) -> dict:
    """The emulator's exit line as numbers (None where a figure is not found), and the line itself."""
    if line is None:
        return {"line": None}
    out = {}
    for k, pat in _STATS.items():
        m = re.search(pat, line)
        try:
            v = float(m.group(1)) if m else None
        except ValueError:
            v = None
        out[k] = None if v is None or not math.isfinite(v) else (int(v) if v.is_integer() and "ms" not in k else v)
    out["line"] = line.removeprefix("emulator: ")
    return out


# --------------------------------------------------------------------------------------------- the runs
class Stamps(C.CycleStamps):
    """`on_cycle`: the host time each cycle ends its work, and (EGM) the newest sample's controller time and
    the host time the driver read it."""

    def __init__(self, duration: float, period: float, arm=None):
        super().__init__(duration, period)
        self.arm = arm
        self.sample_t = np.zeros_like(self.all)
        self.sample_wall = np.zeros_like(self.all)

    def __call__(self, _t: float) -> None:
        n = self.n
        self.all[n] = time.perf_counter()
        if self.arm is not None:
            s = self.arm.sample
            self.sample_t[n] = s.t
            self.sample_wall[n] = s.wall
        self.n = n + 1


def controller_pauses(stamps: Stamps, period: float) -> list[float]:
    """Host instants (stamps) at which the controller's clock fell behind the wall for good: (read time − controller
    time) of the newest sample stepped up by more than a period and stayed there for PAUSE_PERSIST cycles."""
    n = stamps.n
    if stamps.arm is None or n < 3:
        return []
    x = stamps.sample_wall[:n] - stamps.sample_t[:n]
    out, floor = [], x[:2].min()
    k = 2
    while k < n:
        if x[k] - floor > period and x[k:k + PAUSE_PERSIST].min() - floor > period:
            out.append(float(stamps.all[k]))
            floor = x[k:k + PAUSE_PERSIST].min()
            k += PAUSE_PERSIST
            continue
        floor = min(floor, x[k])
        k += 1
    return out


def read_split(stamps: Stamps, period: float, pauses) -> dict:
    """The period error split at the instant the driver read the cycle's sample (EGM only), on the same grid:
    `sample_read_offset_ms` = read time − grid instant (the emulator's send lateness, delivery and this client's
    wake-up), `read_to_stamp_us` = stamp − read time (the cycle's work up to `on_cycle`)."""
    n = stamps.n
    if n < 3:
        return {}
    s = stamps.all[:n]
    err, _ = R.grid_offsets(s, period, pauses)
    grid = s - err                                             # each cycle's grid instant
    read = stamps.sample_wall[:n]
    return {"sample_read_offset_ms": C.pct(read - grid, 1e3, 4), "read_to_stamp_us": C.pct(s - read, 1e6, 1)}


def timed_run(dev, recorder, sample, duration: float, limit: int, meter: R.CpuMeter, realtime,
              egm: bool) -> dict:
    from throwctl.control.loop import DeadlineMissed, Loop
    period = dev.arm.period_s
    stamp = Stamps(duration, period, dev.arm if egm else None)
    tap = R.LatenessTap(dev.clock, stamp.all.size)
    loop = Loop(dev.arm, dev.gripper, tap, record=recorder.write, max_missed_streak=10 ** 9, realtime=realtime)
    driver0 = dict(getattr(dev.arm, "stats", {}) or {})
    import gc
    gc.collect()
    res, error = None, None
    meter.start()
    try:
        res = loop.run(sample, duration, on_cycle=stamp, profile=True)
    except DeadlineMissed as e:
        error = str(e)
    finally:
        cpu = meter.stop()
        driver1 = dict(getattr(dev.arm, "stats", {}) or {})
        dev.arm.stop()
    out = {"cycles": stamp.n, "period_s": period}
    pauses = controller_pauses(stamp, period)
    out.update(R.period_stats(stamp.values, period, pauses))
    if egm:
        # the strict figure, with no re-anchoring at the controller's pauses
        out["error_ms_no_reanchor"] = R.period_stats(stamp.values, period).get("error_ms")
        out.update(read_split(stamp, period, pauses))
        out["driver_counts"] = {k: driver1.get(k, 0) - driver0.get(k, 0) for k in driver1}
        dt = np.diff(stamp.sample_t[:stamp.n])
        out["samples_skipped"] = int(np.sum(np.maximum(np.round(dt / period) - 1, 0)))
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
    loop_streak = R.longest_streak(tap.late[:tap.n] >= period - 1e-9)
    missed = max(out.get("missed_cycles", 0), loop_missed or 0)
    out["missed_share"] = round(missed / max(stamp.n, 1), 6)
    out["loop_longest_miss_streak"] = loop_streak
    out["session_streak_limit"] = limit
    out["session_would_stop"] = loop_streak >= limit
    return out


def egm_rig(emu: DeltaEmulator, realtime: bool):
    from throwctl.rig import load_rig, parse_rig
    data = load_rig(cell="delta").with_backend("egm", emu.host).model_dump()
    data["arm"] |= {"rws_port": RWS_PORT, "egm_listen": PC_HOST, "egm_port": emu.egm_port, "realtime": realtime}
    return parse_rig(data, "bench egm_loop")


def run_egm(tmp: str, duration: float, realtime: bool) -> dict:
    from drivers.registry import open_devices
    client_rt, emu_args = R.realtime_setup(realtime)
    emu = DeltaEmulator(*emu_args, addresses=[(h, EGM_PORT_BASE + i) for i, h in enumerate(HOSTS)], pc_host=PC_HOST)
    try:
        C.log(f"egm_loop: delta emulator on {emu.host}, EGM to {PC_HOST}:{emu.egm_port} (pid {emu.proc.pid})")
        rig = egm_rig(emu, realtime)
        home = list(rig.arm.home_q_rad)
        dev = open_devices(rig.device_set())
        try:
            q0 = np.asarray(dev.arm.state().q)
            if np.max(np.abs(q0 - home)) > 1e-3:
                C.log("egm_loop: moving home first (not timed)")
                dev.arm.move_to(home)
            recorder = R.recorder_for(tmp, "egm", dev.backends)
            try:
                meter = R.CpuMeter({"emulator": emu.proc.pid, "client": os.getpid(), "writer": recorder._proc.pid})
                C.log(f"egm_loop: egm, {duration} s at {1 / rig.arm.period_s:.0f} Hz, recording on")
                out = timed_run(dev, recorder, delta_sampler(home), duration, rig.arm.missed_deadline_streak,
                                meter, client_rt, egm=True)
            finally:
                rec = R.close_recorder(recorder)
            updates = dev.truth.updates
        finally:
            dev.close()
    finally:
        emu.stop()
    out["recorder"] = rec
    out["truth_updates"] = updates
    out["emulator"] = {"host": emu.host, "egm_port": emu.egm_port, "args": emu.args,
                       "scheduling": next((x.split("scheduling: ", 1)[1] for x in emu.lines
                                           if "scheduling: " in x), "normal scheduling"),
                       "errors": [x for x in emu.lines if "Traceback" in x or "Error" in x][:5]}
    out["emulator_stats"] = parse_stats(emu.stats_line)
    return out


def run_sim(tmp: str, duration: float, realtime: bool) -> dict:
    from drivers.registry import open_devices
    from throwctl.rig import load_rig
    base = load_rig(cell="delta")
    rig = base.model_copy(update={"sim": base.sim.model_copy(update={"paced": True}),
                                  "arm": base.arm.model_copy(update={"realtime": realtime})})
    dev = open_devices(rig.device_set())
    try:
        recorder = R.recorder_for(tmp, "sim", dev.backends)
        try:
            meter = R.CpuMeter({"client": os.getpid(), "writer": recorder._proc.pid})
            C.log(f"egm_loop: delta.sim (paced), {duration} s, recording on")
            out = timed_run(dev, recorder, delta_sampler(rig.arm.home_q_rad), duration,
                            rig.arm.missed_deadline_streak, meter, R.realtime_setup(realtime)[0], egm=False)
        finally:
            rec = R.close_recorder(recorder)
    finally:
        dev.close()
    out["recorder"] = rec
    return out


def _version(pkg):
    import importlib.metadata as md
    try:
        return md.version(pkg)
    except md.PackageNotFoundError:
        return None


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--no-realtime", action="store_true",
                   help="normal scheduling for the client and the emulator (for comparison)")
    a = p.parse_args()
    C.claim_stdout()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))     # unwind: the finally blocks stop the emulator
    t0 = os.times()
    duration = 3.0 if a.quick else 30.0
    realtime = not a.no_realtime
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        egm = run_egm(tmp, duration, realtime)
        sim = run_sim(tmp, duration, realtime)
    C.log(f"egm_loop: platform floor (sleep only, the client's scheduling), {duration} s")
    stamps = C.sleep_only_stamps(duration, egm["period_s"], R.realtime_setup(realtime)[0])
    floor, n_floor = R.period_stats(stamps, egm["period_s"]), stamps.size

    def p99(x):
        return (x.get("error_ms") or {}).get("p99")
    e99, s99 = p99(egm), p99(sim)
    ratio = round(e99 / s99, 2) if e99 is not None and s99 else None
    e = egm.get("error_ms") or {}
    meets = (e99 is not None and e99 <= TARGET_P99_MS and egm["missed_share"] <= TARGET_MISSED_SHARE
             and egm["deadline_missed_error"] is None)
    st = egm["emulator_stats"]
    out = C.result(
        "egm_loop", a.quick,
        duration_s=duration, rate_hz=round(1 / egm["period_s"]), cycles=egm["cycles"],
        p50_ms=e.get("p50"), p99_ms=e99, max_ms=e.get("max"),
        missed_cycles=egm.get("missed_cycles"), loop_missed_deadlines=egm["loop_missed_deadlines"],
        loop_max_late_ms=egm["loop_max_late_ms"], missed_share=egm["missed_share"],
        session_would_stop=egm["session_would_stop"],
        emulator_stalls=st.get("stalls"), emulator_stats_line=st.get("line"),
        sim_p99_ms=s99, p99_ratio_egm_over_sim=ratio,
        platform_floor_p99_ms=p99(floor), platform_floor_missed_share=round(floor["missed_cycles"] / n_floor, 5),
        platform_floor=floor,
        cpu_core_share={"emulator": egm["cpu"].get("emulator_core_share"),
                        "client": egm["cpu"].get("client_core_share"),
                        "writer": egm["cpu"].get("writer_core_share"),
                        "sim_client": sim["cpu"].get("client_core_share"),
                        "sim_writer": sim["cpu"].get("writer_core_share")},
        realtime={"client": egm.get("realtime"), "emulator": egm["emulator"]["scheduling"],
                  "sim_client": sim.get("realtime")},
        egm=egm, sim_paced=sim,
        abb_robot_client=_version("abb-robot-client"), gil_switch_interval_s=sys.getswitchinterval(),
        target_p99_ms=TARGET_P99_MS, target_missed_share=TARGET_MISSED_SHARE, meets_target=meets,
        trajectory=f"each upper arm {AMPLITUDE_RAD} rad out and back from home (alternating signs), 1-cos, "
                   f"{CYCLE_S} s period")
    C.exclude_children(out, t0)     # the emulator and the writers are our children, not "other processes"
    C.emit(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
