"""`throwctl calibrate camera`: locate the landing camera against the target's ArUco markers and keep a record.

`calibrate(frame, intrinsics, layout)` is the pure step (throwctl.perception.calibration). `run_calibration`
captures from an opened camera, calibrates (several frames: the best is kept and the spread reported), and
writes a calibration record (calibration/records.py: the one record format of every calibration kind) under
`calibration/records/`, whose name and `sha256` field carry the hash of its content, so a session can say exactly
which calibration it used and a changed file is detected.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration import records
from calibration.records import RECORDS_DIR
from drivers.base import Camera
from drivers.camera.markers import DEFAULT_LAYOUT, MarkerLayout
from throwctl.perception.calibration import CalibrationError, CameraCalibration, calibrate

__all__ = ["CalibrationError", "CameraCalibration", "calibrate", "run_calibration", "write_record", "load_record",
           "RECORDS_DIR"]

RECORD_KIND = "camera"
METHOD = "ArUco markers of the target (drivers.camera.markers), solvePnP; the best of the frames captured"


def write_record(calibration: CameraCalibration, *, camera: str, rig: str | None = None,
                 records_dir: Path | str = RECORDS_DIR, extra: dict | None = None, gripper=None,
                 uncertainty: dict | None = None, devices: dict | None = None) -> tuple[Path, str]:
    """Write a camera record (calibration/records.py format); returns (path, sha256 of its content).
    `extra` goes into the record's `method` (how it was obtained); `devices` is the identity of the camera it
    was made with (calibration.identity.device_identity(rig, "camera"))."""
    values = {"camera": camera, "calibration": calibration.to_dict()}
    unc = {"reprojection_rms_px": calibration.reprojection_rms_px,
           "reprojection_max_px": calibration.reprojection_max_px, **(uncertainty or {})}
    r = records.write(records.make(RECORD_KIND, rig=rig, gripper=gripper, values=values, uncertainty=unc,
                                   method={"procedure": "throwctl calibrate camera", "how": METHOD,
                                           **(extra or {})}, devices=devices), records_dir)
    return r.path, r.sha256


def load_record(path: Path | str) -> CameraCalibration:
    """The calibration in a record; refuses a record whose content no longer matches its hash."""
    try:
        r = records.load(path, RECORD_KIND)
    except records.RecordError as e:
        raise CalibrationError(str(e)) from None
    return CameraCalibration.from_dict(r.values["calibration"])


def run_calibration(camera: Camera, *, layout: MarkerLayout = DEFAULT_LAYOUT, frames: int = 3,
                    records_dir: Path | str | None = RECORDS_DIR, rig: str | None = None,
                    devices: dict | None = None) -> dict:
    """Capture `frames` frames, calibrate each, keep the best; write a record unless `records_dir` is None.

    `devices` (the camera's identity, device_identity(rig, "camera")) goes into the record.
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
        path, digest = write_record(best, camera=camera.name, rig=rig, records_dir=records_dir,
                                    extra={"frames": frames, "frames_calibrated": len(cals), "ids": list(best.ids)},
                                    uncertainty={"centre_spread_m": out["centre_spread_m"]}, devices=devices)
        out["record"], out["sha256"] = str(path), digest
    return out
