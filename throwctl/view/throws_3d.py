"""The throws in the cell, per throw k under /world/throws/k: the plan (target disc, release point and velocity,
predicted landing), the object in flight and its trajectory, and the landings (the sim's truth, the camera's)."""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from throwctl.record.topics import DETECTION_TOPIC
from throwctl.view.send import Send, throw_colors, timelines
from throwctl.view.session_data import SessionData, Throw

ARROW_S = 0.2                # the release-velocity arrow shows 0.2 s of flight


def _z_to(normal) -> list[float]:
    """Quaternion xyzw turning +z onto `normal`."""
    n = np.asarray(normal, float)
    n = n / (np.linalg.norm(n) or 1.0)
    c = float(n[2])
    if c < -1 + 1e-12:
        return [1.0, 0.0, 0.0, 0.0]
    axis = np.cross([0.0, 0.0, 1.0], n)
    w = math.sqrt((1 + c) / 2)
    s = 1 / (2 * w)
    return [float(axis[0] * s), float(axis[1] * s), float(axis[2] * s), w]


def _one(d: SessionData, th: Throw, t: float) -> dict[str, np.ndarray]:
    """The timelines of a single row of throw `th` at `t`."""
    return timelines(d, np.array([t]), np.array([th.index]), per_throw=True)


def throws_3d(d: SessionData) -> list[Send]:
    """/world/throws/k/target, release/point|velocity, predicted_landing, ball, trajectory, landing/truth|camera."""
    import rerun as rr

    out: list[Send] = []
    ball_r = float(d.rig.get("projectile", {}).get("radius_m", 0.033))
    poses: dict[int, list[dict]] = defaultdict(list)
    for m in d.messages.get("/projectile/pose", []):
        poses[m["throw"]].append(m)
    detections = {m["throw"]: m for m in d.messages.get(DETECTION_TOPIC, [])}
    for th, rgb in zip(d.throws, throw_colors(len(d.throws))):
        base = f"/world/throws/{th.index}"
        label = f"throw {th.index}"
        p = th.plan
        if p is not None:
            tp = th.plan_t
            tg = p.get("target") or {}
            if "position" in tg:
                r = float(tg.get("radius", 0.15))
                out.append(Send(f"{base}/target", rr.Ellipsoids3D.columns(
                    centers=[tg["position"]], half_sizes=[[r, r, 0.004]],
                    quaternions=[_z_to(tg.get("normal", (0, 0, 1)))], colors=[(*rgb, 110)], fill_mode=["solid"],
                    labels=[f"target {th.index}"]), _one(d, th, tp)))
            rel = p.get("release") or {}
            if "position" in rel:
                out.append(Send(f"{base}/release/point", rr.Points3D.columns(
                    positions=[rel["position"]], radii=[0.025], colors=[rgb]), _one(d, th, tp)))
                if "velocity" in rel:
                    v = np.asarray(rel["velocity"], float)
                    text = f"{np.linalg.norm(v):.2f} m/s"
                    if isinstance(rel.get("elevation_deg"), (int, float)):
                        text += f" at {rel['elevation_deg']:.0f}°"
                    out.append(Send(f"{base}/release/velocity", rr.Arrows3D.columns(
                        origins=[rel["position"]], vectors=[(v * ARROW_S).tolist()], colors=[rgb], radii=[0.008],
                        labels=[text]), _one(d, th, tp)))
            if p.get("predicted_landing") is not None:
                out.append(Send(f"{base}/predicted_landing", rr.Points3D.columns(
                    positions=[p["predicted_landing"]], radii=[0.015], colors=[(255, 255, 255)],
                    labels=["predicted"]), _one(d, th, tp)))
        ps = poses.get(th.index, [])
        if ps:
            t = np.fromiter((m["t"] for m in ps), float, len(ps))
            xyz = np.array([m["position"] for m in ps], float)
            out.append(Send(f"{base}/ball", static=rr.Points3D.from_fields(radii=ball_r, colors=[rgb])))
            out.append(Send(f"{base}/ball", rr.Points3D.columns(positions=xyz),
                            timelines(d, t, np.full(t.size, th.index), per_throw=True)))
            out.append(Send(f"{base}/trajectory", rr.LineStrips3D.columns(
                strips=[xyz], colors=[rgb], radii=[0.006], labels=[label]), _one(d, th, float(t[-1]))))
        det_msg = detections.get(th.index)
        res = th.result or {}
        truth = res.get("landing_truth")
        t_truth = None
        if truth is not None:
            t_truth = _result_t(d, th)
        elif det_msg is not None and det_msg.get("truth") is not None:
            truth, t_truth = det_msg["truth"], float(det_msg["t"])
        if truth is not None:
            out.append(Send(f"{base}/landing/truth", rr.Points3D.columns(
                positions=[truth], radii=[0.02], colors=[(40, 220, 80)], labels=["truth"]), _one(d, th, t_truth)))
        cam_point, t_cam = None, None
        if det_msg is not None:
            det = det_msg.get("detection") or {}
            if det.get("found") and det.get("point_world") is not None:
                cam_point, t_cam = det["point_world"], float(det_msg["t"])
        elif res.get("landing_camera") is not None:
            cam_point, t_cam = res["landing_camera"], _result_t(d, th)
        if cam_point is not None:
            err = res.get("error_m")
            text = "camera" if not isinstance(err, (int, float)) else f"camera: {err * 1e3:.1f} mm from target"
            out.append(Send(f"{base}/landing/camera", rr.Points3D.columns(
                positions=[cam_point], radii=[0.02], colors=[(230, 60, 200)], labels=[text]), _one(d, th, t_cam)))
    return out


def _result_t(d: SessionData, th: Throw) -> float:
    """When the throw's result was logged (its first message else)."""
    for m in d.messages.get("/throw/result", []):
        if m["throw"] == th.index:
            return float(m["t"])
    return th.start
