"""MCAP messages for the landing camera: JPEG frames, calibrations and detections.

A frame message is the dict the recorder stores as Foxglove's `foxglove.CompressedImage` (frame_id, JPEG
`data` bytes, `format`) plus throwctl's `t`, `throw`, `role` and `index` (see throwctl.record.codecs).
The channels and their schemas are in throwctl.record.topics with every other channel.
"""
from __future__ import annotations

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
    return {"frame_id": frame_id, "data": buf.tobytes(), "format": "jpeg",
            "t": float(frame.t), "throw": int(throw), "role": role, "index": int(frame.index)}


def decode_image(message: dict):
    """The BGR image of an image message (for replay and tests)."""
    import numpy as np
    return cv2.imdecode(np.frombuffer(message["data"], np.uint8), cv2.IMREAD_COLOR)
