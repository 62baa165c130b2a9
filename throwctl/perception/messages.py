"""MCAP messages for the landing camera: JPEG frames, calibrations and detections.

A frame message is the dict the recorder stores as Foxglove's `foxglove.CompressedImage` (frame_id, JPEG
`data` bytes, `format`) plus throwctl's `t`, `throw`, `role` and `index` (see throwctl.record.codecs).
The channels and their schemas are in throwctl.record.topics with every other channel.

`AsRecorded` makes the detector see exactly what the recording keeps: each frame is JPEG-encoded once (those
bytes are what is recorded) and decoded again for detection, so re-running perception on a recording
(`throwctl replay --perception`) reproduces the live detection.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from drivers.base import Frame
from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_TOPIC

__all__ = ["CALIBRATION_TOPIC", "DETECTION_TOPIC", "IMAGE_TOPIC", "JPEG_QUALITY", "AsRecorded", "decode_image",
           "image_message"]

JPEG_QUALITY = 90


def encode_jpeg(color: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    ok, buf = cv2.imencode(".jpg", color, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def image_message(frame: Frame, throw: int, role: str, *, frame_id: str = "landing_cam",
                  quality: int = JPEG_QUALITY, jpeg: bytes | None = None) -> dict:
    """The recorder's dict for one frame; `jpeg`: its bytes when already encoded."""
    return {"frame_id": frame_id, "data": jpeg if jpeg is not None else encode_jpeg(frame.color, quality),
            "format": "jpeg", "t": float(frame.t), "throw": int(throw), "role": role, "index": int(frame.index)}


def decode_image(message: dict) -> np.ndarray:
    """The BGR image of an image message (for replay and tests)."""
    return cv2.imdecode(np.frombuffer(message["data"], np.uint8), cv2.IMREAD_COLOR)


class AsRecorded:
    """A camera whose frames are the recorded pixels: captured, JPEG-encoded (kept in `jpeg`, by capture index,
    for the recording) and decoded. Everything else is the wrapped camera's."""

    def __init__(self, camera, quality: int = JPEG_QUALITY):
        self.camera, self.quality = camera, quality
        self.jpeg: dict[int, bytes] = {}

    def capture(self) -> Frame:
        frame = self.camera.capture()
        data = encode_jpeg(frame.color, self.quality)
        self.jpeg[frame.index] = data
        color = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return dataclasses.replace(frame, color=color)

    def message(self, frame: Frame, throw: int, role: str) -> dict:
        """The recorder's dict for a frame this camera captured (its bytes are released)."""
        return image_message(frame, throw, role, jpeg=self.jpeg.pop(frame.index))

    def __getattr__(self, name: str):
        return getattr(self.camera, name)
