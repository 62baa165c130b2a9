"""Recorder: writes a session to one MCAP file without ever blocking — or slowing — the control loop.

Control thread               feeder thread (this process)          writer process (writer_process.py)
--------------               ----------------------------          ----------------------------------
write(topic, t, msg) -append->  bounded deque  --10 ms after-->    pipe  -->  JSON / protobuf, MCAP zstd
   full? count a drop           the first message: one pickled batch         chunks, flush ≤ flush_interval_s,
write(joint state…) --pack--> shared-memory ring (ring.py) ---read-->       footer + summary at close
cycles(setpoints) -> a run's rows in the cycle journal (journal.py) --read every 10 ms-->

Why a process: JSON encoding and the Python MCAP writer cost ~15 µs a message and a chunk flush holds the
interpreter for tens of ms; on a writer *thread* that work competes for the GIL with the control loop
(measured: loop work p99 3.3× with recording on). In its own process it competes for nothing, and it
finishes the file even when the controller is killed (it sees its stdin close).

* ``write()`` checks the topic and the time (programming errors) and only appends to a deque — or, for the
  control-rate streams (joint states, the object's pose), packs the message into a shared-memory ring the
  writer process drains itself, so no thread here spends GIL time on them. ``cycles()`` gives a control loop
  run its rows in the cycle journal, filled with the run's commanded setpoints in advance: the loop reads each
  cycle's measured state into its row and stamps it, and makes no recording call per cycle at all (journal.py).
  A full deque, ring or journal drops the message and counts it per topic. Every message carries an
  MCAP ``sequence`` = earlier writes on its topic (dropped ones included), so gaps in a file show where
  messages were dropped.
* The feeder thread sleeps while the deque is empty: write() wakes it (the first message queued), and it
  ships the batch BATCH_INTERVAL_S later, so while the loop only writes the ring nothing in this process
  wakes up to compete with the control thread for the GIL.
* A failure in the writer process (disk full, …) is kept: later messages are counted as dropped and
  ``close()`` raises ``RecordingError`` with the reason. A message that cannot be encoded as JSON is counted
  in ``RecordStats.rejected``.
"""
from __future__ import annotations

import atexit
import functools
import itertools
import logging
import os
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from drivers.base import RobotModel
from throwctl.record import frames, journal, ring
from throwctl.record.topics import TOPICS, lookup

log = logging.getLogger(__name__)

FORMAT_VERSION = "2"   # 2: /log, images and /tf in Foxglove protobuf
_MAX_T_S = journal.MAX_T_S        # (a module global: write() runs on the control thread)
BATCH_INTERVAL_S = 0.01


class RecordingError(RuntimeError):
    """The recording failed (writer error, or close() timed out); ``stats`` holds the counts when known."""

    def __init__(self, message: str, stats: "RecordStats | None" = None) -> None:
        super().__init__(message)
        self.stats = stats


@dataclass(frozen=True)
class RecordStats:
    """What a recording holds. Per-topic dicts list only topics with a non-zero count."""

    path: Path
    messages: dict[str, int]   # written to the file
    dropped: dict[str, int]    # queue full, writer failed, or never reached the writer
    total: int
    dropped_total: int
    bytes: int
    rejected: dict[str, int]   # could not be encoded as JSON


class _Flush:
    __slots__ = ("id", "done", "error")

    def __init__(self, ident: int) -> None:
        self.id, self.done, self.error = ident, threading.Event(), None


_CLOSE = object()


def _nonzero(d: Mapping[str, int]) -> dict[str, int]:
    return {k: v for k, v in d.items() if v}


