"""Reading a session file into the mapping's input in one pass (`read_session` says why not `SessionLog.messages()`)."""
from __future__ import annotations

import re
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from throwctl.record import codecs
from throwctl.record.reader import SessionLog, SessionLogError, check_messages
from throwctl.record.topics import (CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_META, IMAGE_META_TOPIC, IMAGE_TOPIC,
                                    TACTILE_IMAGE_META_TOPIC, TACTILE_IMAGE_TOPIC, TF_TOPIC)

MEASURED, COMMANDED = "/arm/joint_state/measured", "/arm/joint_state/commanded"
# topics the mapping reads; anything else in a file is counted in ViewReport.skipped
USED = {MEASURED, COMMANDED, IMAGE_TOPIC, IMAGE_META_TOPIC, CALIBRATION_TOPIC, DETECTION_TOPIC, TF_TOPIC,
        "/gripper/command", "/gripper/release", "/projectile/pose", "/throw/plan", "/throw/result", "/loop/stats",
        "/log", TACTILE_IMAGE_TOPIC, TACTILE_IMAGE_META_TOPIC, "/tactile/probe"}
_JOINT_FIELDS = {MEASURED: ("q", "qd"), COMMANDED: ("q", "qd", "qdd")}


def read_session(log: SessionLog) -> tuple[dict[str, list[dict[str, Any]]], dict[str, dict[str, Any]]]:
    """The whole session in one pass: (messages, columns).

    `messages`: topic → decoded dicts in log-time order, as `SessionLog.messages()` gives them, for the
    low-rate channels. `columns`: the high-rate channels as arrays, the same values without a dict per message:

    * joint states: ``t`` (n,), ``q``/``qd``[/``qdd``] (n, joints), ``throw`` (n,) with −1 where it has none;
    * ``/tf``: ``t`` (messages,), and per transform ``row`` (its message), ``parent``, ``child``,
      ``translation`` (N, 3), ``rotation`` (N, 4, xyzw);
    * images: ``t``, ``blob`` (Arrow list<uint8> arrays, one JPEG per row, chunk after chunk as the file holds
      them: no copy), ``format``, ``frame_id``, and the ``image_meta`` fields ``throw``, ``role``, ``index``.

    Why not `messages()` per topic: it re-reads the file per topic, and even one pass of the Python MCAP reader
    with a dict per message takes ~2 s for a 60 s session. Here Rerun's reader (`rr.chunk.McapReader`) reads
    the records and decodes the Foxglove protobuf channels into Arrow (by the schemas in the file), one reader
    for those channels and one for the rest, at once (view_convert: 2.95/2.77× against 3.6/2.88× with one
    reader, interleaved runs); JSON joint states go through Arrow's JSON parser. It gives no MCAP sequence
    numbers, so a frame meets its metadata by log time (and order among frames of the same time: one write()
    stores both records in turn).
    tests/integration/test_view.py checks all of it against `SessionLog.messages()`."""
    import rerun as rr

    path = str(log.path)
    messages: dict[str, list[dict[str, Any]]] = {}
    columns: dict[str, dict[str, Any]] = {}
    stamps: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}

    def decode(parts: dict[str, list]) -> None:
        for entity, batches in parts.items():
            topic = entity if entity in channels else by_entity.get(entity)
            batches = [b for b in batches if "message_log_time" in b.schema.names]
            if topic is None or not batches:
                continue
            schema_name, encoding = channels[topic]
            try:
                out = _decode_topic(topic, schema_name, encoding, batches)
            except (ValueError, TypeError, KeyError, IndexError) as error:   # pyarrow's errors are ValueErrors
                raise SessionLogError(f"{path}: cannot decode {topic}: {error}") from error
            if out is None:
                continue
            kind, data, ns, n = out
            if kind == "messages":
                check_messages(path, topic, data)
            (messages if kind == "messages" else columns)[topic] = data
            stamps[topic], counts[topic] = ns, n

    try:
        channels: dict[str, tuple[str, str]] = {}
        for c in rr.chunk.McapReader(path).info().channels:
            channels.setdefault(c.topic, (c.schema.name if c.schema is not None else "", c.message_encoding))
        by_entity = {"/" + t.lstrip("/"): t for t in channels}
        # two readers on the two cores: Rerun decodes the protobuf channels (the images: most of the bytes)
        # while the other reader hands over the JSON channels' raw payloads, which are decoded meanwhile
        protobuf = [f"^{re.escape(t)}$" for t, (_, enc) in channels.items() if enc == "protobuf"]
        with ThreadPoolExecutor(1) as pool:
            decoded = (pool.submit(_read_chunks, path, ["protobuf"], include_topic_regex=protobuf)
                       if protobuf else None)
            raw = _read_chunks(path, ["raw"], exclude_topic_regex=protobuf)
            decode(raw)
            decode(decoded.result() if decoded else {})
    except SessionLogError:
        raise
    except Exception as error:                      # the bindings raise plain exceptions (IOError, ValueError)
        raise SessionLogError(f"{path}: cannot read: {error}") from error
    for topic, n in log.summary.items():
        if counts.get(topic, 0) != n and (topic in USED or topic in counts):
            raise SessionLogError(f"{path}: {topic}: read {counts.get(topic, 0)} of the {n} messages the "
                                  "summary counts")
    for image_topic, meta_topic in IMAGE_META.items():
        meta = messages.pop(meta_topic, None)
        images = columns.get(image_topic)
        if images is not None:
            joined = dict(zip(_rank_keys(stamps[meta_topic]), meta)) if meta else {}
            rows = [joined.get(k, {}) for k in _rank_keys(stamps[image_topic])]
            for key in ("throw", "role", "index"):
                if key not in images or any(key in r for r in rows):
                    images[key] = [r.get(key) for r in rows]
    return messages, columns


