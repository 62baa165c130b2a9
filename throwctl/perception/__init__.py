"""Perception: camera ↔ target calibration from ArUco markers and landing detection from difference images.

`calibration` and `landing` are pure (images in, dataclasses out); `capture` is the only part that talks to a
camera and a clock; `messages` builds the MCAP messages for frames and detections.
"""
from throwctl.perception.calibration import CalibrationError, CameraCalibration, calibrate, detect_markers
from throwctl.perception.landing import (DetectorParams, LandingDetection, LandingDetector, TargetPlane,
                                         dartbot_reward, detect_landing, detect_landing_for_throw)

__all__ = ["CalibrationError", "CameraCalibration", "calibrate", "detect_markers", "DetectorParams",
           "LandingDetection", "LandingDetector", "TargetPlane", "dartbot_reward", "detect_landing",
           "detect_landing_for_throw"]
