"""`throwctl view --save` (our MCAP → Rerun mapping) beside `rerun mcap convert` (Rerun's own), same file.

Workload (fixed, built from the built-in rig, no randomness beyond a seeded image noise): a `duration` s session
written through the real `Recorder` (with the arm model, so the writer derives `/tf` at 50 Hz):

* `/arm/joint_state/commanded` and `/arm/joint_state/measured` at 500 Hz: throws planned by the real `Planner`
  one after another (each from where the last one ended, back home when a plan is refused), sampled at 2 ms;
  measured = commanded 34 ms later (the servo lag) plus 0.1 mrad of seeded noise; held between throws;
* 1280×720 JPEG frames (quality 90, ~105 KB each: a noisy textured floor, the target disc, the ball) at
  30 Hz on `/camera/landing/image`, roles reference/after per throw; 32 distinct frames (each with its own noise,
  so the MCAP's zstd cannot fold similar frames together) reused cyclically;
* per throw: `/throw/plan` (the real plan dict), gripper close/open, `/gripper/release`, `/projectile/pose` at
  500 Hz over the predicted drag-free flight, a calibration, a detection (pixel, world point), `/throw/result`,
  `/loop/stats`, a few `/log` lines.

Timed (wall, after one untimed warm-up of each, then 3 rounds alternating the two so machine load hits both):
`throwctl.view.view(path, save=out)` in this process (reading and decoding the MCAP, mapping, encoding and
writing the .rrd) and the real `rerun_cli/rerun mcap convert path -o out` binary as a subprocess. `view_s` and
`native_convert_s` are the medians, `ratio` = view_s / native_convert_s; CPU seconds (this process /
the converter process) are reported beside them.

    /work/venv/bin/python bench/view_convert.py [--quick]
"""
from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_RATIO = 3.0
RATE_HZ = 500
CAMERA_HZ = 30
SERVO_LAG_S = 0.034
THROW_PERIOD_S = 4.0
ROUNDS = 3


def _frames(n: int, seed: int = 0) -> list[bytes]:
    """`n` 1280×720 JPEGs of a textured floor with the target disc and the ball at different places."""
    import cv2
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        img = np.full((720, 1280, 3), 120, np.uint8)
        img += rng.integers(0, 24, img.shape, dtype=np.uint8)             # floor texture + sensor noise, per frame
        img = cv2.GaussianBlur(img, (3, 3), 0)
        cv2.circle(img, (640, 360), 180, (40, 40, 200), -1)
        for x, y in ((340, 120), (940, 120), (340, 600), (940, 600)):       # marker squares
            cv2.rectangle(img, (x - 50, y - 50), (x + 50, y + 50), (0, 0, 0), -1)
            cv2.rectangle(img, (x - 25, y - 25), (x + 10, y + 10), (255, 255, 255), -1)
        a = 2 * math.pi * i / n
        cv2.circle(img, (int(640 + 300 * math.cos(a)), int(360 + 200 * math.sin(a))), 18, (230, 230, 230), -1)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        out.append(buf.tobytes())
    return out