def _read_chunks(path: str, decoders: list[str], **topics) -> dict[str, list]:
    """Entity path → Arrow record batches of the file's chunks, through Rerun's MCAP reader."""
    import rerun as rr

    parts: dict[str, list] = defaultdict(list)
    for chunk in rr.chunk.McapReader(path, timeline_type="duration_ns", decoders=decoders, **topics).stream():
        parts[chunk.entity_path].append(chunk.to_record_batch())
    return parts


def _decode_topic(topic: str, schema_name: str, encoding: str, batches: list):
    """("messages" | "columns", data, log times ns (sorted), count) for one topic's record batches."""
    import pyarrow as pa

    ns = np.concatenate([b.column("message_log_time").cast(pa.int64()).to_numpy() for b in batches])
    order = np.argsort(ns, kind="stable")
    ns = ns[order]
    names = batches[0].schema.names
    if "McapMessage:data" in names:
        if encoding != "json":
            return None                                           # a protobuf schema Rerun could not decode
        if topic in _JOINT_FIELDS:
            lines, n = _payloads(batches, order, b"\n")
            return "columns", _joint_columns(lines, n, _JOINT_FIELDS[topic]), ns, n
        msgs = codecs.loads_json(b"[" + _payloads(batches, order, b",")[0] + b"]")
        if topic == IMAGE_TOPIC:                                        # format 1 files: JSON frames, base64 data
            return "columns", _image_columns(msgs), ns, len(msgs)
        return "messages", msgs, ns, len(msgs)
    field = f"{schema_name}:message"
    if field not in names:
        return None
    parts = [b.column(field).flatten() for b in batches]
    if np.any(order != np.arange(len(order))):                   # (sorted already, as the recorder writes)
        parts = [pa.concat_arrays(parts).take(pa.array(order))]
    t = ns / 1e9
    if schema_name == "foxglove.CompressedImage" and topic in IMAGE_META:
        # the frames stay in their chunks' buffers: one copy of every JPEG was a quarter of a 60 s session's view
        return "columns", {"t": t, "blob": [_blob_array(p.field("data")) for p in parts],
                           "format": [f for p in parts for f in p.field("format").to_pylist()],
                           "frame_id": [f for p in parts for f in p.field("frame_id").to_pylist()]}, ns, len(t)
    structs = pa.concat_arrays(parts)
    if schema_name == "foxglove.FrameTransforms" and topic == TF_TOPIC:
        tfs = structs.field("transforms")
        flat = tfs.flatten()
        lengths = np.diff(tfs.offsets.to_numpy())
        tr, rot = flat.field("translation"), flat.field("rotation")
        return "columns", tf_columns(t, lengths, flat.field("parent_frame_id").to_pylist(),
                                     flat.field("child_frame_id").to_pylist(),
                                     np.stack([tr.field(a).to_numpy() for a in "xyz"], 1),
                                     np.stack([rot.field(a).to_numpy() for a in "xyzw"], 1)), ns, len(tfs)
    if schema_name == "foxglove.Log" and topic == "/log":
        levels = structs.field("level").field("name").to_pylist()
        return "messages", [{"t": float(ti), "level": (lv or "unknown").lower(), "text": text}
                            for ti, lv, text in zip(t, levels, structs.field("message").to_pylist())], ns, len(t)
    return None


