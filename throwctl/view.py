"""`throwctl view SESSION.mcap [--save OUT.rrd] [--serve]`: a recorded session in Rerun, with its layout.

Three parts:

* reading: `read_session(log)` reads the file once (Rerun's MCAP reader, Arrow) and gives the low-rate
  channels as the dicts `SessionLog.messages()` gives, the high-rate ones (joint states, /tf, frames) as arrays;
* the mapping (pure, no I/O): `build(data)` turns them into `Send` items (an entity path, its time columns and
  Rerun component columns, or a static archetype) and `blueprint(data)` makes the stored default layout. Every
  stream goes out as columns (`rr.send_columns`), never one `rr.log` per message;
* the shell: `view()` writes the items and the blueprint to an `.rrd` (a temporary file renamed into place, so
  a failure never leaves a partial or empty file) and, unless only saving, starts the real viewer binary
  (`rerun_cli/rerun`, not the Python wrapper) bound to 127.0.0.1 in its own process group, and stops that
  group on Ctrl-C (or SIGTERM/SIGHUP).

Timelines: `time` (device clock, duration, the MCAP log time exactly) on everything; `throw` (sequence) on what
belongs to a throw (its own `throw` field, else the throw whose span holds the time); `throw_time` (duration
since the throw's release command: its gripper "open" command, else the plan's time + `t_release_command`)
on the per-throw entities and the event logs, so throws line up.

Entities (`k` = throw):

    /world                              z up; /world/floor (a thin box at the rig's floor height)
    /world/robot/base/shoulder/…/tcp    one Transform3D per /tf frame (the tree as /tf gives it), with axes
    /world/robot/links|joints           LineStrips3D parent → child origins per /tf message; the origins
    /world/throws/k/target              the target disc (Ellipsoids3D, from the plan: position, normal, radius)
    /world/throws/k/release/point|velocity   planned release point, release velocity (Arrows3D, 0.2 s long)
    /world/throws/k/predicted_landing   the plan's landing
    /world/throws/k/ball                the object (Points3D) at each /projectile/pose
    /world/throws/k/trajectory          the whole flight (LineStrips3D), at the last pose
    /world/throws/k/landing/truth|camera  the sim's touch-down and the camera's landing
    /world/camera                       Transform3D + Pinhole from /camera/landing/calibration
    /world/camera/image                 EncodedImage per frame; /world/camera/image/landing: the detection pixel
    /arm/q|qd/<joint>/measured|commanded   Scalars per joint (measured and commanded in one plot per joint)
    /throws/k/q/<joint>                 measured q of throw k on throw_time (the lined-up plots)
    /gripper, /projectile/state         StateChange lanes (open/closed; in flight/landed)
    /events                             TextLog: plan, gripper commands, release, result per throw
    /log                                TextLog of the session's /log channel

The robot comes from `/tf` when the file has it. Files without `/tf` (format 1) get the same frames derived
from the measured joint state at 50 Hz with the recorder's own function (`codecs.tf_message`) and the rig
attachment's kinematics (`rig.toml`): one code path after that.
"""
from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
import uuid
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from throwctl.record.reader import SessionLog, SessionLogError, open_session

APPLICATION_ID = "throwctl"
BIND = "127.0.0.1"
JOINTS = ("base", "shoulder", "elbow", "wrist_1", "wrist_2", "wrist_3")
MEASURED, COMMANDED = "/arm/joint_state/measured", "/arm/joint_state/commanded"
IMAGE, IMAGE_META = "/camera/landing/image", "/camera/landing/image_meta"
CALIBRATION, DETECTION = "/camera/landing/calibration", "/camera/landing/detection"
TF = "/tf"
TF_PERIOD_S = 0.02           # the FK fallback's /tf rate (the recorder derives /tf at 50 Hz too)
ARROW_S = 0.2                # the release-velocity arrow shows 0.2 s of flight
STARTUP_TIMEOUT_S = 20.0     # the web viewer must listen within this

# topics the mapping reads; anything else in a file is counted in ViewReport.skipped
_USED = {MEASURED, COMMANDED, IMAGE, IMAGE_META, CALIBRATION, DETECTION, TF, "/gripper/command",
         "/gripper/release", "/projectile/pose", "/throw/plan", "/throw/result", "/loop/stats", "/log"}
_LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "warn": "WARN", "error": "ERROR",
           "critical": "CRITICAL", "fatal": "CRITICAL", "trace": "TRACE"}
_MEDIA = {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}
_MEASURED_RGB, _COMMANDED_RGB = (31, 119, 180), (255, 127, 14)


class ViewError(Exception):
    """`view` cannot do what was asked; the message is one line naming the file (or the viewer) and why."""


@dataclass(frozen=True)
class ViewReport:
    session: Path
    output: Path | None        # the .rrd written with save=…; None when it only fed a viewer
    url: str | None            # serve=True: the web viewer's address
    messages: int              # messages read from the session
    throws: int
    robot: str                 # "tf" (the file's /tf), "fk" (derived from the measured joints) or "none"
    rows: dict[str, int]       # entity path → rows sent (static rows not counted)
    skipped: dict[str, int]    # topics in the file the mapping does not use → messages
    seconds: float             # reading, mapping and writing the .rrd


# ===================================================================================== reading
_JOINT_FIELDS = {MEASURED: ("q", "qd"), COMMANDED: ("q", "qd", "qdd")}


