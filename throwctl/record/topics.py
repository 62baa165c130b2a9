"""The catalogue of recorded channels: topic → (schema name, JSON Schema of the dict ``write()`` takes).

throwctl's own channels are stored as JSON (MCAP message encoding ``"json"``) under these JSON Schemas (schema
encoding ``"jsonschema"``), named ``throwctl.<Name>``. `/log`, the camera frames and `/tf` are stored in
Foxglove's protobuf schemas instead (throwctl.record.codecs); their entries here describe the dict callers
write and the reader returns. Every message carries ``t``: seconds on the *device clock* (float); the MCAP
log/publish times are the same instant in integer nanoseconds.

This module is data only: ``TOPICS`` and ``lookup()``. The schemas are plain dicts with no ``$ref`` (Foxglove
does not resolve references). Nothing validates messages against them at write time; they document the
contract and let viewers label fields.
"""
from __future__ import annotations

from typing import Any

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
            "throw": {**_THROW, "description": "the throw (or replay) this setpoint belongs to"},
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
            "command": {"type": "string", "enum": ["open", "close", "loosen"]},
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
    "/tactile/probe": (
        "throwctl.TactileProbe",
        _object("throwctl.TactileProbe", {
            "t": _T,
            "throw": {**_THROW, "description": "the throw whose grasp the probe measured"},
            "sensor": {"type": "string", "description": "the rig's name for the tactile sensor"},
            "features": {**_NUMBERS, "description": "the ten largest marker displacements at 0°, then at 90°, "
                         "ascending, px"},
            "attitudes": {"type": "array", "description": "per attitude: name, top, found, centroid, shear, "
                          "twist_rad"},
            "reference": {"type": "array", "description": "the reference markers, (x, y) px, row by row"},
            "flow": {"type": "array", "description": "per attitude, each marker's (dx, dy) px from the "
                     "reference (null: not found)"},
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
    "/log": (                      # stored as protobuf foxglove.Log
        "foxglove.Log",
        _object("foxglove.Log", {
            "t": _T,
            "level": {"type": "string", "description": "debug, info, warning, error, ..."},
            "text": {"type": "string"},
        }),
    ),
}


# The landing camera: frames (Foxglove CompressedImage), their throwctl fields, the calibration, the detection.
IMAGE_TOPIC = "/camera/landing/image"
IMAGE_META_TOPIC = "/camera/landing/image_meta"
CALIBRATION_TOPIC = "/camera/landing/calibration"
DETECTION_TOPIC = "/camera/landing/detection"


_CAMERA_TOPICS = {
    IMAGE_TOPIC: ("foxglove.CompressedImage", {
        "title": "foxglove.CompressedImage", "type": "object",
        "description": "stored as protobuf foxglove.CompressedImage; throw, role and index go to image_meta",
        "properties": {
            "frame_id": {"type": "string"},
            "data": {"description": "the encoded image (bytes)"},
            "format": {"type": "string", "description": "jpeg"},
            "t": _T, "throw": _THROW,
            "role": {"type": "string", "enum": ["reference", "after", "burst", "calibration"]},
            "index": {"type": "integer", "description": "the camera's capture counter"},
        },
        "required": ["frame_id", "data", "format", "t", "throw", "role"],
    }),
    IMAGE_META_TOPIC: ("throwctl.ImageMeta", _object("throwctl.ImageMeta", {
        "t": {**_T, "description": "the frame's capture time (= its image's log time)"},
        "throw": _THROW,
        "role": {"type": "string", "enum": ["reference", "after", "burst", "calibration"]},
        "index": {"type": "integer", "description": "the camera's capture counter"},
    })),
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

# A tactile sensor's frames (the probe's: reference, 0°, 90°), stored like the landing camera's.
TACTILE_IMAGE_TOPIC = "/tactile/image"
TACTILE_IMAGE_META_TOPIC = "/tactile/image_meta"
_TACTILE_ROLE = {"type": "string", "enum": ["reference", "0°", "90°"]}
TOPICS[TACTILE_IMAGE_TOPIC] = ("foxglove.CompressedImage", {
    "title": "foxglove.CompressedImage", "type": "object",
    "description": "stored as protobuf foxglove.CompressedImage (frame_id: the sensor's name); throw, role and "
                   "index go to image_meta",
    "properties": {"frame_id": {"type": "string"}, "data": {"description": "the encoded image (bytes)"},
                   "format": {"type": "string", "description": "jpeg"}, "t": _T, "throw": _THROW,
                   "role": _TACTILE_ROLE, "index": {"type": "integer", "description": "the sensor's frame counter"}},
    "required": ["frame_id", "data", "format", "t", "throw", "role"],
})
TOPICS[TACTILE_IMAGE_META_TOPIC] = ("throwctl.ImageMeta", _object("throwctl.ImageMeta", {
    "t": {**_T, "description": "the frame's capture time (= its image's log time)"},
    "throw": _THROW, "role": _TACTILE_ROLE, "index": {"type": "integer", "description": "the sensor's frame counter"},
}))
# each image channel and the JSON side channel its throwctl fields go to
IMAGE_META = {IMAGE_TOPIC: IMAGE_META_TOPIC, TACTILE_IMAGE_TOPIC: TACTILE_IMAGE_META_TOPIC}

# The robot's links, derived by the writer from the measured joint state (stored as foxglove.FrameTransforms).
TF_TOPIC = "/tf"
TOPICS[TF_TOPIC] = ("foxglove.FrameTransforms", _object("foxglove.FrameTransforms", {
    "t": _T,
    "transforms": {"type": "array", "items": _object("throwctl.FrameTransform", {
        "parent": {"type": "string"}, "child": {"type": "string"},
        "translation": _vector(3, "child origin in the parent frame, m"),
        "rotation_xyzw": _vector(4, "parent ← child rotation, unit quaternion x, y, z, w"),
    })},
}))


def lookup(topic: str) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON Schema) of a catalogued topic; KeyError naming the known topics otherwise."""
    try:
        return TOPICS[topic]
    except KeyError:
        raise KeyError(f"unknown topic {topic!r}; known topics: {', '.join(TOPICS)}") from None
