"""The catalogue of recorded channels: topic → (schema name, JSON Schema).

Every message is JSON (MCAP message encoding ``"json"``), described by a JSON Schema (schema encoding
``"jsonschema"``) whose name is namespaced ``throwctl.<Name>``. Every message carries ``t``: seconds on the
*device clock* (float); the MCAP log/publish times are the same instant in integer nanoseconds.

This module is data only: ``TOPICS`` and ``lookup()``. The schemas are plain dicts with no ``$ref`` (Foxglove
does not resolve references). Nothing validates messages against them at write time; they document the
contract and let viewers label fields.
"""
from __future__ import annotations

from typing import Any

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

_T = {"type": "number", "description": "device clock, seconds"}
_THROW = {"type": "integer", "description": "throw number within the session"}
_NUMBERS = {"type": "array", "items": {"type": "number"}}


def _vector(n: int, description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": description}


def _object(title: str, properties: dict[str, Any], *, extra: bool = False) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": properties,
        "required": list(properties),
        "additionalProperties": extra,
    }


# topic → (schema name, JSON Schema)
TOPICS: dict[str, tuple[str, dict[str, Any]]] = {
    "/arm/joint_state/measured": (
        "throwctl.JointState",
        _object("throwctl.JointState", {
            "t": _T,
            "q": {**_NUMBERS, "description": "joint positions, rad"},
            "qd": {**_NUMBERS, "description": "joint velocities, rad/s"},
        }),
    ),
    "/arm/joint_state/commanded": (
        "throwctl.JointSetpoint",
        _object("throwctl.JointSetpoint", {
            "t": _T,
            "q": {**_NUMBERS, "description": "joint positions, rad"},
            "qd": {**_NUMBERS, "description": "joint velocities, rad/s"},
            "qdd": {**_NUMBERS, "description": "joint accelerations, rad/s²"},
        }),
    ),
    "/gripper/command": (
        "throwctl.GripperCommand",
        _object("throwctl.GripperCommand", {
            "t": _T,
            "throw": _THROW,
            "command": {"type": "string", "enum": ["open", "close"]},
        }),
    ),
    "/gripper/release": (
        "throwctl.Release",
        _object("throwctl.Release", {
            "t": {**_T, "description": "device clock, seconds: when the object actually left the gripper"},
            "throw": _THROW,
            "source": {"type": "string", "enum": ["sim_truth", "measured"]},
        }),
    ),
    "/projectile/pose": (
        "throwctl.ProjectilePose",
        _object("throwctl.ProjectilePose", {
            "t": _T,
            "throw": _THROW,
            "position": _vector(3, "x, y, z in the world frame, m"),
            "orientation_wxyz": _vector(4, "unit quaternion w, x, y, z"),
        }),
    ),
    "/throw/plan": (
        "throwctl.ThrowPlan",
        _object("throwctl.ThrowPlan", {
            "t": _T,
            "throw": _THROW,
            "plan": {"type": "object", "description": "free-form: request, parameters, predicted release state"},
        }),
    ),
    "/throw/result": (
        "throwctl.ThrowResult",
        _object("throwctl.ThrowResult", {
            "t": _T,
            "throw": _THROW,
            "result": {"type": "object", "description": "free-form"},
        }),
    ),
    "/loop/stats": (
        "throwctl.LoopStats",
        _object("throwctl.LoopStats", {
            "t": _T,
            "throw": _THROW,
            "cycles": {"type": "integer"},
            "missed_deadlines": {"type": "integer"},
            "max_late_s": {"type": "number"},
        }, extra=True),
    ),
    "/log": (
        "throwctl.Log",
        _object("throwctl.Log", {
            "t": _T,
            "level": {"type": "string", "description": "debug, info, warning, error, ..."},
            "text": {"type": "string"},
        }),
    ),
}


# The landing camera: frames as Foxglove CompressedImage (JSON, base64), the calibration and the detection.
IMAGE_TOPIC = "/camera/landing/image"
CALIBRATION_TOPIC = "/camera/landing/calibration"
DETECTION_TOPIC = "/camera/landing/detection"


_CAMERA_TOPICS = {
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
TOPICS.update(_CAMERA_TOPICS)


def lookup(topic: str) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON Schema) of a catalogued topic; KeyError naming the known topics otherwise."""
    try:
        return TOPICS[topic]
    except KeyError:
        raise KeyError(f"unknown topic {topic!r}; known topics: {', '.join(TOPICS)}") from None