def _payloads(batches: list, order: np.ndarray, sep: bytes) -> tuple[bytes, int]:
    """The raw payloads of a topic's messages in `order`, `sep` between them, and their count: one buffer built
    with numpy (slicing and joining a bytes object per message took half of a 60 s session's joint decode)."""
    values, lengths = [], []
    for b in batches:
        col = b.column("McapMessage:data").flatten()          # one list<uint8> per message
        offsets = col.offsets.to_numpy()
        values.append(col.values.to_numpy(zero_copy_only=False)[offsets[0]:offsets[-1]])
        lengths.append(np.diff(offsets))
    data, length = np.concatenate(values), np.concatenate(lengths)
    if np.any(order != np.arange(len(order))):                   # (sorted already, as the recorder writes)
        start, length = (np.cumsum(length) - length)[order], length[order]
        data = data[np.arange(int(length.sum())) + np.repeat(start - (np.cumsum(length) - length), length)]
    return np.insert(data, np.cumsum(length)[:-1], ord(sep)).tobytes(), len(length)


def _image_columns(msgs: list[dict]) -> dict[str, Any]:
    import base64

    import pyarrow as pa

    data = [m["data"] if isinstance(m["data"], (bytes, bytearray)) else base64.b64decode(m["data"]) for m in msgs]
    out = {"t": np.asarray([m["t"] for m in msgs], float), "blob": [_blob_array(pa.array(data, pa.binary()))],
           "format": [m.get("format", "jpeg") for m in msgs], "frame_id": [m.get("frame_id", "") for m in msgs]}
    for key in ("throw", "role", "index"):
        if any(key in m for m in msgs):
            out[key] = [m.get(key) for m in msgs]
    return out


def _joint_columns(lines: bytes, count: int, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """`count` JSON joint states, one a line → arrays through Arrow's JSON reader (a fifth of json.loads and
    the dicts)."""
    import io

    import pyarrow as pa
    import pyarrow.json as pj

    schema = pa.schema([("t", pa.float64()), ("throw", pa.int64())] + [(k, pa.list_(pa.float64())) for k in keys])
    table = pj.read_json(io.BytesIO(lines), read_options=pj.ReadOptions(block_size=1 << 24),
                         parse_options=pj.ParseOptions(explicit_schema=schema, unexpected_field_behavior="ignore"))
    n = table.num_rows
    if n != count:                                               # (an empty payload is an empty line: skipped)
        raise ValueError(f"{count - n} of the {count} messages are empty")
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


def tf_columns(t: np.ndarray, per_message: np.ndarray | list[int], parent: list, child: list, translation: np.ndarray,
               rotation: np.ndarray) -> dict[str, Any]:
    """The /tf columns: message times, and per transform its message (`row`), frames, translation, rotation
    (xyzw). One layout for the file's /tf and the one robot.py derives from the joints."""
    return {"t": t, "row": np.repeat(np.arange(len(per_message)), per_message),
            "parent": np.asarray(parent, dtype=object), "child": np.asarray(child, dtype=object),
            "translation": translation, "rotation": rotation}
