"""Landing detection per 1280×720 frame on the simulated landing camera, rendering excluded (reported apart).

Workload (fixed, seed 0): the built-in cell; the target placed at three floor bins (1.2 m ahead, 1.7 m at
+0.5 m, 2.2 m at −30°) and two wall-board spots (x = 1.7 m, normal (−1, 0, 0)); per placement one reference frame
(ball in the gripper) and `landings` landings at seeded random spots within 0.3 m of the centre (dropped 2 cm on
a bin; thrown at 2.5 m/s onto the sticky board), three after-frames each, 50 ms of sim time apart. All frames are
rendered first (`SimCamera.capture`, colour + depth, timed separately); then the detection is timed over the
stored frames for `rounds` rounds:

* `per_frame_ms`: `LandingDetector.observe(frame)` — difference, threshold, morphology, components, candidate
  refinement and plane mapping for one after-frame (the figure judged against the target);
* `reference_ms`: building the detector from the reference frame (crop, log image, watched-area mask);
* `decide_ms`: `LandingDetector.decide` (stability check, confidence, world point);
* `calibration_ms`: `calibrate(reference)` (ArUco detection + homography + solvePnP), once per placement;
* `per_throw_ms`: reference + 3 frames + decide, the detector's share of one throw.

Accuracy of the same detections against the sim truth (|camera − truth| in the target plane, misses) is reported
too. `render_ms` is the wall time of the MuJoCo render alone, `capture_ms` the whole `capture()` (render,
kinematics, colour/depth conversion); `capture_no_depth_ms` the same without depth.

With `--thrown N` it measures instead the figure of landings *thrown* at floor bins that do not hold the ball
(`sticky = false`: it hops and rolls on): N throws each at the three floor bins above and one 1.5 m out at
−0.2 m, through `Session.throw` (plan, loop, release, MuJoCo's flight and bounce, recording on), once with the
burst round the predicted touch-down (the rig's default, `[camera] burst_frames`) and once without it
(`burst_frames = 0`: today's frames after the landing, where the ball lies still). Per mode: camera vs the
simulation's touch-down (mean, max, unseen, how each was seen), the wall time of a throw and the frames
rendered per throw; `burst_extra_ms` is the difference of the mean wall times. Prints one line,
`landing_burst`.

    /work/venv/bin/python bench/landing_detect.py [--quick] [--thrown N]
"""
from __future__ import annotations

import gc
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_P99_MS = 5.0
PLACEMENTS = [
    ((1.2, 0.0, 0.0), (0.0, 0.0, 1.0), False),
    ((1.7, 0.5, 0.0), (0.0, 0.0, 1.0), False),
    ((2.2 * math.cos(math.radians(-30)), 2.2 * math.sin(math.radians(-30)), 0.0), (0.0, 0.0, 1.0), False),
    ((1.7, 0.0, 0.75), (-1.0, 0.0, 0.0), True),
    ((1.7, 0.3, 0.9), (-1.0, 0.0, 0.0), True),
]


def _launch(world, position, velocity=(0.0, 0.0, 0.0)):
    world.launch_projectile(position, velocity)
    assert not world.holding


THROWN_BINS = [p for p, _n, sticky in PLACEMENTS if not sticky] + [(1.5, -0.2, 0.0)]


