"""How each channel is stored, both ways: the dicts callers write ↔ the bytes in the file.

JSON is written and read with orjson: the writer process encodes two joint states every 2 ms, and the standard
library's encoder was a third of its CPU time. JSON has no NaN or infinity: such floats are written as null.

Standard data uses Foxglove's well-known protobuf schemas, the only encoding both Foxglove and Rerun decode
natively: `/log` as `foxglove.Log`, camera and tactile frames as `foxglove.CompressedImage`, the robot's links as
`foxglove.FrameTransforms` on `/tf`. Everything else is JSON under a named `throwctl.*` JSON Schema.

Callers never see protobuf: `write()` takes the same dicts for every topic and the reader gives them back.
A camera frame dict carries throwctl's own fields too (throw, role, index); CompressedImage has no room for
them, so they go to a JSON side channel (`topics.IMAGE_META`) at the same log time and the reader joins them.
"""
from __future__ import annotations

import json
import math
from typing import Any, Callable, Sequence

import numpy as np
import orjson
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf import descriptor_pb2

from throwctl.record.topics import (IMAGE_META, IMAGE_TOPIC, SCHEMA_ENCODING, TACTILE_IMAGE_TOPIC, TF_TOPIC,
                                    TOPICS)

PROTOBUF = {"/log": Log, IMAGE_TOPIC: CompressedImage, TACTILE_IMAGE_TOPIC: CompressedImage,
            TF_TOPIC: FrameTransforms}
LOG_NAME = "throwctl"

TF_PERIOD_S = 0.02   # /tf is derived from the measured joint state at 50 Hz: enough to watch, cheap to store

_LEVELS = {name.lower(): value for name, value in Log.Level.items()}
_LEVEL_NAMES = {value: name.lower() for name, value in Log.Level.items()}


# ------------------------------------------------------------------ schemas
def message_encoding(topic: str) -> str:
    return "protobuf" if topic in PROTOBUF else "json"


def schema(topic: str) -> tuple[str, str, bytes]:
    """(schema name, schema encoding, schema data) for the file's Schema record of ``topic``."""
    proto = PROTOBUF.get(topic)
    if proto is not None:
        return proto.DESCRIPTOR.full_name, "protobuf", _descriptor_set(proto)
    name, body = TOPICS[topic]
    return name, SCHEMA_ENCODING, json.dumps(body).encode()


def _descriptor_set(proto) -> bytes:
    """The message's .proto file and everything it imports, dependencies first (what readers expect)."""
    out = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file) -> None:
        if file.name in seen:
            return
        seen.add(file.name)
        for dep in file.dependencies:
            add(dep)
        file.CopyToProto(out.file.add())

    add(proto.DESCRIPTOR.file)
    return out.SerializeToString()


# ------------------------------------------------------------------ writing
_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS   # numpy arrays; int keys as strings


def split(topic: str, message: dict) -> list[tuple[str, dict]]:
    """The records one write() becomes: a camera frame also gives its side-channel metadata."""
    if topic not in IMAGE_META:
        return [(topic, message)]
    meta = {k: message[k] for k in ("throw", "role", "index") if k in message}
    return [(topic, message), (IMAGE_META[topic], meta)]


def encode(topic: str, t: float, message: dict) -> bytes:
    """Bytes of one message; TypeError/ValueError when the dict does not fit the topic."""
    encoder = _ENCODERS.get(topic)
    if encoder is not None:
        return encoder(t, message).SerializeToString()
    return orjson.dumps({**message, "t": t}, default=_json_default, option=_ORJSON_OPTIONS)


def _json_default(obj: Any) -> Any:
    tolist = getattr(obj, "tolist", None)      # numpy arrays and scalars
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _stamp(msg, t: float) -> None:
    sec = math.floor(t)
    msg.timestamp.seconds = int(sec)
    msg.timestamp.nanos = min(int(round((t - sec) * 1e9)), 999_999_999)


def _log(t: float, m: dict) -> Log:
    level = str(m.get("level", "info")).lower()
    out = Log(level=_LEVELS.get(level, Log.Level.UNKNOWN), message=str(m["text"]), name=LOG_NAME)
    _stamp(out, t)
    return out


def _image(t: float, m: dict) -> CompressedImage:
    data = m["data"]
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"an image's data must be the encoded image bytes, got {type(data).__name__}")
    out = CompressedImage(frame_id=str(m.get("frame_id", "")), data=bytes(data), format=str(m["format"]))
    _stamp(out, t)
    return out


