"""MCAP messages for the landing camera: compressed frames, calibrations and detections (JSON, like every
other channel). Images use Foxglove's well-known `foxglove.CompressedImage` fields (timestamp, frame_id, base64
`data`, `format`) so Foxglove shows them, plus the project's `t` and `throw`.

The channels and their schemas are in throwctl.record.topics with every other channel.
"""
from __future__ import annotations

import base64
import math

import cv2

from drivers.base import Frame
from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_TOPIC

__all__ = ["CALIBRATION_TOPIC", "DETECTION_TOPIC", "IMAGE_TOPIC", "JPEG_QUALITY", "decode_image", "image_message"]

JPEG_QUALITY = 90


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