def thrown(a) -> int:
    """The `--thrown` figure: camera vs touch-down on non-sticky bins, with and without the burst."""
    import tempfile

    from throwctl.execute import target_from
    from throwctl.rig import load_rig
    from throwctl.session import Session

    base = load_rig()
    rigs = {"burst": base, "rest": base.model_copy(update={"camera": base.camera.model_copy(
        update={"burst_frames": 0})})}
    rows = {mode: {"errors": [], "unseen": 0, "seen": {}, "wall": [], "frames": [], "capture": [], "detect": []}
            for mode in rigs}
    with tempfile.TemporaryDirectory() as out:
        # both modes in one process, throw by throw in turn, so that a change in the machine's load hits both
        sessions = {mode: Session(rig, out_dir=out, verb="bench", seed=0) for mode, rig in rigs.items()}
        try:
            for k in range(a.thrown):
                for position in THROWN_BINS:
                    for mode, s in sessions.items():
                        row, cam = rows[mode], s.devices.camera
                        target = target_from(rigs[mode], position, (0.0, 0.0, 1.0), sticky=False)
                        n0, t0 = len(cam.capture_s), time.perf_counter()
                        r = s.throw(target)
                        row["wall"].append(time.perf_counter() - t0)
                        row["frames"].append(len(cam.capture_s) - n0)
                        row["capture"].append(sum(cam.capture_s[n0:]))
                        timing = r.camera["timing_ms"]
                        row["detect"].append(1e-3 * (sum(timing.get("per_frame_ms", [])) + timing.get("fit_ms", 0.0)))
                        if r.landing_camera is None or r.landing_truth is None:
                            row["unseen"] += 1
                            continue
                        row["seen"][r.camera["method"]] = row["seen"].get(r.camera["method"], 0) + 1
                        row["errors"].append(float(np.linalg.norm(r.landing_camera - r.landing_truth)))
        finally:
            for s in sessions.values():
                s.close()
    summary = {}
    for mode, row in rows.items():
        e = np.array(row["errors"])
        summary[mode] = {"burst_frames": rigs[mode].camera.burst_frames, "throws": len(row["wall"]),
                         "seen": row["seen"], "unseen": row["unseen"],
                         "mean_mm": round(float(e.mean()) * 1e3, 3) if e.size else None,
                         "max_mm": round(float(e.max()) * 1e3, 3) if e.size else None,
                         "wall_ms": C.pct(row["wall"], 1e3, 1),
                         "mean_wall_ms": round(1e3 * float(np.mean(row["wall"])), 1),
                         "frames_per_throw": round(float(np.mean(row["frames"])), 2),
                         "capture_ms_per_throw": round(1e3 * float(np.mean(row["capture"])), 1),
                         "detect_ms_per_throw": round(1e3 * float(np.mean(row["detect"])), 1)}
        C.log(f"landing_burst {mode}: {summary[mode]}")
    b, r0 = summary["burst"], summary["rest"]
    C.emit(C.result("landing_burst", a.quick, bins=[list(p) for p in THROWN_BINS], frame_size=[1280, 720],
                    depth=base.camera.depth, burst_fps=base.camera.burst_rate, modes=summary,
                    burst_extra_ms=round(b["mean_wall_ms"] - r0["mean_wall_ms"], 1),
                    burst_extra_capture_ms=round(b["capture_ms_per_throw"] - r0["capture_ms_per_throw"], 1),
                    target_mean_mm=5.0,
                    meets_target=b["mean_mm"] is not None and b["mean_mm"] <= 5.0 and not b["unseen"]))
    return 0


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--thrown", type=int, default=0, metavar="N",
                   help="instead: N throws at each non-sticky floor bin, with the burst and without")
    a = p.parse_args()
    C.claim_stdout()
    if a.thrown:
        return thrown(a)
    from drivers.registry import open_devices
    from drivers.sim.camera import SimCamera
    from throwctl.perception.calibration import calibrate
    from throwctl.perception.landing import LandingDetector, TargetPlane, plane_axes
    from throwctl.rig import Rig

    rig = Rig()
    radius = rig.projectile.radius_m
    placements = PLACEMENTS[::2] if a.quick else PLACEMENTS
    landings = 2 if a.quick else 6
    rounds = 3 if a.quick else 15
    rng = np.random.default_rng(0)
    dev = open_devices(rig.device_set())
    world = dev.truth
    cam = SimCamera(world, depth=True)
    cam.capture()                                       # GL context and first-render warm-up, not counted
    cam.render_s.clear()
    capture_s, scenes = [], []
    C.log(f"landing_detect: rendering {len(placements)} placements × (1 + {landings} × 3) frames")
    for position, normal, sticky in placements:
        world.set_target(position, normal, 0.15, sticky)
        world.attach_projectile()
        tp = TargetPlane(np.array(position), np.array(normal), 0.15)
        rot = plane_axes(normal)
        t0 = time.perf_counter()
        ref = cam.capture()
        capture_s.append(time.perf_counter() - t0)
        shots = []
        for _ in range(landings):
            r, ang = 0.3 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            p = tp.position + rot[:, :2] @ np.array([r * math.cos(ang), r * math.sin(ang)])
            if sticky:
                _launch(world, p + tp.normal * 0.25 + rot[:, 0] * 0.03, -2.5 * tp.normal)
            else:
                _launch(world, p + tp.normal * (radius + 0.02), (0.0, 0.0, 0.0))
            t_end = world.time + 1.0
            while world.landing is None and world.time < t_end:
                world.step_until(world.time + 0.01)
            truth = None if world.landing is None else world.landing.point.copy()
            world.step_until(world.time + (0.1 if sticky else 0.35))
            frames = []
            for k in range(3):
                if k:
                    world.step_until(world.time + 0.05)
                t0 = time.perf_counter()
                frames.append(cam.capture())
                capture_s.append(time.perf_counter() - t0)
            shots.append((frames, truth))
        scenes.append((ref, tp, shots))
    render_s = list(cam.render_s)
    cam.has_depth = False
    no_depth = []
    for _ in range(3 if a.quick else 8):
        t0 = time.perf_counter()
        cam.capture()
        no_depth.append(time.perf_counter() - t0)
    cam.disconnect()
    dev.close()

    # accuracy (once) and calibration timing
    cals, cal_ms, errors, misses, reprojection = [], [], [], 0, []
    for ref, tp, shots in scenes:
        t0 = time.perf_counter()
        cal = calibrate(ref, cam.intrinsics)
        cal_ms.append((time.perf_counter() - t0) * 1e3)
        cals.append(cal)
        reprojection.append(cal.reprojection_rms_px)
        for frames, truth in shots:
            det = LandingDetector(ref.color, cal, object_radius=radius)
            for f in frames:
                det.observe(f)
            res = det.decide(tp)
            if not res.found or truth is None:
                misses += 1
            else:
                errors.append(float(np.linalg.norm(res.point_world - truth)))

    # timing rounds over the stored frames
    gc.collect()
    per_frame, ref_ms, decide_ms, throw_ms = [], [], [], []
    clock = time.perf_counter_ns
    C.log(f"landing_detect: timing {rounds} rounds over {sum(len(s[2]) * 3 for s in scenes)} frames")
    for _ in range(rounds):
        for (ref, tp, shots), cal in zip(scenes, cals):
            for frames, _truth in shots:
                t_start = clock()
                det = LandingDetector(ref.color, cal, object_radius=radius)
                t1 = clock()
                ref_ms.append((t1 - t_start) * 1e-6)
                for f in frames:
                    t0 = clock()
                    det.observe(f)
                    per_frame.append((clock() - t0) * 1e-6)
                t0 = clock()
                det.decide(tp)
                t_end = clock()
                decide_ms.append((t_end - t0) * 1e-6)
                throw_ms.append((t_end - t_start) * 1e-6)
    pf = C.pct(per_frame, 1.0, 3)
    e = np.array(errors) if errors else np.array([np.nan])
    C.emit(C.result(
        "landing_detect", a.quick, frame_size=[1280, 720], placements=len(scenes), landings=len(errors) + misses,
        frames_timed=len(per_frame), rounds=rounds,
        per_frame_ms=pf, p99_ms=pf["p99"], median_ms=pf["p50"],
        reference_ms=C.pct(ref_ms, 1.0, 3), decide_ms=C.pct(decide_ms, 1.0, 4),
        per_throw_ms=C.pct(throw_ms, 1.0, 3), calibration_ms=C.pct(cal_ms, 1.0, 3),
        calibration_rms_px=C.pct(reprojection, 1.0, 4),
        render_ms=C.pct(render_s, 1e3, 1), capture_ms=C.pct(capture_s, 1e3, 1),
        capture_no_depth_ms=C.pct(no_depth, 1e3, 1),
        accuracy={"mean_mm": round(float(np.nanmean(e)) * 1e3, 3), "max_mm": round(float(np.nanmax(e)) * 1e3, 3),
                  "missed": misses},
        target_p99_ms=TARGET_P99_MS, meets_target=pf["p99"] <= TARGET_P99_MS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
