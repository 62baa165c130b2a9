"""The landing camera: its pose and pinhole from the calibration, every recorded frame, and the detected landing
pixel on the image from the detection until the next throw's first frame."""
from __future__ import annotations

import numpy as np

from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_TOPIC
from throwctl.view.send import Send, send_rows, timelines
from throwctl.view.session_data import SessionData

_MEDIA = {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}


def camera(d: SessionData) -> list[Send]:
    """/world/camera (Transform3D + Pinhole), /world/camera/image, /world/camera/image/landing."""
    import rerun as rr

    from throwctl.record.codecs import quaternion_xyzw

    out: list[Send] = []
    cals = [m for m in d.messages.get(CALIBRATION_TOPIC, []) if isinstance(m.get("calibration"), dict)]
    posed = [m for m in cals if m["calibration"].get("camera_pose_world") and m["calibration"].get("intrinsics")]
    if posed:
        tr, qu, pin = [], [], []
        for m in posed:
            c = m["calibration"]
            pose, intr = c["camera_pose_world"], c["intrinsics"]
            tr.append(pose["translation"])
            qu.append(quaternion_xyzw(np.asarray(pose["rotation"], float)))
            pin.append(intr)
        t = [float(m["t"]) for m in posed]
        out.append(Send("/world/camera", static=rr.Pinhole.from_fields(camera_xyz=rr.ViewCoordinates.RDF,
                                                                        image_plane_distance=0.3)))
        send_rows(d, out, "/world/camera", t, lambda r: [
            *rr.Transform3D.columns(translation=np.asarray(tr, float)[r], quaternion=np.asarray(qu, float)[r]),
            *rr.Pinhole.columns(image_from_camera=[_k(pin[i]) for i in r],
                                resolution=[[pin[i]["width"], pin[i]["height"]] for i in r])],
                  given=[m.get("throw") for m in posed])
    images = d.columns.get(IMAGE_TOPIC)
    img_t, img_k = np.zeros(0), []
    if images is not None and len(images["t"]):
        import pyarrow as pa

        img_t, img_k = images["t"], images["throw"]
        media = [_MEDIA.get(str(f).lower(), "image/jpeg") for f in images["format"]]
        start = 0
        for blob in images["blob"]:               # chunk by chunk: a throw's frames never copied into one array
            end = start + len(blob)

            def frames(r: np.ndarray, blob=blob, start=start):
                contiguous = r[-1] - r[0] + 1 == len(r) and np.all(np.diff(r) == 1)
                part = blob.slice(int(r[0]), len(r)) if contiguous else blob.take(pa.array(r))  # slice: no copy
                return rr.EncodedImage.columns(blob=part, media_type=[media[start + i] for i in r])

            send_rows(d, out, "/world/camera/image", img_t[start:end], frames, given=img_k[start:end])
            start = end
    # The detected landing on the image, from the detection until the next throw's first frame.
    for m in d.messages.get(DETECTION_TOPIC, []):
        det = m.get("detection") or {}
        px = det.get("pixel")
        if not det.get("found") or px is None:
            continue
        k, t_det = m.get("throw"), float(m["t"])
        if not any(th.index == k for th in d.throws):
            continue
        conf = det.get("confidence")
        text = f"landing {k}" + ("" if not isinstance(conf, (int, float)) else f" ({conf:.2f})")
        out.append(Send("/world/camera/image/landing", rr.Points2D.columns(
            positions=[px[:2]], radii=[8.0], colors=[(230, 60, 200)], labels=[text]),
            timelines(d, np.array([t_det]), np.array([k]))))
        i = next((i for i in range(len(img_t)) if img_t[i] > t_det and img_k[i] != k), None)
        if i is not None:
            kk = img_k[i] if isinstance(img_k[i], int) else k
            out.append(Send("/world/camera/image/landing", rr.Clear.columns(is_recursive=[False]),
                            timelines(d, np.array([img_t[i]]), np.array([kk]))))
    return out


def _k(intr: dict) -> np.ndarray:
    """The intrinsics matrix."""
    return np.array([[intr["fx"], 0.0, intr["cx"]], [0.0, intr["fy"], intr["cy"]], [0.0, 0.0, 1.0]])
