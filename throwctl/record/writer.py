"""Recorder: writes a session to one MCAP file without ever blocking the control loop.

Control thread                          writer thread ("throwctl-recorder")
--------------                          -----------------------------------
write(topic, t, msg)  --put_nowait-->   bounded queue  -->  json.dumps, mcap Writer (zstd chunks)
   full? count a drop, return                              flush every flush_interval_s, at flush()
                                                           and at close() (footer + summary)

* ``write()`` checks the topic and the time on the caller's thread (both are programming errors) and then
  only does ``queue.put_nowait``. A full queue drops the message and counts it per topic.
* Every message carries an MCAP ``sequence`` = number of earlier write() calls on its topic (dropped ones
  included, mod 2³²), so gaps in a file show where messages were dropped.
* The recording starts in ``__init__`` (the file is created, the header, metadata and attachments are written
  and the writer thread runs); ``with Recorder(...) as rec:`` closes it on exit.
* A failure on the writer thread (disk full, ...) is kept; later writes are counted as dropped and
  ``close()`` raises ``RecordingError`` with the reason. A message that cannot be encoded as JSON is not fatal:
  it is counted in ``RecordStats.rejected`` and logged once per topic.

Facts behind this design: /work/shared/facts/rerun-mcap.md (mcap writer latency spikes of 100–200 ms; a
killed writer leaves no summary but every chunk flushed before the kill is recoverable).
"""
from __future__ import annotations

import atexit
import itertools
import json
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, BinaryIO, Mapping

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from .topics import MESSAGE_ENCODING, SCHEMA_ENCODING, TOPICS, lookup

log = logging.getLogger(__name__)

FORMAT_VERSION = "1"
# Largest t whose nanoseconds still fit MCAP's uint64 times (≈ 584 years).
_MAX_T_S = 18_446_744_073.0

_MEDIA_TYPES = {
    ".toml": "application/toml",
    ".json": "application/json",
    ".yaml": "application/yaml",
    ".yml": "application/yaml",
    ".txt": "text/plain",
    ".md": "text/markdown",
    ".csv": "text/csv",
    ".urdf": "application/xml",
    ".xml": "application/xml",
    ".png": "image/png",
    ".jpg": "image/jpeg",
}


class RecordingError(RuntimeError):
    """The recording failed (writer thread error, or close() timed out); the message says why.

    ``stats`` holds the counts at that point when close() raised it (None otherwise).
    """

    def __init__(self, message: str, stats: RecordStats | None = None) -> None:
        super().__init__(message)
        self.stats = stats


@dataclass(frozen=True)
class RecordStats:
    """What a recording holds. Per-topic dicts list only topics with a non-zero count."""

    path: Path
    messages: dict[str, int]  # written to the file
    dropped: dict[str, int]  # queue full, or writer thread failed, or never reached the writer
    total: int
    dropped_total: int
    bytes: int  # file size
    rejected: dict[str, int]  # could not be encoded as JSON (see the log for the first reason per topic)


def _json_default(obj: Any) -> Any:
    # numpy arrays and numpy scalars (np.float32, np.int64, np.bool_) all have tolist(); so does
    # anything array-like enough. Without this a stray numpy value would raise TypeError.
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _encode(payload: dict[str, Any]) -> bytes:
    # NaN/±Infinity are written as Python's json writes them (NaN, Infinity): our reader reads them,
    # strict JSON parsers do not.
    return json.dumps(payload, separators=(",", ":"), default=_json_default).encode()


