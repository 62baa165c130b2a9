"""The recorder's writer process: JSON encoding and MCAP writing, away from the control process's GIL.

Started by `Recorder` as `python -m throwctl.record.writer_process` in its own session (so a terminal Ctrl-C
reaches only the controller). It reads frames from stdin — `("open", …)` first, then `("batch", [...])`,
`("flush", id)`, `("close",)` — and answers on stdout with `("flushed", id)` and finally `("stats", …)`.
If stdin ends without a close (the controller was killed), it still writes the summary and footer, so a session
survives the death of the process that recorded it.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from throwctl.record import frames
from throwctl.record.topics import MESSAGE_ENCODING, SCHEMA_ENCODING, lookup

_MEDIA_TYPES = {".toml": "application/toml", ".json": "application/json", ".yaml": "application/yaml",
                ".txt": "text/plain", ".csv": "text/csv", ".xml": "application/xml", ".png": "image/png",
                ".jpg": "image/jpeg"}


def _json_default(obj: Any) -> Any:
    # numpy arrays and scalars have tolist(); without this a stray numpy value would be rejected
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def encode(payload: dict[str, Any]) -> bytes:
    return json.dumps(payload, separators=(",", ":"), default=_json_default).encode()


def library() -> str:
    try:
        ours = version("throwctl")
    except PackageNotFoundError:
        ours = "unknown"
    return f"throwctl/{ours}; {LIBRARY_IDENTIFIER}"


def media_type(name: str) -> str:
    return _MEDIA_TYPES.get(os.path.splitext(name)[1].lower(), "application/octet-stream")


class SessionFile:
    """One MCAP file: channels registered on first use, zstd chunks ended on flush()."""

    def __init__(self, path: str, metadata: dict, attachments: dict, chunk_size: int, faults: dict):
        self.file = open(path, "wb")
        self.mcap = Writer(self.file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.mcap.start(profile="", library=library())
        for name, record in metadata.items():
            self.mcap.add_metadata(name, record)
        created = time.time_ns()
        for name, data in attachments.items():
            self.mcap.add_attachment(create_time=created, log_time=0, name=name, media_type=media_type(name),
                                     data=data)
        self.file.flush()
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        self.written: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.faults = faults
        self.count = 0

    def add(self, topic: str, t: float, message: dict, seq: int) -> None:
        self._fault()
        channel = self.channels.get(topic)
        if channel is None:
            channel = self._register(topic)
        try:
            data = encode({**message, "t": t})
        except (TypeError, ValueError, OverflowError, RecursionError) as error:
            self.rejected[topic] = self.rejected.get(topic, 0) + 1
            if self.rejected[topic] == 1:
                print(f"recorder: {topic} message not written (not encodable as JSON): {error}", file=sys.stderr)
            return
        ns = round(t * 1e9)
        self.mcap.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=seq & 0xFFFFFFFF)
        self.written[topic] = self.written.get(topic, 0) + 1

    def _fault(self) -> None:
        """Test hooks, named as such: stall, or fail like a full disk, at the n-th message."""
        f = self.faults
        if f.get("stall_at") == self.count:
            time.sleep(f.get("stall_s", 0.0))
        if f.get("fail_at") == self.count:
            raise OSError(28, "No space left on device")
        self.count += 1

    def _register(self, topic: str) -> int:
        schema_name, schema = lookup(topic)
        if schema_name not in self.schemas:
            self.schemas[schema_name] = self.mcap.register_schema(
                name=schema_name, encoding=SCHEMA_ENCODING, data=json.dumps(schema).encode())
        self.channels[topic] = self.mcap.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                          schema_id=self.schemas[schema_name])
        return self.channels[topic]

    def flush(self) -> None:
        """End the open chunk and hand the bytes to the OS (mcap ≥ 1.6 has a public Writer.flush)."""
        self.mcap.flush()
        self.file.flush()

    def finish(self) -> None:
        self.mcap.finish()
        self.file.close()


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the controller decides when the recording ends
    reader = frames.FrameReader(sys.stdin.fileno())
    out = sys.stdout.fileno()
    _, path, metadata, attachments, chunk_size, flush_interval, faults = reader.poll(None)
    session = SessionFile(path, metadata, attachments, chunk_size, faults)
    error: str | None = None
    discarded: dict[str, int] = {}
    dirty, last_flush = False, time.monotonic()
    while True:
        timeout = max(0.0, last_flush + flush_interval - time.monotonic()) if dirty else None
        frame = reader.poll(timeout)
        if frame is None and reader.eof:
            break                                      # the controller is gone: still close the file
        kind = None if frame is None else frame[0]
        if kind == "batch":
            for topic, t, message, seq in frame[1]:
                if error is None:
                    try:
                        session.add(topic, t, message, seq)
                        continue
                    except Exception as e:             # noqa: BLE001 - reported to the controller, not lost
                        error = f"{type(e).__name__}: {e}"
                discarded[topic] = discarded.get(topic, 0) + 1
            dirty = True
        if error is None and (kind in ("flush", "close") or (dirty and time.monotonic() - last_flush >= flush_interval)):
            try:
                session.flush()
            except Exception as e:                     # noqa: BLE001
                error = f"{type(e).__name__}: {e}"
            dirty, last_flush = False, time.monotonic()
        if kind == "flush":
            frames.send(out, ("flushed", frame[1], error))
        elif kind == "close":
            break
    if error is None:
        try:
            session.finish()
        except Exception as e:                         # noqa: BLE001
            error = f"{type(e).__name__}: {e}"
    if not reader.eof:
        frames.send(out, ("stats", session.written, session.rejected, discarded, error))


if __name__ == "__main__":
    main()
