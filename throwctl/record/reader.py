"""Read a session written by the Recorder back into Python objects.

``open_session(path)`` needs a complete file (footer and summary). A file whose writer was killed has none:
it is refused with SessionLogError ("file has no summary (writer killed?)"), unless ``repair=True``, which
writes the recoverable part next to it (throwctl.record.repair; the original is never touched) and opens
that — ``SessionLog.repaired`` then says how many messages were recovered. Any damaged input gives
SessionLogError with one line naming the file, never another exception.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import MAGIC_SIZE

from ..paths import is_file, other_than_a_file
from . import codecs
from .errors import SessionLogError
from .repair import needs_repair, repair as repair_file
from .topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_META, TOPICS

_MAGIC = b"\x89MCAP0\r\n"
# what every message of throwctl's own JSON channels has (a throw's plan and result also say which throw),
# and readers index by; other fields may be missing in files of earlier formats
_KEYS = {topic: ("t", "throw") if topic.startswith("/throw/") else ("t",)
         for topic, (name, _) in TOPICS.items() if name.startswith("throwctl.")}
# … and what the view and replay read from each message of the low-rate channels
_KEYS |= {"/throw/plan": ("t", "throw", "plan"), "/throw/result": ("t", "throw", "result"),
          "/projectile/pose": ("t", "position"), CALIBRATION_TOPIC: ("t", "calibration"),
          DETECTION_TOPIC: ("t", "detection")}
# What the mcap package lets through on a damaged file: bad lengths, undecodable chunks, dangling ids.
_DAMAGE = (McapError, struct.error, ValueError, KeyError, IndexError, OverflowError, MemoryError, EOFError,
           zstandard.ZstdError, RuntimeError)


@dataclass(frozen=True)
class SessionLog:
    """One recorded session. Messages are decoded on demand by ``messages(topic)``."""

    path: Path
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    summary: dict[str, int]  # topic → message count, from the summary's statistics record
    schema_names: dict[str, str]  # topic → schema name, e.g. "throwctl.JointState"
    repaired: Any = None          # the RepairReport when this is the repaired copy of a killed recording
    _cache: dict[str, list[dict[str, Any]]] = field(default_factory=dict, repr=False, compare=False)

    def topics(self) -> list[str]:
        """Topics present in the file, sorted."""
        return sorted(self.schema_names)

    def messages(self, topic: str) -> list[dict[str, Any]]:
        """Decoded messages of ``topic`` in log-time order. A catalogued topic with no messages gives [];
        a name that is neither in the file nor in the catalogue raises KeyError."""
        if topic not in self.schema_names:
            if topic in TOPICS:
                return []
            raise KeyError(f"{self.path.name}: no topic {topic!r}; topics: {', '.join(self.topics())}")
        cached = self._cache.get(topic)
        if cached is None:
            cached = self._cache[topic] = self._read(topic)
        return list(cached)

    def _read(self, topic: str) -> list[dict[str, Any]]:
        out = self._decoded(topic)
        if topic in IMAGE_META and IMAGE_META[topic] in self.schema_names:
            # a frame and its metadata share the write's sequence number (two frames can share a time)
            meta = dict(self._decoded(IMAGE_META[topic]))
            return [{**meta.get(seq, {}), **m} for seq, m in out]
        return [m for _, m in out]

    def _decoded(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        out: list[tuple[int, dict[str, Any]]] = []
        try:
            with open(self.path, "rb") as stream:
                for schema, channel, message in make_reader(stream).iter_messages(
                    topics=[topic], log_time_order=True
                ):
                    out.append((message.sequence, codecs.decode(schema.name if schema else "",
                                                                channel.message_encoding, message.data,
                                                                message.log_time / 1e9)))
        except (OSError, *_DAMAGE) as error:
            raise SessionLogError(f"{self.path}: cannot read {topic}: {type(error).__name__}: "
                                  f"{_one_line(error)}") from error
        check_messages(self.path, topic, (m for _, m in out))
        return out


def check_messages(path, topic: str, messages) -> None:
    """SessionLogError unless every decoded message of one of throwctl's own channels has what readers index
    by (a file written by something else, or edited, made the view and replay fail on a KeyError)."""
    keys = _KEYS.get(topic, ())
    if not keys:
        return
    for i, m in enumerate(messages):
        if not (isinstance(m, dict) and all(k in m for k in keys)):
            raise SessionLogError(f"{path}: {topic} message {i} is not a throwctl message (every one has "
                                  f"{' and '.join(map(repr, keys))}): {repr(m)[:120]}")


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())[:300]


def open_session(path: str | os.PathLike[str], repair: bool = False) -> SessionLog:
    """Open a Recorder-written MCAP file; SessionLogError if it is missing, not MCAP, or damaged. With
    `repair`, a file without its summary (a killed writer) is repaired into `<stem>.repaired.mcap` first."""
    if repair and is_file(Path(path)):
        if needs_repair(path):
            report = repair_file(path)
            log = open_session(report.output)
            return SessionLog(path=log.path, metadata=log.metadata, attachments=log.attachments,
                              summary=log.summary, schema_names=log.schema_names, repaired=report)
    p = Path(path)
    if other_than_a_file(p) == "a device or a pipe":        # (a folder has its own message below)
        raise SessionLogError(f"{p}: not a regular file (a device or a pipe), not an MCAP file")
    try:
        with open(p, "rb") as stream:
            head = stream.read(MAGIC_SIZE)
            if head != _MAGIC:
                raise SessionLogError(f"{p}: not an MCAP file")
            stream.seek(0, os.SEEK_END)
            if stream.tell() < 2 * MAGIC_SIZE:
                raise SessionLogError(f"{p}: file has no summary (writer killed?)")
            stream.seek(-MAGIC_SIZE, os.SEEK_END)
            if stream.read(MAGIC_SIZE) != _MAGIC:
                raise SessionLogError(f"{p}: file has no summary (writer killed?)")
            stream.seek(0)
            reader = make_reader(stream)
            summary = reader.get_summary()
            if summary is None:
                raise SessionLogError(f"{p}: file has no summary (writer killed?)")
            if summary.statistics is None:
                raise SessionLogError(f"{p}: summary has no statistics record")
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    except FileNotFoundError:
        raise SessionLogError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise SessionLogError(f"{p}: is a directory, not an MCAP file") from None
    except _DAMAGE as error:
        raise SessionLogError(f"{p}: damaged MCAP file: {type(error).__name__}: {_one_line(error)}") from error
    except OSError as error:
        raise SessionLogError(f"{p}: cannot read: {error.strerror or error}") from error

    counts = summary.statistics.channel_message_counts
    schema_names = {}
    topic_counts = {}
    for channel_id, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        schema_names[channel.topic] = schema.name if schema is not None else ""
        topic_counts[channel.topic] = topic_counts.get(channel.topic, 0) + counts.get(channel_id, 0)
    return SessionLog(
        path=p, metadata=metadata, attachments=attachments, summary=topic_counts, schema_names=schema_names
    )