def _flush_mcap(writer: Writer, stream: BinaryIO) -> None:
    """End the chunk in progress and hand every byte written so far to the OS (no fsync).

    mcap ≥ 1.6 has a public ``Writer.flush()`` that does exactly this. Older versions only have the private,
    name-mangled ``Writer.__finalize_chunk`` (reached as ``_Writer__finalize_chunk``), which compresses and
    writes the open chunk and its message indexes. If neither exists, data reaches the file only when a
    chunk fills up (``chunk_size``) and at close; we warn once instead of failing.
    """
    public = getattr(writer, "flush", None)
    if callable(public):
        public()
    else:
        finalize = getattr(writer, "_Writer__finalize_chunk", None)
        if callable(finalize):
            finalize()
        elif not getattr(_flush_mcap, "warned", False):
            _flush_mcap.warned = True  # type: ignore[attr-defined]
            log.warning("this mcap version cannot end a chunk early: flush() only flushes complete chunks")
    stream.flush()


def _library() -> str:
    try:
        ours = version("throwctl")
    except PackageNotFoundError:
        ours = "unknown"
    return f"throwctl/{ours}; {LIBRARY_IDENTIFIER}"


class _Flush:
    __slots__ = ("done",)

    def __init__(self) -> None:
        self.done = threading.Event()


_WAKE = object()  # put by close() so the writer thread notices the stop request at once