def read_session(log: SessionLog) -> tuple[dict[str, list[dict[str, Any]]], dict[str, dict[str, Any]]]:
    """The whole session in one pass: (messages, columns).

    `messages`: topic → decoded dicts in log-time order, as `SessionLog.messages()` gives them, for the
    low-rate channels. `columns`: the high-rate channels as arrays, the same values without a dict per message:

    * joint states: ``t`` (n,), ``q``/``qd``[/``qdd``] (n, joints), ``throw`` (n,) with −1 where it has none;
    * ``/tf``: ``t`` (messages,), and per transform ``row`` (its message), ``parent``, ``child``,
      ``translation`` (N, 3), ``rotation`` (N, 4, xyzw);
    * images: ``t``, ``blob`` (Arrow list<uint8>, one JPEG per row), ``format``, ``frame_id``, and the
      ``image_meta`` fields ``throw``, ``role``, ``index``.

    Why not `messages()` per topic: it re-reads the file per topic, and even one pass of the Python MCAP reader
    with a dict per message takes ~2 s for a 60 s session. Here Rerun's reader (`rr.chunk.McapReader`) reads
    the records and decodes the Foxglove protobuf channels into Arrow (by the schemas in the file); JSON
    joint states go through Arrow's JSON parser. It gives no MCAP sequence numbers, so a frame meets its
    metadata by log time (and order among frames of the same time: one write() stores both records in turn).
    tests/integration/test_view.py checks all of it against `SessionLog.messages()`."""
    import rerun as rr

    path = str(log.path)
    try:
        reader = rr.chunk.McapReader(path, timeline_type="duration_ns", decoders=["raw", "protobuf"])
        channels: dict[str, tuple[str, str]] = {}
        for c in reader.info().channels:
            channels.setdefault(c.topic, (c.schema.name if c.schema is not None else "", c.message_encoding))
        parts: dict[str, list] = defaultdict(list)
        for chunk in reader.stream():
            parts[chunk.entity_path].append(chunk.to_record_batch())
    except Exception as error:                      # the bindings raise plain exceptions (IOError, ValueError)
        raise SessionLogError(f"{path}: cannot read: {error}") from error
    by_entity = {"/" + t.lstrip("/"): t for t in channels}
    messages: dict[str, list[dict[str, Any]]] = {}
    columns: dict[str, dict[str, Any]] = {}
    stamps: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    for entity, batches in parts.items():
        topic = entity if entity in channels else by_entity.get(entity)
        batches = [b for b in batches if "message_log_time" in b.schema.names]
        if topic is None or not batches:
            continue
        schema_name, encoding = channels[topic]
        try:
            out = _decode_topic(topic, schema_name, encoding, batches)
        except (ValueError, TypeError, KeyError, IndexError) as error:   # pyarrow's errors are ValueErrors too
            raise SessionLogError(f"{path}: cannot decode {topic}: {error}") from error
        if out is None:
            continue
        kind, data, ns, n = out
        (messages if kind == "messages" else columns)[topic] = data
        stamps[topic], counts[topic] = ns, n
    for topic, n in log.summary.items():
        if counts.get(topic, 0) != n and (topic in _USED or topic in counts):
            raise SessionLogError(f"{path}: {topic}: read {counts.get(topic, 0)} of the {n} messages the "
                                  "summary counts")
    meta = messages.pop(IMAGE_META, None)
    images = columns.get(IMAGE)
    if images is not None:
        joined = dict(zip(_rank_keys(stamps[IMAGE_META]), meta)) if meta else {}
        rows = [joined.get(k, {}) for k in _rank_keys(stamps[IMAGE])]
        for key in ("throw", "role", "index"):
            if key not in images or any(key in r for r in rows):
                images[key] = [r.get(key) for r in rows]
    return messages, columns


def _decode_topic(topic: str, schema_name: str, encoding: str, batches: list):
    """("messages" | "columns", data, log times ns (sorted), count) for one topic's record batches."""
    import json

    import pyarrow as pa

    ns = np.concatenate([b.column("message_log_time").cast(pa.int64()).to_numpy() for b in batches])
    order = np.argsort(ns, kind="stable")
    ns = ns[order]
    names = batches[0].schema.names
    if "McapMessage:data" in names:
        datas: list = []
        for b in batches:
            col = b.column("McapMessage:data").flatten()          # one list<uint8> per message
            offs = col.offsets.to_numpy()
            view = memoryview(col.values.to_numpy(zero_copy_only=False))
            datas += [view[offs[i]:offs[i + 1]] for i in range(len(offs) - 1)]
        datas = [datas[i] for i in order]
        if encoding != "json":
            return None                                           # a protobuf schema Rerun could not decode
        if topic in _JOINT_FIELDS:
            return "columns", _joint_columns(datas, _JOINT_FIELDS[topic]), ns, len(datas)
        msgs = json.loads(b"[" + b",".join(datas) + b"]")
        if topic == IMAGE:                                        # format 1 files: JSON frames, base64 data
            return "columns", _image_columns(msgs), ns, len(msgs)
        return "messages", msgs, ns, len(msgs)
    field = f"{schema_name}:message"
    if field not in names:
        return None
    structs = pa.concat_arrays([b.column(field).flatten() for b in batches])
    if np.any(order != np.arange(len(order))):                   # (sorted already, as the recorder writes)
        structs = structs.take(pa.array(order))
    t = ns / 1e9
    if schema_name == "foxglove.CompressedImage" and topic == IMAGE:
        blob = _blob_array(structs.field("data"))
        return "columns", {"t": t, "blob": blob, "format": structs.field("format").to_pylist(),
                           "frame_id": structs.field("frame_id").to_pylist()}, ns, len(structs)
    if schema_name == "foxglove.FrameTransforms" and topic == TF:
        tfs = structs.field("transforms")
        flat = tfs.flatten()
        lengths = np.diff(tfs.offsets.to_numpy())
        tr, rot = flat.field("translation"), flat.field("rotation")
        return "columns", {
            "t": t, "row": np.repeat(np.arange(len(tfs)), lengths),
            "parent": np.asarray(flat.field("parent_frame_id").to_pylist(), dtype=object),
            "child": np.asarray(flat.field("child_frame_id").to_pylist(), dtype=object),
            "translation": np.stack([tr.field(a).to_numpy() for a in "xyz"], 1),
            "rotation": np.stack([rot.field(a).to_numpy() for a in "xyzw"], 1)}, ns, len(tfs)
    if schema_name == "foxglove.Log" and topic == "/log":
        levels = structs.field("level").field("name").to_pylist()
        return "messages", [{"t": float(ti), "level": (lv or "unknown").lower(), "text": text}
                            for ti, lv, text in zip(t, levels, structs.field("message").to_pylist())], ns, len(t)
    return None


def _image_columns(msgs: list[dict]) -> dict[str, Any]:
    import base64

    import pyarrow as pa

    data = [m["data"] if isinstance(m["data"], (bytes, bytearray)) else base64.b64decode(m["data"]) for m in msgs]
    out = {"t": np.asarray([m["t"] for m in msgs], float), "blob": _blob_array(pa.array(data, pa.binary())),
           "format": [m.get("format", "jpeg") for m in msgs], "frame_id": [m.get("frame_id", "") for m in msgs]}
    for key in ("throw", "role", "index"):
        if any(key in m for m in msgs):
            out[key] = [m.get(key) for m in msgs]
    return out