def make_session(path: Path, duration_s: float = 60.0) -> dict:
    """Write the bench session to `path` through the real Recorder; returns its RecordStats as a dict."""
    from drivers.base import Intrinsics
    from throwctl.perception.messages import IMAGE_TOPIC
    from throwctl.plan.throw import PlanRefused
    from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC
    from drivers.ur5e.model import ur5e
    from throwctl.record.writer import Recorder
    from throwctl.rig import Rig
    from throwctl.execute import target_from
    from throwctl.plan.planner import planner_for

    rig = Rig()
    planner = planner_for(rig)
    home = np.array(rig.arm.home_q_rad)
    targets = [t for t in C.throw_targets(40) if not t[2]]                   # floor bins
    rng = np.random.default_rng(0)
    jpegs = _frames(32)
    intr = Intrinsics.from_fov(1280, 720, 45.0)
    cam_pose = {"rotation": [[0.0, -1.0, 0.0], [-0.768, 0.0, 0.640], [-0.640, 0.0, -0.768]],
                "translation": [1.7, -1.0, 1.2]}
    period = 1.0 / RATE_HZ
    n_cycles = int(round(duration_s * RATE_HZ))
    n_throw = int(duration_s // THROW_PERIOD_S)
    rec = Recorder(path, {"session": {"verb": "bench", "rig": rig.name, "clock": "sim"}},
                   attachments={"rig.toml": rig.to_toml().encode()},
                   robot=ur5e(rig.arm.base_position_m, rig.arm.tool_length_m))
    # the commanded joint trajectory of the whole session, and the throw events on it
    cmd_q = np.tile(home, (n_cycles, 1))
    cmd_qd = np.zeros_like(cmd_q)
    cmd_qdd = np.zeros_like(cmd_q)
    events: list[tuple[float, str, dict]] = []
    q_now = home.copy()
    for k in range(n_throw):
        t0 = k * THROW_PERIOD_S + 0.1
        pos, nrm, _ = targets[k % len(targets)]
        target = target_from(rig, pos, nrm)
        try:
            plan = planner.plan(target, q_now)
        except PlanRefused:
            q_now = home.copy()
            plan = planner.plan(target, q_now)
        traj = plan.trajectory
        i0 = int(round(t0 / period))
        i1 = min(n_cycles, i0 + int(math.ceil(traj.duration / period)) + 1)
        ts = (np.arange(i0, i1) - i0) * period
        for i, tt in zip(range(i0, i1), ts):
            q, qd, qdd = traj.sample(float(tt))
            cmd_q[i], cmd_qd[i], cmd_qdd[i] = q, qd, qdd
        q_now = np.array(traj.sample(traj.duration)[0])
        cmd_q[i1:] = q_now
        pd = plan.to_dict()
        t_open = t0 + plan.t_release_command
        t_rel = t0 + plan.t_release_measured
        events.append((t0, "/throw/plan", {"throw": k, "plan": pd}))
        events.append((t0 + 0.001, "/gripper/command", {"throw": k, "command": "close"}))
        events.append((t0 + 0.002, "/log", {"level": "info", "text": f"throw {k}: target {pos}"}))
        events.append((t_open, "/gripper/command", {"throw": k, "command": "open"}))
        events.append((t_rel, "/gripper/release", {"throw": k, "source": "sim_truth"}))
        p0, v0 = np.array(pd["release"]["position"]), np.array(pd["release"]["velocity"])
        for j in range(int(plan.flight_time_s * RATE_HZ)):
            s = j * period
            p = p0 + v0 * s + 0.5 * np.array([0.0, 0.0, -9.81]) * s * s
            events.append((t_rel + s, "/projectile/pose", {"throw": k, "position": p.tolist(),
                                                            "orientation_wxyz": [1.0, 0.0, 0.0, 0.0]}))
        t_land = t_rel + plan.flight_time_s
        landing = list(pd["predicted_landing"])
        t_det = t_land + 0.3
        cal = {"intrinsics": intr.to_dict(), "camera_pose_world": cam_pose, "t": t0}
        events.append((t0 + 0.003, CALIBRATION_TOPIC, {"throw": k, "calibration": cal}))
        det = {"found": True, "reason": None, "point_world": landing, "pixel": [640.0 + 10 * k, 360.0],
               "confidence": 0.98, "t": t_det}
        events.append((t_det, DETECTION_TOPIC, {"throw": k, "detection": det, "truth": landing, "error_m": 0.001}))
        events.append((t_det + 0.001, "/throw/result", {"throw": k, "result": {
            "throw": k, "target": list(pos), "landing": landing, "landing_source": "kinect.sim",
            "landing_truth": landing, "landing_camera": landing, "camera": det, "error_m": 0.002, "hit": True,
            "predicted_landing": landing, "release": {"planned_t": t_rel, "commanded_t": t_open,
                                                       "actual_t": t_rel}}}))
        events.append((t_det + 0.002, "/loop/stats", {"throw": k, "cycles": i1 - i0, "missed_deadlines": 0,
                                                       "max_late_s": 0.0}))
        events.append((t_det + 0.003, "/log", {"level": "info", "text": f"throw {k}: landed at {landing}"}))
    for i in range(int(duration_s * CAMERA_HZ)):
        t = i / CAMERA_HZ
        k = min(int(t // THROW_PERIOD_S), max(n_throw - 1, 0))
        role = "reference" if (t % THROW_PERIOD_S) < 1.0 else "after"
        events.append((t, IMAGE_TOPIC, {"frame_id": "landing_cam", "data": jpegs[i % len(jpegs)],
                                        "format": "jpeg", "throw": k, "role": role, "index": i}))
    events.sort(key=lambda e: e[0])
    lag = int(round(SERVO_LAG_S / period))
    ev = 0
    try:
        for i in range(n_cycles):
            t = i * period
            while ev < len(events) and events[ev][0] <= t:
                te, topic, msg = events[ev]
                rec.write(topic, te, {**msg, "t": te})
                ev += 1
            j = max(i - lag, 0)
            noise = rng.normal(0.0, 1e-4, 6)
            rec.write("/arm/joint_state/commanded", t, {"t": t, "q": cmd_q[i].tolist(), "qd": cmd_qd[i].tolist(),
                                                        "qdd": cmd_qdd[i].tolist()})
            rec.write("/arm/joint_state/measured", t, {"t": t, "q": (cmd_q[j] + noise).tolist(),
                                                       "qd": cmd_qd[j].tolist()})
            if i % RATE_HZ == RATE_HZ - 1:
                rec.flush(wait=True, timeout=30.0)                              # bound the queue's memory
        for te, topic, msg in events[ev:]:
            rec.write(topic, te, {**msg, "t": te})
    finally:
        stats = rec.close()
    return {"messages": stats.total, "per_topic": stats.messages, "dropped": stats.dropped_total,
            "bytes": stats.bytes}


def native_binary() -> str:
    import rerun_cli
    return str(Path(rerun_cli.__file__).resolve().parent / "rerun")


def time_native(mcap: Path, out: Path) -> tuple[float, float]:
    """(wall s, CPU s of the converter process) for `rerun mcap convert mcap -o out`."""
    import resource
    if out.exists():
        out.unlink()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([native_binary(), "mcap", "convert", str(mcap), "-o", str(out)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def time_view(mcap: Path, out: Path):
    """(wall s, CPU s of this process, ViewReport) for `view(mcap, save=out)`."""
    from throwctl.view import view
    if out.exists():
        out.unlink()
    c0, t0 = time.process_time(), time.perf_counter()
    report = view(mcap, save=out)
    return time.perf_counter() - t0, time.process_time() - c0, report


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    duration = 10.0 if a.quick else 60.0
    rounds = 1 if a.quick else ROUNDS
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        tmp = Path(tmp)
        mcap = tmp / "session.mcap"
        t0 = time.perf_counter()
        stats = make_session(mcap, duration)
        C.log(f"session: {stats['messages']} messages, {stats['bytes'] / 1e6:.1f} MB in "
              f"{time.perf_counter() - t0:.1f} s")
        time_view(mcap, tmp / "view.rrd")                                      # warm-up: page cache, imports
        time_native(mcap, tmp / "native.rrd")
        view_wall, view_cpu, native_wall, native_cpu = [], [], [], []
        for i in range(rounds):                                                # alternate, so load hits both
            w, c, report = time_view(mcap, tmp / "view.rrd")
            view_wall.append(w)
            view_cpu.append(c)
            w, c = time_native(mcap, tmp / "native.rrd")
            native_wall.append(w)
            native_cpu.append(c)
            C.log(f"round {i}: view {view_wall[-1]:.2f} s ({view_cpu[-1]:.2f} s CPU), native "
                  f"{native_wall[-1]:.2f} s ({native_cpu[-1]:.2f} s CPU)")
        view_s, native_s = float(np.median(view_wall)), float(np.median(native_wall))
        ratio = view_s / native_s
        C.emit(C.result(
            "view_convert", a.quick, messages=stats["messages"], duration_s=duration,
            view_s=round(view_s, 3), native_convert_s=round(native_s, 3), ratio=round(ratio, 2),
            target_ratio=TARGET_RATIO, ok=ratio <= TARGET_RATIO, meets_target=ratio <= TARGET_RATIO,
            rounds=rounds, view_wall_s=[round(x, 3) for x in view_wall],
            native_wall_s=[round(x, 3) for x in native_wall],
            cpu_s={"view": round(float(np.median(view_cpu)), 3), "native": round(float(np.median(native_cpu)), 3)},
            cpu_ratio=round(float(np.median(view_cpu)) / max(float(np.median(native_cpu)), 1e-9), 2),
            mcap_mb=round(stats["bytes"] / 1e6, 1), dropped=stats["dropped"],
            view_rrd_mb=round((tmp / "view.rrd").stat().st_size / 1e6, 1),
            native_rrd_mb=round((tmp / "native.rrd").stat().st_size / 1e6, 1),
            view_rows=sum(report.rows.values()), view_robot=report.robot, per_topic=stats["per_topic"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