def _transforms(t: float, m: dict) -> FrameTransforms:
    out = FrameTransforms()
    for tf in m["transforms"]:
        f = out.transforms.add(parent_frame_id=tf["parent"], child_frame_id=tf["child"])
        _stamp(f, t)
        x, y, z = tf["translation"]
        f.translation.x, f.translation.y, f.translation.z = float(x), float(y), float(z)
        qx, qy, qz, qw = tf["rotation_xyzw"]
        f.rotation.x, f.rotation.y, f.rotation.z, f.rotation.w = float(qx), float(qy), float(qz), float(qw)
    return out


_ENCODERS: dict[str, Callable[[float, dict], Any]] = {"/log": _log, IMAGE_TOPIC: _image, TACTILE_IMAGE_TOPIC: _image,
                                                       TF_TOPIC: _transforms}


def tf_message(poses: np.ndarray, frames: Sequence[str], parents: Sequence[int]) -> dict:
    """A /tf dict from world ← frame poses (n, 4, 4) of a robot's `frames` (RobotModel.frames): each frame
    relative to its parent (`parents[i]`, an index into frames; -1 for the world)."""
    poses = np.asarray(poses, float)
    up = np.concatenate([np.eye(4)[None], poses])[np.asarray(parents, int) + 1]
    # a rigid pose's inverse is its transposed rotation: parent⁻¹·pose = [Rᵀ·R_f | Rᵀ·(p_f − p)] without a solve
    rel = np.einsum("nji,njk->nik", up[:, :3, :3], poses[:, :3, :]).tolist()
    shift = np.einsum("nji,nj->ni", up[:, :3, :3], up[:, :3, 3]).tolist()
    names = ["world", *frames]
    # plain floats from here: the writer process derives a /tf every 20 ms, and numpy scalars cost it twice as much
    return {"transforms": [{"parent": names[i + 1], "child": child,
                            "translation": [r[0][3] - s[0], r[1][3] - s[1], r[2][3] - s[2]],
                            "rotation_xyzw": quaternion_xyzw(r)}
                           for i, child, r, s in zip(parents, frames, rel, shift)]}


def quaternion_xyzw(r) -> list[float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix, given as its rows (the first three columns count; a
    3 × 4 pose works too). Shepperd's method: from the largest of the trace and the diagonal, stable for every
    rotation."""
    (r00, r01, r02, *_), (r10, r11, r12, *_), (r20, r21, r22, *_) = (
        [float(x) for x in row] for row in list(r)[:3])
    trace = r00 + r11 + r22
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, 0.25 * s)
    elif r00 >= r11 and r00 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r00 - r11 - r22, 1e-300))
        q = (0.25 * s, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s)
    elif r11 >= r22:
        s = 2.0 * math.sqrt(max(1.0 + r11 - r00 - r22, 1e-300))
        q = ((r01 + r10) / s, 0.25 * s, (r12 + r21) / s, (r02 - r20) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + r22 - r00 - r11, 1e-300))
        q = ((r02 + r20) / s, (r12 + r21) / s, 0.25 * s, (r10 - r01) / s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [c / n for c in q]


# ------------------------------------------------------------------ reading
def decode(schema_name: str, encoding: str, data: bytes, t: float) -> dict:
    """The dict a caller wrote (``t`` from the log time); ValueError for bytes that do not decode."""
    if encoding == "json":
        return loads_json(data)
    if encoding != "protobuf":
        raise ValueError(f"unsupported message encoding {encoding!r}")
    decoder = _DECODERS.get(schema_name)
    if decoder is None:
        raise ValueError(f"no decoder for protobuf schema {schema_name!r}")
    proto_type, to_dict = decoder
    msg = proto_type()
    try:
        msg.ParseFromString(data)
    except Exception as error:                      # protobuf's DecodeError has no stable import path
        raise ValueError(f"{schema_name}: {error}") from error
    return {"t": t, **to_dict(msg)}


def loads_json(data: bytes | memoryview) -> Any:
    """A JSON payload (or several joined into one array); ValueError when it does not parse."""
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(bytes(data))     # files written before orjson may hold NaN tokens


def _log_dict(m: Log) -> dict:
    return {"level": _LEVEL_NAMES.get(m.level, "unknown"), "text": m.message}


def _image_dict(m: CompressedImage) -> dict:
    return {"frame_id": m.frame_id, "format": m.format, "data": m.data}


def _transforms_dict(m: FrameTransforms) -> dict:
    return {"transforms": [{"parent": f.parent_frame_id, "child": f.child_frame_id,
                            "translation": [f.translation.x, f.translation.y, f.translation.z],
                            "rotation_xyzw": [f.rotation.x, f.rotation.y, f.rotation.z, f.rotation.w]}
                           for f in m.transforms]}


_DECODERS = {Log.DESCRIPTOR.full_name: (Log, _log_dict),
             CompressedImage.DESCRIPTOR.full_name: (CompressedImage, _image_dict),
             FrameTransforms.DESCRIPTOR.full_name: (FrameTransforms, _transforms_dict)}
