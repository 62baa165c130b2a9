"""The recorder's writer process: encoding and MCAP writing, away from the control process's GIL.

Started by `Recorder` as `python -m throwctl.record.writer_process` in its own session (so a terminal Ctrl-C
reaches only the controller). It reads frames from stdin — `("open", …)` first, then `("batch", [...])`,
`("flush", id)`, `("close",)` — and answers on stdout with `("flushed", id)` and finally `("stats", …)`.
If stdin ends without a close (the controller was killed), it still writes the summary and footer, so a session
survives the death of the process that recorded it.

Given the arm's model at open (RobotModel.spec), it also derives `/tf` (its frames, foxglove.FrameTransforms)
from the measured joint state at 50 Hz: the forward kinematics costs the control process nothing here.
"""
from __future__ import annotations

import math
import os
import signal
import sys
import time
from importlib.metadata import PackageNotFoundError, version

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from drivers.base import build_model
from throwctl.record import codecs, frames, journal, ring
from throwctl.record.topics import TF_TOPIC

RING_POLL_S = 0.01     # how often the control-rate ring and the cycle journal are drained (each holds ~60 s)

_MEDIA_TYPES = {".toml": "application/toml", ".json": "application/json", ".yaml": "application/yaml",
                ".txt": "text/plain", ".csv": "text/csv", ".xml": "application/xml", ".png": "image/png",
                ".jpg": "image/jpeg"}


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

    def __init__(self, path: str, metadata: dict, attachments: dict, chunk_size: int, faults: dict,
                 robot: list | None = None):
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
        self.robot = None if robot is None else build_model(robot)
        self.tf_sequence = 0
        self.tf_slot = -1

    def add(self, topic: str, t: float, message: dict, seq: int) -> None:
        self._fault()
        for part, body in codecs.split(topic, message):
            self._add(part, t, body, seq)
        # one /tf per 20 ms slot of device time (a slot count, so the rate does not drift)
        robot = self.robot
        if topic == journal.MEASURED and robot is not None and (slot := math.floor(t / codecs.TF_PERIOD_S)) > self.tf_slot:
            self.tf_slot = slot
            self._add(TF_TOPIC, t, codecs.tf_message(robot.poses(message["q"]), robot.frames, robot.parents),
                      self.tf_sequence)
            self.tf_sequence += 1

    def _add(self, topic: str, t: float, message: dict, seq: int) -> None:
        channel = self.channels.get(topic)
        if channel is None:
            channel = self._register(topic)
        try:
            data = codecs.encode(topic, t, message)
        except (TypeError, ValueError, KeyError, OverflowError, RecursionError) as error:
            self.rejected[topic] = self.rejected.get(topic, 0) + 1
            if self.rejected[topic] == 1:
                print(f"recorder: {topic} message not written (cannot be encoded): {error!r}", file=sys.stderr)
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
        schema_name, encoding, data = codecs.schema(topic)
        if schema_name not in self.schemas:
            self.schemas[schema_name] = self.mcap.register_schema(name=schema_name, encoding=encoding, data=data)
        self.channels[topic] = self.mcap.register_channel(topic=topic,
                                                          message_encoding=codecs.message_encoding(topic),
                                                          schema_id=self.schemas[schema_name])
        return self.channels[topic]

    def flush(self) -> None:
        """End the open chunk and hand the bytes to the OS (mcap ≥ 1.6 has a public Writer.flush)."""
        self.mcap.flush()
        self.file.flush()

    def finish(self) -> None:
        self.mcap.finish()
        self.file.close()


def in_sequence(ring_items: list, journal_items: list) -> list:
    """One poll's messages of the ring and of the cycle journal, each topic's in its write order: joint states
    written through the ring just before or after a loop run may arrive in the same poll as the run's rows."""
    if not journal_items:
        return ring_items
    mixed = [m for m in ring_items if m[0] in journal.TOPICS]
    if not mixed:
        return ring_items + journal_items
    rest = [m for m in ring_items if m[0] not in journal.TOPICS]
    return rest + sorted(mixed + journal_items, key=lambda m: m[3])     # stable: each topic's by its sequence


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the controller decides when the recording ends
    reader = frames.FrameReader(sys.stdin.fileno())
    out = sys.stdout.fileno()
    _, path, metadata, attachments, chunk_size, flush_interval, faults, robot, ring_fd, journal_fd = reader.poll(None)
    session = SessionFile(path, metadata, attachments, chunk_size, faults, robot)
    shared, cycles = ring.Ring(ring_fd), journal.Journal(journal_fd)
    error: str | None = None
    discarded: dict[str, int] = {}
    dirty, last_flush = False, time.monotonic()

    def add_all(items) -> None:
        nonlocal error, dirty
        for topic, t, message, seq in items:
            dirty = True
            if error is None:
                try:
                    session.add(topic, t, message, seq)
                    continue
                except Exception as e:                 # noqa: BLE001 - reported to the controller, not lost
                    error = f"{type(e).__name__}: {e}"
            discarded[topic] = discarded.get(topic, 0) + 1

    while True:
        timeout = RING_POLL_S
        if dirty:
            timeout = min(timeout, max(0.0, last_flush + flush_interval - time.monotonic()))
        frame = reader.poll(timeout)
        try:
            # before the frame: a flush or close covers them. The journal first: a joint state written (ring)
            # before a run is then always in this take or an earlier one when the run's rows are
            runs = cycles.take()
            add_all(in_sequence(shared.take(), runs))
        except RuntimeError as e:                      # a corrupt ring or journal: say so, never write garbage
            error = error or f"{type(e).__name__}: {e}"
        if frame is None and reader.eof:
            break                                      # the controller is gone: still close the file
        kind = None if frame is None else frame[0]
        if kind == "batch":
            add_all(frame[1])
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