class Recorder:
    """Records one session to an MCAP file. Starts in ``__init__``; use as a context manager or call close().

    :param path: the ``.mcap`` file to create. An existing file is an error unless ``overwrite=True``.
    :param metadata: MCAP metadata records, name → {key: value} (all str), e.g. software versions,
        calibration in force. A record ``throwctl.recording`` (format version, time base) is added.
    :param attachments: file name → bytes (e.g. ``{"rig.toml": ...}``); the media type follows the extension.
    :param queue_size: messages the queue holds before write() starts dropping.
    :param flush_interval_s: the writer thread ends the open chunk at least this often while data comes in.
    :param chunk_size: uncompressed bytes after which a chunk is ended anyway.
    :param close_timeout_s: how long close() waits for the writer thread before giving up.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, Mapping[str, str]],
        attachments: Mapping[str, bytes] = {},
        queue_size: int = 100_000,
        flush_interval_s: float = 0.5,
        *,
        chunk_size: int = 1024 * 1024,
        close_timeout_s: float = 10.0,
        overwrite: bool = False,
    ) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be ≥ 1, got {queue_size}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        meta = _check_metadata(metadata)
        atts = _check_attachments(attachments)
        if "throwctl.recording" not in meta:
            meta = {
                "throwctl.recording": {
                    "format_version": FORMAT_VERSION,
                    "time_base": "device clock; log_time = publish_time = round(t * 1e9) ns",
                    "message_encoding": MESSAGE_ENCODING,
                },
                **meta,
            }

        self.path = Path(path)
        self._flush_interval_s = float(flush_interval_s)
        self._close_timeout_s = float(close_timeout_s)
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._sequence = {topic: itertools.count() for topic in TOPICS}
        self._dropped = dict.fromkeys(TOPICS, 0)
        self._drop_lock = threading.Lock()
        # Written by the writer thread only.
        self._written = dict.fromkeys(TOPICS, 0)
        self._rejected = dict.fromkeys(TOPICS, 0)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._error: BaseException | None = None
        self._flush_asap = threading.Event()
        self._stop = threading.Event()
        self._closed = False
        self._close_lock = threading.Lock()
        self._result: RecordStats | RecordingError | None = None

        self._file: BinaryIO = open(self.path, "wb" if overwrite else "xb")
        try:
            self._mcap = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            self._mcap.start(profile="", library=_library())
            for name, record in meta.items():
                self._mcap.add_metadata(name, record)
            created = time.time_ns()
            for name, data in atts.items():
                self._mcap.add_attachment(
                    create_time=created, log_time=0, name=name, media_type=_media_type(name), data=data
                )
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._thread = threading.Thread(target=self._run, name="throwctl-recorder", daemon=True)
        self._thread.start()
        # A safety net for a forgotten close(): still writes the summary at interpreter exit.
        atexit.register(self._close_at_exit)

    # ------------------------------------------------------------------ caller side

    def write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        """Queue one message; never blocks. Safe to call from the real-time thread.

        ``t`` (device clock, seconds, 0 ≤ t < 1.8e10) is written as the message's ``"t"`` field (replacing any
        ``"t"`` in ``message``) and as its MCAP log/publish time in ns. ``message`` is encoded later on the
        writer thread: do not mutate it, or lists inside it, after the call — pass fresh objects.

        Raises KeyError for a topic not in the catalogue, ValueError for a bad ``t``, RecordingError after
        close(). A full queue (or a failed writer thread) is not an error: the message is counted as dropped.
        """
        if topic not in TOPICS:
            lookup(topic)  # raises KeyError naming the known topics
        if not 0.0 <= t < _MAX_T_S:  # also rejects NaN
            raise ValueError(f"{topic}: t must be device-clock seconds in [0, {_MAX_T_S:.0f}), got {t!r}")
        if self._closed:
            raise RecordingError(f"{self.path}: write() after close()")
        seq = next(self._sequence[topic])
        if self._error is None:
            try:
                self._queue.put_nowait((topic, t, message, seq))
                return
            except queue.Full:
                pass
        with self._drop_lock:
            self._dropped[topic] += 1

    def flush(self, wait: bool = False, timeout: float = 5.0) -> None:
        """End the current chunk so that everything written before this call is in the file (no fsync).

        ``wait=False`` (for the control thread) only queues the request and returns at once; if the queue is
        full, the writer flushes as soon as it gets to it. ``wait=True`` blocks until the data is handed to the
        OS and raises RecordingError if the writer thread failed or took longer than ``timeout``.
        No-op after close().
        """
        if self._closed:
            return
        request = _Flush()
        if not wait:
            try:
                self._queue.put_nowait(request)
            except queue.Full:
                self._flush_asap.set()
            return
        deadline = time.monotonic() + timeout
        while True:
            self._raise_if_failed()
            try:
                self._queue.put(request, timeout=0.05)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    raise RecordingError(f"{self.path}: flush() timed out after {timeout} s (queue full)")
        while not request.done.wait(0.05):
            self._raise_if_failed()
            if time.monotonic() > deadline:
                raise RecordingError(f"{self.path}: flush() timed out after {timeout} s")

    def stats(self) -> RecordStats:
        """A snapshot of the counts so far (while recording; close() returns the final one)."""
        try:
            size = self.path.stat().st_size
        except OSError:
            size = 0
        return self._make_stats(size)

    def close(self) -> RecordStats:
        """Drain the queue, write the summary and footer, stop the thread. Idempotent.

        Raises RecordingError if the writer thread failed (then the file has no summary; chunks flushed
        before the failure are still in it) or did not finish within ``close_timeout_s``. A second close()
        returns the same stats or raises the same error.
        """
        with self._close_lock:
            if self._result is None:
                self._result = self._close()
                atexit.unregister(self._close_at_exit)
        if isinstance(self._result, RecordingError):
            raise self._result
        return self._result

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # do not hide the exception that ended the with-block
            self.close()
        except RecordingError as error:
            log.error("%s", error)

    # ------------------------------------------------------------------ internals

    def _close(self) -> RecordStats | RecordingError:
        self._closed = True  # write() refuses from now on
        self._stop.set()
        try:
            self._queue.put_nowait(_WAKE)
        except queue.Full:
            pass  # the writer is busy draining; it checks _stop before waiting again
        self._thread.join(self._close_timeout_s)
        if self._thread.is_alive():
            return RecordingError(
                f"{self.path}: writer thread did not finish within {self._close_timeout_s} s; "
                "the file may have no summary"
            )
        # Whatever the thread did not take (it failed, or a write() raced with close()) was never written.
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if type(item) is tuple:
                with self._drop_lock:
                    self._dropped[item[0]] += 1
        stats = self._make_stats(self.path.stat().st_size)
        if self._error is not None:
            err = self._error
            return RecordingError(
                f"{self.path}: recording failed on the writer thread: {type(err).__name__}: {err}", stats
            )
        return stats

    def _close_at_exit(self) -> None:
        try:
            self.close()
        except RecordingError as error:
            log.error("%s", error)

    def _make_stats(self, size: int) -> RecordStats:
        with self._drop_lock:
            dropped = {k: v for k, v in self._dropped.items() if v}
        messages = {k: v for k, v in self._written.items() if v}
        return RecordStats(
            path=self.path,
            messages=messages,
            dropped=dropped,
            total=sum(messages.values()),
            dropped_total=sum(dropped.values()),
            bytes=size,
            rejected={k: v for k, v in self._rejected.items() if v},
        )

    def _raise_if_failed(self) -> None:
        if self._error is not None or not self._thread.is_alive():
            raise RecordingError(f"{self.path}: writer thread is not running: {self._error!r}")

    def _run(self) -> None:
        q = self._queue
        interval = self._flush_interval_s
        last_flush = time.monotonic()
        dirty = False
        try:
            while True:
                if self._stop.is_set():
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        break
                else:
                    wait = max(0.0, last_flush + interval - time.monotonic()) if dirty else interval
                    try:
                        item = q.get(timeout=wait)
                    except queue.Empty:
                        item = None
                if type(item) is tuple:
                    self._write_one(*item)
                    dirty = True
                elif isinstance(item, _Flush):
                    _flush_mcap(self._mcap, self._file)
                    item.done.set()
                    dirty, last_flush = False, time.monotonic()
                    continue
                if self._flush_asap.is_set() or (dirty and time.monotonic() - last_flush >= interval):
                    self._flush_asap.clear()
                    _flush_mcap(self._mcap, self._file)
                    dirty, last_flush = False, time.monotonic()
            self._mcap.finish()
        except BaseException as error:  # kept for close(); never die silently
            self._error = error
            log.error("recorder %s: writer thread failed: %r", self.path, error)
        finally:
            try:
                self._file.close()
            except OSError as error:
                if self._error is None:
                    self._error = error

    def _write_one(self, topic: str, t: float, message: dict[str, Any], seq: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._register(topic)
        payload = {"t": t}
        try:
            payload.update(message)
            payload["t"] = t
            data = _encode(payload)
        except (TypeError, ValueError, OverflowError, RecursionError) as error:
            self._rejected[topic] += 1
            if self._rejected[topic] == 1:
                log.warning("recorder: %s message not written (not encodable as JSON): %s", topic, error)
            return
        ns = round(t * 1e9)
        self._mcap.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=seq & 0xFFFFFFFF)
        self._written[topic] += 1

    def _register(self, topic: str) -> int:
        schema_name, schema = lookup(topic)
        schema_id = self._schemas.get(schema_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=schema_name, encoding=SCHEMA_ENCODING, data=json.dumps(schema).encode()
            )
            self._schemas[schema_name] = schema_id
        channel = self._mcap.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id)
        self._channels[topic] = channel
        return channel


def _check_metadata(metadata: Mapping[str, Mapping[str, str]]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for name, record in metadata.items():
        if not isinstance(name, str) or not isinstance(record, Mapping):
            raise TypeError(f"metadata must map str names to dicts of str, got {name!r}: {type(record).__name__}")
        for key, value in record.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata {name!r}: key {key!r} must map str to str, got {type(value).__name__}")
        out[name] = dict(record)
    return out


def _check_attachments(attachments: Mapping[str, bytes]) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    for name, data in attachments.items():
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise TypeError(f"attachment {name!r} must be bytes, got {type(data).__name__}")
        out[name] = bytes(data)
    return out


def _media_type(name: str) -> str:
    return _MEDIA_TYPES.get(os.path.splitext(name)[1].lower(), "application/octet-stream")