class Recorder:
    """Records one session to an MCAP file. Starts in ``__init__``; use as a context manager or call close().

    :param metadata: MCAP metadata records, name → {key: value} (all str). ``throwctl.recording`` is added.
    :param attachments: file name → bytes (e.g. ``{"rig.toml": …}``); the media type follows the extension.
    :param queue_size: messages waiting before write() starts dropping (in the deque, and in the shared-memory
        ring that carries the control-rate streams: throwctl.record.ring, at most ring.CAPACITY slots), and the
        cycle journal's rows (at most journal.CAPACITY).
    :param flush_interval_s: the writer ends the open chunk at least this often while data comes in.
    :param overwrite: an existing file is an error unless this is set.
    :param robot: the arm's RobotModel: the writer process builds it again (from its spec) and derives `/tf`
        (its frames) from the measured joint state.
    :param _faults: test hooks for the writer process (``stall_at``/``stall_s``, ``fail_at``), named as such.
    """

    def __init__(self, path: str | os.PathLike[str], metadata: Mapping[str, Mapping[str, str]],
                 attachments: Mapping[str, bytes] = {}, queue_size: int = 100_000, flush_interval_s: float = 0.5,
                 *, chunk_size: int = 1024 * 1024, close_timeout_s: float = 10.0, overwrite: bool = False,
                 robot: RobotModel | None = None, _faults: Mapping[str, Any] | None = None) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be ≥ 1, got {queue_size}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        meta = {"throwctl.recording": {"format_version": FORMAT_VERSION, "message_encoding": "json; protobuf "
                                       "(foxglove.*) for /log, /tf and camera images",
                                       "time_base": "device clock; log_time = publish_time = round(t * 1e9) ns"},
                **_check_metadata(metadata)}
        atts = _check_attachments(attachments)
        self.path = Path(path)
        open(self.path, "wb" if overwrite else "xb").close()   # refuse an existing session now, not later
        self._queue_size = queue_size
        self._close_timeout_s = float(close_timeout_s)
        self._pending: deque = deque()
        self._sequence = {topic: itertools.count() for topic in TOPICS}
        self._sent = dict.fromkeys(TOPICS, 0)
        self._dropped = dict.fromkeys(TOPICS, 0)
        self._ring_sent = dict.fromkeys(ring.LAYOUTS, 0)
        self._ring_dropped = dict.fromkeys(ring.LAYOUTS, 0)
        self._lock = threading.Lock()
        self._flush_ids = itertools.count()
        self._flushes: dict[int, _Flush] = {}
        self._wake = threading.Event()       # something is queued for the feeder
        self._urgent = threading.Event()     # … and someone waits for it (flush(wait=True), close())
        self._flush_interval_s = float(flush_interval_s)
        self._error: str | None = None
        self._closed = False
        self._result: RecordStats | RecordingError | None = None
        ring_fd = ring.create(capacity=min(queue_size, ring.CAPACITY))
        self._ring = ring.Ring(ring_fd)
        self._puts = self._ring.puts
        journal_fd = journal.create(capacity=min(queue_size, journal.CAPACITY))
        self._journal = journal.Journal(journal_fd)
        self._cycles_sent = self._cycles_dropped = 0     # closed runs' journal rows: a message on each of two topics
        self._open_runs: set[journal.Run] = set()       # … and the runs still going, counted as they stand
        self._proc = subprocess.Popen([sys.executable, "-m", "throwctl.record.writer_process"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True,
                                      pass_fds=(ring_fd, journal_fd))
        for fd in (ring_fd, journal_fd):   # both sides hold the mappings; the memory goes when both are gone
            os.close(fd)
        self._out = self._proc.stdin.fileno()
        self._replies = frames.FrameReader(self._proc.stdout.fileno())
        frames.send(self._out, ("open", str(self.path), meta, atts, chunk_size, float(flush_interval_s),
                                dict(_faults or {}), None if robot is None else list(robot.spec), ring_fd,
                                journal_fd))
        self._thread = threading.Thread(target=self._feed, name="throwctl-recorder", daemon=True)
        self._thread.start()
        atexit.register(self._close_at_exit)   # a forgotten close() still writes the summary

    # ------------------------------------------------------------------ caller side
    def write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        """Queue one message; never blocks. ``t`` (device seconds) becomes the message's ``"t"`` and its log
        time. Do not mutate ``message`` after the call. Raises KeyError for an unknown topic, ValueError for a
        bad ``t``, RecordingError after close(); a full queue or a failed writer counts a drop instead."""
        if topic not in TOPICS:
            lookup(topic)   # raises KeyError naming the known topics
        if not 0.0 <= t < _MAX_T_S:
            raise ValueError(f"{topic}: t must be device-clock seconds in [0, {_MAX_T_S:.0f}), got {t!r}")
        if self._closed:
            raise RecordingError(f"{self.path}: write() after close()")
        self._send(topic, t, message, next(self._sequence[topic]))

    def cycles(self, setpoints: Sequence, throw: int) -> journal.Run:
        """A control loop run's rows in the cycle journal (throwctl.record.journal): one per setpoint, each
        recording the two messages ``write(MEASURED, t, {"t", "q", "qd"})`` and ``write(COMMANDED, t_c, {"t",
        "throw", "q", "qd", "qdd"})`` would — the same messages, per-topic sequences, counts and drops — once the
        loop has stamped it. Rows beyond the journal's room, or after the writer failed, are counted as dropped.
        Nothing else may write those two topics until the run is closed."""
        if self._closed:
            raise RecordingError(f"{self.path}: cycles() after close()")
        if self._open_runs:
            raise RecordingError(f"{self.path}: cycles() while a run is still open (close it first)")
        seq_m, seq_c = next(self._sequence[journal.MEASURED]), next(self._sequence[journal.COMMANDED])

        def advance(n: int) -> None:                        # sequences count the dropped ones too
            self._sequence[journal.MEASURED] = itertools.count(seq_m + n)
            self._sequence[journal.COMMANDED] = itertools.count(seq_c + n)

        def closed(recorded: int, dropped: int) -> None:   # only this (the producer's) thread touches these
            self._open_runs.discard(run)
            self._cycles_sent += recorded
            self._cycles_dropped += dropped
            advance(recorded + dropped)

        reserve = self._journal.reserve if self._error is None else journal.dropped_run
        try:
            run = reserve(setpoints, throw, seq_m, seq_c, closed)
        except BaseException:
            advance(0)                                      # a refused run took no sequences
            raise
        self._open_runs.add(run)
        return run

    def _send(self, topic: str, t: float, message: dict, seq: int) -> None:
        """A checked message with its sequence: the ring when it fits (control-rate streams, straight to the
        writer process), else the deque."""
        put = self._puts.get(topic)
        if put is not None and self._error is None:
            done = put(seq, t, message)
            if done is not None:      # counted apart: only this (the producer's) thread touches these
                (self._ring_sent if done else self._ring_dropped)[topic] += 1
                return
        self._enqueue(topic, t, message, seq)

    def _enqueue(self, topic: str, t: float, message: dict, seq: int) -> None:
        """The generic path: the deque the feeder ships (full, or the writer failed: a drop)."""
        if self._error is None and len(self._pending) < self._queue_size:
            self._pending.append((topic, t, message, seq))
            if not self._wake.is_set():      # the feeder sleeps while the deque is empty
                self._wake.set()
        else:
            with self._lock:
                self._dropped[topic] += 1

    def flush(self, wait: bool = False, timeout: float = 5.0) -> None:
        """End the current chunk so everything written before is in the file. ``wait=False`` (control thread)
        only asks; ``wait=True`` blocks until the writer has done it, raising RecordingError on failure."""
        if self._closed:
            return
        request = _Flush(next(self._flush_ids))
        with self._lock:
            self._flushes[request.id] = request
        self._pending.append(request)
        if not wait:
            self._wake.set()
            return
        self._urgent.set()
        self._wake.set()
        if not request.done.wait(timeout):
            raise RecordingError(f"{self.path}: flush() timed out after {timeout} s")
        if request.error:
            raise RecordingError(f"{self.path}: recording failed in the writer: {request.error}")

    def stats(self) -> RecordStats:
        """A snapshot so far: messages handed to the writer, and drops."""
        sent, dropped = self._counts()
        return RecordStats(self.path, sent, dropped, sum(sent.values()), sum(dropped.values()),
                           self._size(), {})

    def close(self) -> RecordStats:
        """Send what is queued, have the writer write summary and footer, wait for it. Idempotent; raises
        RecordingError (the same one on a second call) if the writer failed or did not finish in time."""
        with self._lock:
            first = self._result is None and not self._closed
            self._closed = True
        if first:
            self._result = self._close()
            atexit.unregister(self._close_at_exit)
        while self._result is None:      # another thread is closing
            time.sleep(0.01)
        if isinstance(self._result, RecordingError):
            raise self._result
        return self._result

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            self.close()
        except RecordingError as error:
            if exc_type is None:
                raise
            log.error("%s", error)   # do not hide the exception that ended the with-block

    # ------------------------------------------------------------------ internals
    def _counts(self) -> tuple[dict[str, int], dict[str, int]]:
        """(sent, dropped) per topic, both paths (the ring's counts are the producer's own)."""
        with self._lock:
            sent, dropped = dict(self._sent), dict(self._dropped)
        for topic in ring.LAYOUTS:
            sent[topic] += self._ring_sent[topic]
            dropped[topic] += self._ring_dropped[topic]
        cycles_sent, cycles_dropped = self._cycles_sent, self._cycles_dropped
        for run in list(self._open_runs):
            r, d = run.counts()
            cycles_sent, cycles_dropped = cycles_sent + r, cycles_dropped + d
        for topic in journal.TOPICS:
            sent[topic] += cycles_sent
            dropped[topic] += cycles_dropped
        return _nonzero(sent), _nonzero(dropped)

    def _size(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def _close(self) -> RecordStats | RecordingError:
        for run in list(self._open_runs):   # a run still going (closed from another thread): recorded up to here
            run.close()
        self._pending.append(_CLOSE)
        self._urgent.set()
        self._wake.set()
        self._thread.join(self._close_timeout_s)
        if self._thread.is_alive() or self._final is None:
            self._proc.kill()
            self._proc.wait()
            why = self._error or f"the writer did not finish within {self._close_timeout_s} s"
            dropped = self._counts()[1]
            stats = RecordStats(self.path, {}, dropped, 0, sum(dropped.values()), self._size(), {})
            return RecordingError(f"{self.path}: {why}; the file may have no summary", stats)
        self._proc.wait()
        written, rejected, discarded, error = self._final
        with self._lock:
            for topic, n in discarded.items():
                self._dropped[topic] += n
        dropped = self._counts()[1]
        stats = RecordStats(self.path, _nonzero(written), dropped, sum(written.values()), sum(dropped.values()),
                            self._size(), _nonzero(rejected))
        if error:
            return RecordingError(f"{self.path}: recording failed in the writer: {error}", stats)
        return stats

    _final: tuple | None = None

    def _close_at_exit(self) -> None:
        try:
            self.close()
        except RecordingError as error:
            log.error("%s", error)

    def _feed(self) -> None:
        """Ship what is queued as one frame, BATCH_INTERVAL_S after the first message (at once for a waiting
        flush or the close); pass flushes on in order; read replies. Asleep while nothing is queued."""
        try:
            while True:
                # asleep until write()/flush() queue something; while a flush waits for its reply, poll for it.
                # (The timeout is only a backstop: a message is never left queued for want of a wake-up.)
                self._wake.wait(BATCH_INTERVAL_S if self._flushes else self._flush_interval_s)
                if self._pending and not self._urgent.is_set():
                    self._urgent.wait(BATCH_INTERVAL_S)       # gather the batch
                self._urgent.clear()
                self._wake.clear()                              # before draining: a later write() sets it again
                batch: list = []
                closing = False
                while self._pending:
                    item = self._pending.popleft()
                    if type(item) is tuple:
                        batch.append(item)
                        continue
                    if batch:
                        self._send_batch(batch)
                        batch = []
                    if item is _CLOSE:
                        closing = True
                        break
                    frames.send(self._out, ("flush", item.id))
                if batch:
                    self._send_batch(batch)
                if closing:
                    frames.send(self._out, ("close",))
                    self._read_replies(until_stats=True)
                    return
                self._read_replies(until_stats=False)
        except (BrokenPipeError, OSError) as e:
            self._fail(f"the writer process exited ({type(e).__name__}: {e})")

    def _send_batch(self, batch: list) -> None:
        if self._error is None:
            frames.send(self._out, ("batch", batch))
            with self._lock:
                for item in batch:
                    self._sent[item[0]] += 1
        else:
            with self._lock:
                for item in batch:
                    self._dropped[item[0]] += 1

    def _read_replies(self, until_stats: bool) -> None:
        while True:
            reply = self._replies.poll(self._close_timeout_s if until_stats else 0.0)
            if reply is None:
                if until_stats:
                    self._fail(f"the writer did not finish within {self._close_timeout_s} s")
                return
            if reply[0] == "flushed":
                with self._lock:
                    request = self._flushes.pop(reply[1], None)
                if reply[2] and self._error is None:
                    self._error = reply[2]
                if request is not None:
                    request.error = reply[2]
                    request.done.set()
            elif reply[0] == "stats":
                self._final = reply[1:]
                return

    def _fail(self, why: str) -> None:
        self._error = self._error or why
        with self._lock:
            for request in self._flushes.values():
                request.error = self._error
                request.done.set()
            self._flushes.clear()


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


def cycle_journal(record: Callable[[str, float, dict], None]) -> Callable[[Sequence, int], journal.Run]:
    """How a control loop records its runs' joint states, given its ``record`` callable: ``f(setpoints, throw)``
    → a journal.Run. For a Recorder's own ``write`` that is the recorder's ``cycles`` (shared rows the writer
    process drains as the run goes); any other callable gets the same messages when each run closes."""
    recorder = getattr(record, "__self__", None)
    if isinstance(recorder, Recorder) and getattr(record, "__func__", None) is Recorder.write:
        return recorder.cycles
    return functools.partial(journal.local_run, record)