def _joint_columns(datas: list, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """JSON joint states → arrays through Arrow's JSON reader (a fifth of json.loads and the dicts)."""
    import io

    import pyarrow as pa
    import pyarrow.json as pj

    schema = pa.schema([("t", pa.float64()), ("throw", pa.int64())] + [(k, pa.list_(pa.float64())) for k in keys])
    table = pj.read_json(io.BytesIO(b"\n".join(datas)), read_options=pj.ReadOptions(block_size=1 << 24),
                         parse_options=pj.ParseOptions(explicit_schema=schema, unexpected_field_behavior="ignore"))
    n = table.num_rows
    out: dict[str, np.ndarray] = {"t": table.column("t").to_numpy().astype(float),
                                  "throw": table.column("throw").fill_null(-1).to_numpy().astype(np.int64)}
    for k in keys:
        col = table.column(k).combine_chunks()
        if col.null_count == n:
            continue
        lengths = np.diff(col.offsets.to_numpy())
        if col.null_count or n == 0 or np.any(lengths != lengths[0]):
            raise ValueError(f"'{k}' is missing or has differing lengths across messages")
        out[k] = col.flatten().to_numpy().reshape(n, int(lengths[0]))
    if np.isnan(out["t"]).any():
        raise ValueError("a message has no 't'")
    return out


def _blob_array(binary):
    """Arrow binary → Rerun's Blob type (list<uint8>) over the same buffers, no copy."""
    import pyarrow as pa
    from rerun.encodings import BlobBatch

    binary = binary.cast(pa.binary()) if binary.type != pa.binary() else binary
    if binary.offset or binary.null_count:
        binary = pa.concat_arrays([binary])                      # a fresh, unsliced array
    _, offsets, values = binary.buffers()
    n = len(binary)
    return pa.ListArray.from_arrays(pa.Array.from_buffers(pa.int32(), n + 1, [None, offsets]),
                                    pa.Array.from_buffers(pa.uint8(), int(np.frombuffer(offsets, np.int32)[n]),
                                                          [None, values]),
                                    type=BlobBatch._ARROW_DATATYPE)


def _rank_keys(ns: np.ndarray) -> list[tuple[int, int]]:
    """(log time, how many earlier messages share it) for sorted times."""
    keys, last, rank = [], None, 0
    for t in ns.tolist():
        rank = rank + 1 if t == last else 0
        keys.append((t, rank))
        last = t
    return keys


# ===================================================================================== mapping
@dataclass
class Send:
    """One thing to send: columns over `times` (timeline → values), or a static archetype."""

    entity: str
    columns: Any = None                                  # rr ComponentColumnList (or a list of them)
    times: dict[str, np.ndarray] = field(default_factory=dict)
    static: Any = None                                   # an archetype, or a list of archetypes

    @property
    def rows(self) -> int:
        return 0 if self.static is not None else len(next(iter(self.times.values())))


@dataclass
class Throw:
    index: int
    start: float                     # its first message
    end: float                       # the next throw's start (inf for the last)
    t_ref: float                     # throw_time zero: the release command
    plan: dict | None = None
    plan_t: float | None = None
    result: dict | None = None


@dataclass
class SessionData:
    path: Path
    messages: dict[str, list[dict[str, Any]]]     # low-rate channels: decoded dicts (read_session)
    columns: dict[str, dict[str, Any]]            # high-rate channels: arrays (read_session)
    rig: dict
    metadata: dict[str, dict[str, str]]
    throws: list[Throw]
    robot: str = "none"        # set by build(): where the robot's links came from


def session_data(log: SessionLog, decoded: tuple[dict, dict] | None = None) -> SessionData:
    messages, columns = read_session(log) if decoded is None else decoded
    rig: dict = {}
    raw = log.attachments.get("rig.toml")
    if raw:
        try:
            rig = tomllib.loads(raw.decode())
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            rig = {}
    return SessionData(log.path, messages, columns, rig, log.metadata, _throws(messages, columns))


def _throws(msgs: dict[str, list[dict]], columns: dict[str, dict[str, Any]]) -> list[Throw]:
    first: dict[int, float] = {}

    def seen(k, t) -> None:
        if isinstance(k, int) and not isinstance(k, bool) and k >= 0:
            first[k] = min(first.get(k, t), t)

    for ms in msgs.values():
        for m in ms:
            seen(m.get("throw"), float(m["t"]))
    for c in columns.values():
        ks = c.get("throw")
        if ks is None:
            continue
        ks = np.asarray([-1 if k is None else k for k in ks], np.int64)
        for k in np.unique(ks[ks >= 0]):
            seen(int(k), float(np.asarray(c["t"])[ks == k].min()))
    order = sorted(first, key=lambda k: (first[k], k))
    plans = {m["throw"]: m for m in msgs.get("/throw/plan", [])}
    results = {m["throw"]: m for m in msgs.get("/throw/result", [])}
    opens = {}
    for m in msgs.get("/gripper/command", []):
        if m.get("command") == "open":
            opens.setdefault(m.get("throw"), float(m["t"]))
    out = []
    for i, k in enumerate(order):
        plan = plans.get(k)
        start = first[k]
        end = first[order[i + 1]] if i + 1 < len(order) else math.inf
        if k in opens:
            t_ref = opens[k]
        elif plan is not None and isinstance(plan["plan"].get("t_release_command"), (int, float)):
            t_ref = float(plan["t"]) + float(plan["plan"]["t_release_command"])
        else:
            t_ref = start
        out.append(Throw(k, start, end, t_ref, None if plan is None else plan["plan"],
                         None if plan is None else float(plan["t"]),
                         None if k not in results else results[k]["result"]))
    return out


def _times(d: SessionData, t: np.ndarray, throw: np.ndarray | None = None, *, per_throw: bool = False
           ) -> dict[str, np.ndarray]:
    """`time` always; `throw` where `throw` (−1 = none) says; `throw_time` too when `per_throw`. Callers pass
    rows of one throw (or none) when per_throw/throw is given, so every row has every timeline."""
    out = {"time": np.asarray(t, float)}
    if throw is not None:
        throw = np.asarray(throw, np.int64)
        out["throw"] = throw
        if per_throw:
            ref = {th.index: th.t_ref for th in d.throws}
            out["throw_time"] = out["time"] - np.array([ref[int(k)] for k in throw], float)
    return out


def _split_by_throw(d: SessionData, t: np.ndarray, given: list | None = None) -> list[tuple[int | None, np.ndarray]]:
    """Row indices grouped by throw: the message's own `throw` where it has one, else the throw whose window
    [start, next start) holds t; None for rows before the first throw."""
    t = np.asarray(t, float)
    if given is not None and all(isinstance(k, int) for k in given):
        ks = np.asarray(given, np.int64)
    else:
        starts = np.array([th.start for th in d.throws], float)
        idx = np.searchsorted(starts, t, side="right") - 1
        ks = np.where(idx >= 0, np.array([th.index for th in d.throws] + [-1], np.int64)[idx], -1)
        if given is not None:
            ks = np.array([g if isinstance(g, int) else k for g, k in zip(given, ks)], np.int64)
    groups = []
    for k in np.unique(ks):
        rows = np.nonzero(ks == k)[0]
        groups.append((None if k < 0 else int(k), rows))
    return groups


def _send(d: SessionData, out: list[Send], entity: str, t, columns_of: Callable[[np.ndarray], Any], *,
          given: list | None = None, per_throw: bool = False) -> None:
    """Rows at times `t` as columns, one Send per throw (rows before the first throw: `time` only), so every
    row of a Send has the same timelines; `per_throw` adds throw_time."""
    t = np.asarray(t, float)
    if t.size == 0:
        return
    for k, rows in _split_by_throw(d, t, given):
        if k is None:
            out.append(Send(entity, columns_of(rows), _times(d, t[rows])))
        else:
            out.append(Send(entity, columns_of(rows), _times(d, t[rows], np.full(rows.size, k), per_throw=per_throw)))


def build(d: SessionData) -> Iterator[Send]:
    """Everything to send for the session, in order; a generator, so Rerun encodes and writes the first items
    (the images, the bulk of the bytes) on its own thread while the rest is still being mapped."""
    import rerun as rr

    yield Send("/world", static=rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    floor_z = float(d.rig.get("workspace", {}).get("floor_z_m", 0.0))
    yield Send("/world/floor", static=rr.Boxes3D(centers=[[1.0, 0.0, floor_z - 0.005]], half_sizes=[[2.0, 2.0, 0.005]],
                                                 colors=[(110, 110, 110, 255)], fill_mode="solid"))
    for part in (_camera, _joints, _robot, _throws_3d, _events, _log):
        yield from part(d)


def _joints(d: SessionData) -> list[Send]:
    import rerun as rr

    out: list[Send] = []
    for topic, which, rgb in ((MEASURED, "measured", _MEASURED_RGB), (COMMANDED, "commanded", _COMMANDED_RGB)):
        c = d.columns.get(topic)
        if c is None:
            continue
        t = c["t"]
        for key, unit in (("q", "rad"), ("qd", "rad/s")):
            v = c.get(key)
            if v is None:
                continue
            for j in range(v.shape[1]):
                entity = f"/arm/{key}/{_joint(j)}/{which}"
                out.append(Send(entity, static=rr.SeriesLines(names=f"{which} {key} ({unit})", colors=[rgb],
                                                              widths=1.5 if which == "measured" else 1.0)))
                out.append(Send(entity, rr.Scalars.columns(scalars=v[:, j]), _times(d, t)))
            if topic == MEASURED and key == "q":
                out += _per_throw_q(d, t, v)
    return out


def _per_throw_q(d: SessionData, t: np.ndarray, q: np.ndarray) -> list[Send]:
    """Measured q of each throw on throw_time (and throw): the plots where throws line up."""
    import rerun as rr

    out: list[Send] = []
    palette = _palette(len(d.throws))
    for th, rgb in zip(d.throws, palette):
        rows = np.nonzero((t >= th.start) & (t < th.end))[0]
        if rows.size == 0:
            continue
        times = _times(d, t[rows], np.full(rows.size, th.index), per_throw=True)
        for j in range(q.shape[1]):
            entity = f"/throws/{th.index}/q/{_joint(j)}"
            out.append(Send(entity, static=rr.SeriesLines(names=f"throw {th.index}", colors=[rgb])))
            out.append(Send(entity, rr.Scalars.columns(scalars=q[rows, j]), times))
    return out


def _joint(j: int) -> str:
    return JOINTS[j] if j < len(JOINTS) else f"joint_{j}"


def _palette(n: int) -> list[tuple[int, int, int]]:
    import colorsys
    return [tuple(int(255 * c) for c in colorsys.hsv_to_rgb((0.61803 * i) % 1.0, 0.75, 0.95)) for i in range(n)]


# ------------------------------------------------------------------ robot
def _tf_columns(d: SessionData) -> tuple[dict[str, Any] | None, str]:
    """The /tf columns, or for a file without /tf the same frames derived from the measured joint state at
    50 Hz by the rig attachment's kinematics (the dicts the recorder itself would have written)."""
    tf = d.columns.get(TF)
    if tf is not None and len(tf["t"]):
        return tf, "tf"
    measured = d.columns.get(MEASURED)
    if measured is None or "q" not in measured or not len(measured["t"]):
        return None, "none"
    from throwctl.plan.kinematics import SerialArm
    from throwctl.record.codecs import tf_message

    arm = d.rig.get("arm", {})
    model = SerialArm.ur5e(base_position=arm.get("base_position_m", (0.0, 0.0, 0.0)),
                           tool_length=float(arm.get("tool_length_m", 0.15)))
    t_all, q_all = measured["t"], measured["q"]
    slots = np.floor(t_all / TF_PERIOD_S + 1e-6)                 # the first sample in each 20 ms slot
    keep = np.nonzero(np.r_[True, slots[1:] != slots[:-1]])[0]
    msgs = [tf_message(model.poses(q_all[i]))["transforms"] for i in keep]
    flat = [tf for m in msgs for tf in m]
    return {"t": t_all[keep], "row": np.repeat(np.arange(len(msgs)), [len(m) for m in msgs]),
            "parent": np.asarray([tf["parent"] for tf in flat], dtype=object),
            "child": np.asarray([tf["child"] for tf in flat], dtype=object),
            "translation": np.asarray([tf["translation"] for tf in flat], float).reshape(-1, 3),
            "rotation": np.asarray([tf["rotation_xyzw"] for tf in flat], float).reshape(-1, 4)}, "fk"


def _quat_to_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 4) xyzw → (n, 3, 3)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    n = np.maximum(np.sqrt(x * x + y * y + z * z + w * w), 1e-300)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _robot(d: SessionData) -> list[Send]:
    import rerun as rr

    tf, d.robot = _tf_columns(d)
    if tf is None:
        return []
    # Frames by name: their parent (the first one given), the messages that carry them, their transforms.
    n_msgs = len(tf["t"])
    parent: dict[str, str] = {}
    rows: dict[str, np.ndarray] = {}
    trans: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    children = tf["child"]
    for c in dict.fromkeys(children.tolist()):
        sel = np.nonzero(children == c)[0]
        parent[c] = tf["parent"][sel[0]]
        rows[c], trans[c], rot[c] = tf["row"][sel], tf["translation"][sel], tf["rotation"][sel]
    roots = {p for p in parent.values() if p not in parent}
    paths: dict[str, str] = {r: "/world/robot" if r == "world" else f"/world/robot/{r}" for r in roots}

    def path(f: str, depth: int = 0) -> str:
        if f not in paths:
            paths[f] = "/world/robot/" + f if depth > 64 else f"{path(parent[f], depth + 1)}/{f}"
        return paths[f]

    t = tf["t"]
    out: list[Send] = []
    for f in parent:
        idx, tr, qu = rows[f], trans[f], rot[f]
        entity = path(f)
        out.append(Send(entity, static=rr.TransformAxes3D(0.06 if f != "tcp" else 0.1)))
        _send(d, out, entity, t[idx],
              lambda r, tr=tr, qu=qu: rr.Transform3D.columns(translation=tr[r], quaternion=qu[r]))
    # The links in the world: compose the chain for messages that carry every frame (the recorder's always do).
    full = [f for f in parent if len(rows[f]) == n_msgs and np.array_equal(rows[f], np.arange(n_msgs))]
    if not full:
        return out
    world_p: dict[str, np.ndarray] = {r: np.zeros((n_msgs, 3)) for r in roots}
    world_r: dict[str, np.ndarray] = {r: np.tile(np.eye(3), (n_msgs, 1, 1)) for r in roots}

    def pose(f: str, depth: int = 0):
        if f not in world_p:
            if f not in full or depth > 64:
                return None
            up = pose(parent[f], depth + 1)
            if up is None:
                return None
            pr, pp = up
            tr, qu = trans[f], rot[f]
            world_p[f] = pp + np.einsum("nij,nj->ni", pr, tr)
            world_r[f] = pr @ _quat_to_matrices(qu)
        return world_r[f], world_p[f]

    edges = [(parent[f], f) for f in full if pose(f) is not None]
    if not edges:
        return out
    seg = np.stack([np.stack([world_p[a], world_p[b]], 1) for a, b in edges], 1)   # (n, edges, 2, 3)
    pts = np.stack([world_p[b] for _, b in edges], 1)                               # (n, edges, 3)
    m_e = len(edges)
    out.append(Send("/world/robot/links", static=rr.LineStrips3D.from_fields(radii=0.02, colors=[(190, 190, 200)])))
    out.append(Send("/world/robot/joints", static=rr.Points3D.from_fields(radii=0.03, colors=[(60, 60, 70)])))
    _send(d, out, "/world/robot/links", t,
          lambda r: rr.LineStrips3D.columns(strips=seg[r].reshape(-1, 2, 3)).partition([m_e] * len(r)))
    _send(d, out, "/world/robot/joints", t,
          lambda r: rr.Points3D.columns(positions=pts[r].reshape(-1, 3)).partition([m_e] * len(r)))
    return out


# ------------------------------------------------------------------ throws in the cell
def _z_to(normal) -> list[float]:
    """Quaternion xyzw turning +z onto `normal`."""
    n = np.asarray(normal, float)
    n = n / (np.linalg.norm(n) or 1.0)
    c = float(n[2])
    if c < -1 + 1e-12:
        return [1.0, 0.0, 0.0, 0.0]
    axis = np.cross([0.0, 0.0, 1.0], n)
    w = math.sqrt((1 + c) / 2)
    s = 1 / (2 * w)
    return [float(axis[0] * s), float(axis[1] * s), float(axis[2] * s), w]


def _one(d: SessionData, th: Throw, t: float) -> dict[str, np.ndarray]:
    return _times(d, np.array([t]), np.array([th.index]), per_throw=True)


def _throws_3d(d: SessionData) -> list[Send]:
    import rerun as rr

    out: list[Send] = []
    ball_r = float(d.rig.get("projectile", {}).get("radius_m", 0.033))
    poses: dict[int, list[dict]] = defaultdict(list)
    for m in d.messages.get("/projectile/pose", []):
        poses[m["throw"]].append(m)
    detections = {m["throw"]: m for m in d.messages.get(DETECTION, [])}
    palette = _palette(len(d.throws))
    for th, rgb in zip(d.throws, palette):
        base = f"/world/throws/{th.index}"
        label = f"throw {th.index}"
        p = th.plan
        if p is not None:
            tp = th.plan_t
            tg = p.get("target") or {}
            if "position" in tg:
                r = float(tg.get("radius", 0.15))
                out.append(Send(f"{base}/target", rr.Ellipsoids3D.columns(
                    centers=[tg["position"]], half_sizes=[[r, r, 0.004]],
                    quaternions=[_z_to(tg.get("normal", (0, 0, 1)))], colors=[(*rgb, 110)], fill_mode=["solid"],
                    labels=[f"target {th.index}"]), _one(d, th, tp)))
            rel = p.get("release") or {}
            if "position" in rel:
                out.append(Send(f"{base}/release/point", rr.Points3D.columns(
                    positions=[rel["position"]], radii=[0.025], colors=[rgb]), _one(d, th, tp)))
                if "velocity" in rel:
                    v = np.asarray(rel["velocity"], float)
                    text = f"{np.linalg.norm(v):.2f} m/s"
                    if isinstance(rel.get("elevation_deg"), (int, float)):
                        text += f" at {rel['elevation_deg']:.0f}°"
                    out.append(Send(f"{base}/release/velocity", rr.Arrows3D.columns(
                        origins=[rel["position"]], vectors=[(v * ARROW_S).tolist()], colors=[rgb], radii=[0.008],
                        labels=[text]), _one(d, th, tp)))
            if p.get("predicted_landing") is not None:
                out.append(Send(f"{base}/predicted_landing", rr.Points3D.columns(
                    positions=[p["predicted_landing"]], radii=[0.015], colors=[(255, 255, 255)],
                    labels=["predicted"]), _one(d, th, tp)))
        ps = poses.get(th.index, [])
        if ps:
            t = np.fromiter((m["t"] for m in ps), float, len(ps))
            xyz = np.array([m["position"] for m in ps], float)
            out.append(Send(f"{base}/ball", static=rr.Points3D.from_fields(radii=ball_r, colors=[rgb])))
            out.append(Send(f"{base}/ball", rr.Points3D.columns(positions=xyz),
                            _times(d, t, np.full(t.size, th.index), per_throw=True)))
            out.append(Send(f"{base}/trajectory", rr.LineStrips3D.columns(
                strips=[xyz], colors=[rgb], radii=[0.006], labels=[label]), _one(d, th, float(t[-1]))))
        det_msg = detections.get(th.index)
        res = th.result or {}
        truth = res.get("landing_truth")
        t_truth = None
        if truth is not None:
            t_truth = _result_t(d, th)
        elif det_msg is not None and det_msg.get("truth") is not None:
            truth, t_truth = det_msg["truth"], float(det_msg["t"])
        if truth is not None:
            out.append(Send(f"{base}/landing/truth", rr.Points3D.columns(
                positions=[truth], radii=[0.02], colors=[(40, 220, 80)], labels=["truth"]), _one(d, th, t_truth)))
        cam_point, t_cam = None, None
        if det_msg is not None:
            det = det_msg.get("detection") or {}
            if det.get("found") and det.get("point_world") is not None:
                cam_point, t_cam = det["point_world"], float(det_msg["t"])
        elif res.get("landing_camera") is not None:
            cam_point, t_cam = res["landing_camera"], _result_t(d, th)
        if cam_point is not None:
            err = res.get("error_m")
            text = "camera" if not isinstance(err, (int, float)) else f"camera: {err * 1e3:.1f} mm from target"
            out.append(Send(f"{base}/landing/camera", rr.Points3D.columns(
                positions=[cam_point], radii=[0.02], colors=[(230, 60, 200)], labels=[text]), _one(d, th, t_cam)))
    return out


def _result_t(d: SessionData, th: Throw) -> float:
    for m in d.messages.get("/throw/result", []):
        if m["throw"] == th.index:
            return float(m["t"])
    return th.start


# ------------------------------------------------------------------ camera
def _camera(d: SessionData) -> list[Send]:
    import rerun as rr

    from throwctl.record.codecs import quaternion_xyzw

    out: list[Send] = []
    cals = [m for m in d.messages.get(CALIBRATION, []) if isinstance(m.get("calibration"), dict)]
    posed = [m for m in cals if m["calibration"].get("camera_pose_world") and m["calibration"].get("intrinsics")]
    if posed:
        tr, qu, pin = [], [], []
        for m in posed:
            c = m["calibration"]
            pose, intr = c["camera_pose_world"], c["intrinsics"]
            tr.append(pose["translation"])
            qu.append(quaternion_xyzw(np.asarray(pose["rotation"], float)))
            pin.append(intr)
        t = [float(m["t"]) for m in posed]
        out.append(Send("/world/camera", static=rr.Pinhole.from_fields(camera_xyz=rr.ViewCoordinates.RDF,
                                                                        image_plane_distance=0.3)))
        _send(d, out, "/world/camera", t, lambda r: [
            *rr.Transform3D.columns(translation=np.asarray(tr, float)[r], quaternion=np.asarray(qu, float)[r]),
            *rr.Pinhole.columns(image_from_camera=[_k(pin[i]) for i in r],
                                resolution=[[pin[i]["width"], pin[i]["height"]] for i in r])],
              given=[m.get("throw") for m in posed])
    images = d.columns.get(IMAGE)
    img_t, img_k = np.zeros(0), []
    if images is not None and len(images["t"]):
        import pyarrow as pa

        img_t, img_k, blob = images["t"], images["throw"], images["blob"]
        media = [_MEDIA.get(str(f).lower(), "image/jpeg") for f in images["format"]]
        def frames(r: np.ndarray):
            contiguous = r[-1] - r[0] + 1 == len(r) and np.all(np.diff(r) == 1)
            part = blob.slice(int(r[0]), len(r)) if contiguous else blob.take(pa.array(r))    # slice: no copy
            return rr.EncodedImage.columns(blob=part, media_type=[media[i] for i in r])

        _send(d, out, "/world/camera/image", img_t, frames, given=img_k)
    # The detected landing on the image, from the detection until the next throw's first frame.
    for m in d.messages.get(DETECTION, []):
        det = m.get("detection") or {}
        px = det.get("pixel")
        if not det.get("found") or px is None:
            continue
        k, t_det = m.get("throw"), float(m["t"])
        th = next((x for x in d.throws if x.index == k), None)
        if th is None:
            continue
        conf = det.get("confidence")
        text = f"landing {k}" + ("" if not isinstance(conf, (int, float)) else f" ({conf:.2f})")
        out.append(Send("/world/camera/image/landing", rr.Points2D.columns(
            positions=[px[:2]], radii=[8.0], colors=[(230, 60, 200)], labels=[text]),
            _times(d, np.array([t_det]), np.array([k]))))
        later = [i for i in range(len(img_t)) if img_t[i] > t_det and img_k[i] != k]
        if later:
            i = later[0]
            kk = img_k[i] if isinstance(img_k[i], int) else k
            out.append(Send("/world/camera/image/landing", rr.Clear.columns(is_recursive=[False]),
                            _times(d, np.array([img_t[i]]), np.array([kk]))))
    return out


def _k(intr: dict) -> np.ndarray:
    return np.array([[intr["fx"], 0.0, intr["cx"]], [0.0, intr["fy"], intr["cy"]], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------ events and logs
def _events(d: SessionData) -> list[Send]:
    import rerun as rr

    ev: list[tuple[float, int | None, str, str]] = []     # t, throw, level, text
    grip: list[tuple[float, int | None, str]] = []
    obj: list[tuple[float, int | None, str]] = []
    for th in d.throws:
        p = th.plan
        if p is not None:
            tg = (p.get("target") or {}).get("position")
            rel = p.get("release") or {}
            text = f"throw {th.index} planned: target {_fmt(tg)}"
            if isinstance(rel.get("speed"), (int, float)):
                text += f", release {rel['speed']:.2f} m/s"
            if isinstance(rel.get("elevation_deg"), (int, float)):
                text += f" at {rel['elevation_deg']:.0f}°"
            if isinstance(p.get("flight_time_s"), (int, float)):
                text += f", flight {p['flight_time_s']:.2f} s"
            ev.append((th.plan_t, th.index, "INFO", text))
    for m in d.messages.get("/gripper/command", []):
        cmd = str(m.get("command"))
        ev.append((float(m["t"]), m.get("throw"), "INFO", f"throw {m.get('throw')}: gripper {cmd}"
                   + (" (release command)" if cmd == "open" else "")))
        grip.append((float(m["t"]), m.get("throw"), "open" if cmd == "open" else "closed"))
    for m in d.messages.get("/gripper/release", []):
        ev.append((float(m["t"]), m.get("throw"), "INFO",
                   f"throw {m.get('throw')}: object released ({m.get('source', '?')})"))
        obj.append((float(m["t"]), m.get("throw"), "in flight"))
    stats = {m["throw"]: m for m in d.messages.get("/loop/stats", [])}
    for m in d.messages.get("/throw/result", []):
        r = m.get("result") or {}
        k = m.get("throw")
        err = r.get("error_m")
        text = (f"throw {k}: {'hit' if r.get('hit') else 'miss'}, landing {_fmt(r.get('landing'))} "
                f"({r.get('landing_source', '?')})")
        if isinstance(err, (int, float)):
            text += f", {err * 1e3:.1f} mm from the target"
        s = stats.get(k)
        if s is not None:
            text += f"; loop {s.get('cycles')} cycles, {s.get('missed_deadlines')} missed"
        ev.append((float(m["t"]), k, "INFO" if r.get("hit") else "WARN", text))
        if r.get("landing") is not None or r.get("landing_truth") is not None:
            obj.append((float(m["t"]), k, "landed"))
    out: list[Send] = []
    if grip:
        out.append(Send("/gripper", static=rr.StateConfiguration(values=["open", "closed"], labels=["open", "closed"],
                                                                 colors=[0x4CAF50FF, 0xEF5350FF])))
    if obj:
        out.append(Send("/projectile/state", static=rr.StateConfiguration(
            values=["in flight", "landed"], colors=[0xFFA726FF, 0x42A5F5FF])))
    ev.sort(key=lambda e: e[0])
    if ev:
        _send(d, out, "/events", [e[0] for e in ev],
              lambda r: rr.TextLog.columns(text=[ev[i][3] for i in r], level=[ev[i][2] for i in r]),
              given=[e[1] for e in ev], per_throw=True)
    for entity, states in (("/gripper", grip), ("/projectile/state", obj)):
        states.sort(key=lambda e: e[0])
        if states:
            _send(d, out, entity, [e[0] for e in states],
                  lambda r, states=states: rr.StateChange.columns(state=[states[i][2] for i in r]),
                  given=[e[1] for e in states], per_throw=True)
    return out


def _log(d: SessionData) -> list[Send]:
    import rerun as rr

    ms = d.messages.get("/log", [])
    if not ms:
        return []
    out: list[Send] = []
    text = [str(m.get("text", "")) for m in ms]
    level = [_LEVELS.get(str(m.get("level", "info")).lower(), str(m.get("level", "info")).upper()) for m in ms]
    _send(d, out, "/log", [float(m["t"]) for m in ms],
          lambda r: rr.TextLog.columns(text=[text[i] for i in r], level=[level[i] for i in r]), per_throw=True)
    return out


def _fmt(v) -> str:
    if v is None:
        return "none"
    try:
        return "(" + ", ".join(f"{float(x):.3f}" for x in v) + ")"
    except (TypeError, ValueError):
        return str(v)


# ------------------------------------------------------------------ layout
def blueprint(d: SessionData):
    """The stored default layout: the cell, the camera, gripper/object lanes, joint plots, events and log."""
    import rerun.blueprint as rrb

    n_joints = max((c["q"].shape[1] for c in (d.columns.get(MEASURED), d.columns.get(COMMANDED))
                    if c is not None and "q" in c), default=0)
    joints = [_joint(j) for j in range(n_joints)]

    def plots(key: str, unit: str):
        return [rrb.TimeSeriesView(origin=f"/arm/{key}/{j}", name=f"{j} {key} ({unit})") for j in joints]

    lined_up = []
    if d.columns.get(MEASURED) is not None and d.throws:
        lined_up = [rrb.TimeSeriesView(origin="/", contents=[f"+ /throws/{th.index}/q/{j}" for th in d.throws],
                                       name=f"{j} q per throw (timeline throw_time)") for j in joints]
    tabs = [rrb.Grid(*v, name=n) for v, n in ((plots("q", "rad"), "joint q: measured vs commanded"),
                                             (plots("qd", "rad/s"), "joint qd: measured vs commanded"),
                                             (lined_up, "throws lined up")) if v]
    right = rrb.Vertical(rrb.Spatial2DView(origin="/world/camera", name="Landing camera"),
                         rrb.StateTimelineView(origin="/", contents=["+ /gripper", "+ /projectile/state"],
                                               name="Gripper and object"), row_shares=[3, 1])
    top = rrb.Horizontal(rrb.Spatial3DView(origin="/world", name="Cell"), right, column_shares=[3, 2])
    events = rrb.TextLogView(origin="/", contents=["+ /events", "+ /log"], name="Events and log")
    bottom = rrb.Horizontal(rrb.Tabs(*tabs), events, column_shares=[3, 2]) if tabs else events
    return rrb.Blueprint(rrb.Vertical(top, bottom, row_shares=[3, 2]), rrb.TimePanel(timeline="time"),
                         collapse_panels=False)


# ===================================================================================== the shell
def _write_rrd(d: SessionData, sends: Iterator[Send], out: Path) -> dict[str, int]:
    """Send everything to `out` through a temporary file next to it, renamed into place only when complete
    (a failure removes it). Returns entity path → rows sent; ViewError if nothing but static data was."""
    import rerun as rr

    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    rows: dict[str, int] = defaultdict(int)
    rec = None
    try:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        rec.save(tmp, default_blueprint=blueprint(d))
        rec.send_recording_name(d.path.name)
        for name, record in d.metadata.items():
            if record:
                rec.send_property(re.sub(r"[^A-Za-z0-9_.-]", "_", name), rr.AnyValues(**record))
        for s in sends:
            if s.static is not None:
                rec.log(s.entity, *(s.static if isinstance(s.static, list) else [s.static]), static=True)
                continue
            idx = [rr.TimeColumn(name, sequence=v) if name == "throw" else rr.TimeColumn(name, duration=_ns(v))
                   for name, v in s.times.items()]
            rec.send_columns(s.entity, indexes=idx, columns=s.columns)
            rows[s.entity] += s.rows
        if not rows:
            raise ViewError(f"{d.path}: none of the session's topics can be shown "
                            f"({', '.join(sorted({*d.messages, *d.columns}))})")
        rec.flush()
        rec.disconnect()
        rec = None
        if tmp.stat().st_size == 0:
            raise ViewError(f"{d.path}: Rerun wrote an empty file")
        os.replace(tmp, out)
    except BaseException:
        if rec is not None:
            try:
                rec.disconnect()
            except Exception:
                pass
        tmp.unlink(missing_ok=True)
        raise
    return dict(rows)


def _ns(seconds: np.ndarray) -> np.ndarray:
    """Seconds → timedelta64[ns], rounded like the MCAP log times (Rerun truncates float seconds)."""
    return np.round(np.asarray(seconds, float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def convert(path: str | os.PathLike[str], out: str | os.PathLike[str]) -> ViewReport:
    """Read the session, map it, write `out` (.rrd with the stored layout). No viewer."""
    start = time.perf_counter()
    p = Path(path)
    log = open_session(p)
    messages, columns = read_session(log)
    n = sum(log.summary.values())
    if n == 0:
        raise ViewError(f"{p}: the session has no messages; nothing to view")
    d = session_data(log, (messages, columns))
    rows = _write_rrd(d, build(d), Path(out))
    skipped = {t: c for t, c in log.summary.items()
               if c and (t not in _USED or (t not in messages and t not in columns and t != IMAGE_META))}
    return ViewReport(session=p, output=Path(out), url=None, messages=n, throws=len(d.throws), robot=d.robot,
                      rows=rows, skipped=skipped, seconds=time.perf_counter() - start)


def view(path: str | os.PathLike[str], save: str | os.PathLike[str] | None = None, serve: bool = False, *,
         port: int | None = None, web_port: int | None = None, on_ready: Callable[[str], None] | None = None,
         startup_timeout_s: float = STARTUP_TIMEOUT_S) -> ViewReport:
    """`throwctl view`. With `save` only: write the .rrd and return. Otherwise start the viewer on the .rrd
    (the saved one, or a temporary one removed afterwards), bound to 127.0.0.1: the native viewer window, or
    with `serve` the web viewer (`on_ready(url)` is called once it listens; default: the URL on stderr) — and
    block until the viewer exits or Ctrl-C/SIGTERM, then stop the viewer's process group.

    Raises SessionLogError (unreadable file) or ViewError (empty session, no display, viewer failed); either
    way no output file is left behind."""
    if save is not None and not serve:
        return convert(path, save)
    if not serve and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewError("no display (DISPLAY/WAYLAND_DISPLAY unset) for the native viewer: use --serve for the "
                        "web viewer on 127.0.0.1, or --save OUT.rrd")
    with tempfile.TemporaryDirectory(prefix="throwctl-view-") as tmp:
        out = Path(save) if save is not None else Path(tmp) / (Path(path).stem + ".rrd")
        report = convert(path, out)
        url = _run_viewer(out, serve, port, web_port, on_ready, startup_timeout_s, Path(tmp))
        return ViewReport(**{**report.__dict__, "output": Path(save) if save is not None else None, "url": url})


# ------------------------------------------------------------------ the viewer process
def viewer_binary() -> str:
    """The real viewer executable shipped in rerun-sdk (the `rerun` on PATH is a Python wrapper: killing it
    would leave the viewer running)."""
    try:
        import rerun_cli
    except ImportError as e:
        raise ViewError(f"the Rerun viewer is not installed (rerun-sdk): {e}") from None
    exe = Path(rerun_cli.__file__).resolve().parent / "rerun"
    if not os.access(exe, os.X_OK):
        raise ViewError(f"{exe}: the Rerun viewer binary is missing or not executable")
    return str(exe)


def free_port(host: str = BIND) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    try:
        with socket.create_connection((BIND, port), timeout=0.2):
            return True
    except OSError:
        return False


def _last_line(path: Path) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", ln).strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    errors = [ln for ln in lines if "error" in ln.lower()]
    return (errors or lines or [""])[-1][:300]


def _exited(rc: int, log_path: Path) -> str:
    if rc < 0:
        return f"the Rerun viewer was killed by signal {-rc}"
    return f"the Rerun viewer exited ({rc}): {_last_line(log_path)}"


def _unwind_on_termination() -> dict:
    """SIGTERM and SIGHUP unwind like Ctrl-C while the viewer runs (so its process group is stopped), unless
    they are ignored or handled already; main thread only. Returns the handlers to restore."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def _raise(signum, frame):
        raise KeyboardInterrupt

    restore = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(sig) is signal.SIG_DFL:
            restore[sig] = signal.signal(sig, _raise)
    return restore


def _stop(proc: subprocess.Popen, timeout: float = 3.0) -> None:
    """SIGTERM the viewer's process group (it ignores SIGINT), SIGKILL if it lingers."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout)
            break
        except subprocess.TimeoutExpired:
            continue
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        pass


def _run_viewer(rrd: Path, serve: bool, port: int | None, web_port: int | None,
                on_ready: Callable[[str], None] | None, timeout: float, tmp: Path) -> str | None:
    port = port or free_port()
    args = [viewer_binary(), str(rrd), "--bind", BIND, "--port", str(port)]
    url = None
    if serve:
        web_port = web_port or free_port()
        limit_gib = max(1, math.ceil(2 * rrd.stat().st_size / 2**30))
        args += ["--serve-web", "--web-viewer-port", str(web_port), "--server-memory-limit", f"{limit_gib}GiB"]
        url = (f"http://{BIND}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{BIND}%3A{port}%2Fproxy")
    log_path = tmp / "viewer.log"
    restore = _unwind_on_termination()
    try:
        with open(log_path, "wb") as log_file:
            proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log_file, stderr=log_file,
                                    start_new_session=True)
        try:
            deadline = time.monotonic() + timeout
            ready_port = web_port if serve else port
            while not _listening(ready_port):
                if proc.poll() is not None:
                    raise ViewError(_exited(proc.returncode, log_path))
                if time.monotonic() > deadline:
                    raise ViewError(f"the Rerun viewer did not listen on {BIND}:{ready_port} within {timeout:.0f} s")
                time.sleep(0.05)
            if serve:
                (on_ready or (lambda u: print(f"Rerun web viewer: {u}  (Ctrl-C to stop)", file=sys.stderr,
                                              flush=True)))(url)
            # Poll rather than wait(): a signal taken by one of the Rerun SDK's threads does not interrupt a
            # blocking wait in the main thread, so its handler (Ctrl-C) would only run once the viewer exits.
            while proc.poll() is None:
                time.sleep(0.1)
            if proc.returncode != 0:
                raise ViewError(_exited(proc.returncode, log_path))
        except KeyboardInterrupt:
            pass
        finally:
            _stop(proc)
    finally:
        for sig, handler in restore.items():
            signal.signal(sig, handler)
    return url
