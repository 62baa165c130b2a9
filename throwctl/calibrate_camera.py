"""`throwctl calibrate camera`: locate the landing camera against the target's ArUco markers and keep a record.

`calibrate(frame, intrinsics, layout)` is the pure step (throwctl.perception.calibration). `run_calibration`
captures from an opened camera, calibrates (several frames: the best is kept and the spread reported), and
writes a calibration record: a small JSON under `calibration/records/` whose name and `sha256` field carry the
hash of its content, so a session can say exactly which calibration it used and a changed file is detected.
"""
from __future__ import annotations

import hashlib
import json
from datetime import datetime
from pathlib import Path

import numpy as np

from drivers.base import Camera
from drivers.camera.markers import DEFAULT_LAYOUT, MarkerLayout
from throwctl.perception.calibration import CalibrationError, CameraCalibration, calibrate

__all__ = ["CalibrationError", "CameraCalibration", "calibrate", "run_calibration", "write_record", "load_record",
           "RECORDS_DIR"]

RECORDS_DIR = Path("calibration/records")
RECORD_KIND = "camera_calibration"


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def write_record(calibration: CameraCalibration, *, camera: str, rig: str | None = None,
                 records_dir: Path | str = RECORDS_DIR, extra: dict | None = None) -> tuple[Path, str]:
    """Write the record; returns (path, sha256 of the content without its own hash)."""
    body = {"kind": RECORD_KIND, "version": 1, "created": datetime.now().isoformat(timespec="seconds"),
            "camera": camera, "rig": rig, "calibration": calibration.to_dict(), **(extra or {})}
    digest = hashlib.sha256(_canonical(body)).hexdigest()
    d = Path(records_dir)
    d.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    path = d / f"camera-{stamp}-{digest[:12]}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({**body, "sha256": digest}, indent=1, sort_keys=True) + "\n")
    tmp.replace(path)
    return path, digest


def load_record(path: Path | str) -> CameraCalibration:
    """The calibration in a record; refuses a record whose content no longer matches its hash."""
    data = json.loads(Path(path).read_text())
    if data.get("kind") != RECORD_KIND:
        raise CalibrationError(f"{path}: not a camera calibration record")
    digest = data.pop("sha256", None)
    if digest != hashlib.sha256(_canonical(data)).hexdigest():
        raise CalibrationError(f"{path}: content does not match its sha256 (edited or damaged)")
    return CameraCalibration.from_dict(data["calibration"])


def run_calibration(camera: Camera, *, layout: MarkerLayout = DEFAULT_LAYOUT, frames: int = 3,
                    records_dir: Path | str | None = RECORDS_DIR, rig: str | None = None) -> dict:
    """Capture `frames` frames, calibrate each, keep the best; write a record unless `records_dir` is None.

    Returns a JSON-ready dict (what `throwctl calibrate camera --json` prints). Raises `CalibrationError` (its
    message names the marker ids seen) when no frame gives a calibration."""
    cals: list[CameraCalibration] = []
    errors: list[str] = []
    for _ in range(max(1, frames)):
        frame = camera.capture()
        try:
            cals.append(calibrate(frame, camera.intrinsics, layout))
        except CalibrationError as e:
            errors.append(str(e))
    if not cals:
        raise CalibrationError(errors[-1])
    best = min(cals, key=lambda c: c.reprojection_rms_px)
    centres = np.array([c.camera_centre for c in cals])
    out = {
        "ok": True, "camera": camera.name, "rig": rig, "frames": frames, "frames_calibrated": len(cals),
        "failures": errors, "ids": list(best.ids), "missing_ids": [i for i in layout.ids if i not in best.ids],
        "reprojection_rms_px": round(best.reprojection_rms_px, 4),
        "reprojection_max_px": round(best.reprojection_max_px, 4),
        "homography_rms_px": round(best.homography_rms_px, 4),
        "camera_centre_target_m": [round(float(x), 5) for x in best.camera_centre],
        "distance_m": round(float(np.linalg.norm(best.camera_centre)), 4),
        "centre_spread_m": round(float(np.linalg.norm(centres.std(axis=0))), 6),
        "calibration": best.to_dict(), "record": None, "sha256": None,
    }
    if records_dir is not None:
        path, digest = write_record(best, camera=camera.name, rig=rig, records_dir=records_dir)
        out["record"], out["sha256"] = str(path), digest
    return out
