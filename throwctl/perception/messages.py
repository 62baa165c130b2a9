"""MCAP messages for the landing camera: compressed frames, calibrations and detections (JSON, like every
other channel). Images use Foxglove's well-known `foxglove.CompressedImage` fields (timestamp, frame_id, base64
`data`, `format`) so Foxglove shows them, plus the project's `t` and `throw`.

`TOPICS` has the same shape as throwctl.record.topics.TOPICS; the lead merges it there.
"""
from __future__ import annotations

import base64
import math

import cv2

from drivers.camera.base import Frame

IMAGE_TOPIC = "/camera/landing/image"
CALIBRATION_TOPIC = "/camera/landing/calibration"
DETECTION_TOPIC = "/camera/landing/detection"
JPEG_QUALITY = 90

_T = {"type": "number", "description": "device clock, seconds"}
_THROW = {"type": "integer", "description": "throw number within the session"}

TOPICS = {
    IMAGE_TOPIC: ("foxglove.CompressedImage", {
        "title": "foxglove.CompressedImage", "type": "object",
        "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string", "description": "jpeg"},
            "t": _T, "throw": _THROW,
            "role": {"type": "string", "enum": ["reference", "after", "calibration"]},
            "index": {"type": "integer", "description": "the camera's capture counter"},
        },
        "required": ["timestamp", "frame_id", "data", "format", "t", "throw", "role"],
    }),
    CALIBRATION_TOPIC: ("throwctl.CameraCalibration", {
        "title": "throwctl.CameraCalibration", "type": "object",
        "properties": {"t": _T, "throw": _THROW, "calibration": {"type": "object"}},
        "required": ["t", "throw", "calibration"],
    }),
    DETECTION_TOPIC: ("throwctl.LandingDetection", {
        "title": "throwctl.LandingDetection", "type": "object",
        "properties": {"t": _T, "throw": _THROW, "detection": {"type": "object"},
                       "truth": {"type": ["array", "null"], "items": {"type": "number"},
                                 "description": "sim ground truth touch-down, m (null on hardware)"},
                       "error_m": {"type": ["number", "null"], "description": "|camera − truth|, m"}},
        "required": ["t", "throw", "detection"],
    }),
}


def image_message(frame: Frame, throw: int, role: str, *, frame_id: str = "landing_cam",
                  quality: int = JPEG_QUALITY) -> dict:
    ok, buf = cv2.imencode(".jpg", frame.color, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    sec = math.floor(frame.t)
    return {"timestamp": {"sec": int(sec), "nsec": int(round((frame.t - sec) * 1e9)) % 1_000_000_000},
            "frame_id": frame_id, "data": base64.b64encode(buf.tobytes()).decode("ascii"), "format": "jpeg",
            "t": float(frame.t), "throw": int(throw), "role": role, "index": int(frame.index)}


def decode_image(message: dict):
    """The BGR image of an image message (for replay and tests)."""
    import numpy as np
    return cv2.imdecode(np.frombuffer(base64.b64decode(message["data"]), np.uint8), cv2.IMREAD_COLOR)
