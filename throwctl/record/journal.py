"""The cycle journal: a control loop's joint states recorded with no per-cycle recording call.

Why: one recording call per cycle, however small, costs the 500 Hz loop several µs with its caches cold (the
one-ring-slot call this replaced: 8.4 µs p50 / 28.8 µs p99 once every 2 ms, bench/README.md run J), a third
of the cycle's own work. Here nothing is called per cycle: the loop knows a run's setpoints before its first
cycle, so they are written in bulk beforehand, and each cycle's measured state is read *into* its row's q and
qd (`Arm.state_into(q, qd)`, instead of into fresh arrays), which is then stamped once the setpoint was sent.

A run's rows (`Run.rows`, one per cycle, `WIDTH` doubles): the measured time (the stamp, NaN until the
cycle is done), q, qd; the commanded time, q, qd, qdd; the throw; the two messages' sequences; the arm's number
of joints. Each joint vector has room for `MAX_JOINTS` values and holds the run's own number of them (a 6-joint
UR5e, a 3-joint delta), so one journal serves any arm without being told which. For a `Recorder`
they are a stretch of shared memory that the writer process drains itself (`Journal.take`, every 10 ms, and on
flush, close and the controller's death); for any other `record` callable they are local, and the run's
messages are handed to it when the run ends (`local_run`). Either way a stamped row is the same two messages
(measured, then commanded) that two `write()` calls would have recorded, sequences included.

Shared layout (native byte order, one producer, one consumer): a 64-byte header — the end of the rows reserved
so far, then the count the consumer has read — and `capacity` rows. The producer reserves a run's rows from its
next row on (NaN stamps, commanded part filled), then publishes the new reserved end; the consumer reads
stamped rows in order up to the reserved end and stops at the first unstamped one (a run that ended early
leaves its tail unstamped: the next run starts there). The consumer never writes a row, so a run counts its own
stamps when it ends. Rows the journal has no room for (the writer stalled) are local: the loop fills them the
same way and they are counted as dropped.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from throwctl.record import shm

MEASURED = "/arm/joint_state/measured"
COMMANDED = "/arm/joint_state/commanded"
TOPICS = (MEASURED, COMMANDED)
MAX_JOINTS = 9                          # room per joint vector in a row
_M = MAX_JOINTS
T_MEASURED, Q_MEASURED, QD_MEASURED = 0, 1, 1 + _M          # (the vectors' first columns)
T_COMMANDED, Q_COMMANDED, QD_COMMANDED, QDD_COMMANDED = 1 + 2 * _M, 2 + 2 * _M, 2 + 3 * _M, 2 + 4 * _M
THROW, SEQ_MEASURED, SEQ_COMMANDED, JOINTS = 2 + 5 * _M, 3 + 5 * _M, 4 + 5 * _M, 5 + 5 * _M
WIDTH = 6 + 5 * _M
HEADER = 64
MAX_T_S = 18_446_744_073.0             # largest t whose nanoseconds fit MCAP's uint64 times
CAPACITY = 32768                                  # default rows: ~65 s at 500 Hz


def create(capacity: int = CAPACITY) -> int:
    """A file descriptor of shared memory for a journal of `capacity` rows, every stamp NaN (inheritable)."""
    fd = shm.create("throwctl-journal", HEADER + capacity * WIDTH * 8)
    Journal(fd).rows[:, T_MEASURED] = np.nan
    return fd


class Run:
    """One loop run's rows, cycle k's as `cells[k]` = (row, q, qd): the row and the views of its measured q and qd
    that the arm reads its state into. The first `room` rows are the journal's, the rest local (no room:
    dropped). `start(t0)` before the first cycle; `close()` once the run has ended counts its stamps."""

    def __init__(self, shared: np.ndarray, index: np.ndarray, local: np.ndarray,
                 on_close: Callable[[int, int], None]):
        self._shared, self._index, self._local, self._on_close = shared, index, local, on_close
        self.room = len(index)
        self._closed: tuple[int, int] | None = None
        rows = [shared[i] for i in index.tolist()] + list(local)
        n = int(rows[0][JOINTS]) if rows else 0
        self.cells = [(row, row[Q_MEASURED:Q_MEASURED + n], row[QD_MEASURED:QD_MEASURED + n]) for row in rows]
        self.joints = n

    def command(self, k: int, q, qd, qdd) -> None:
        """Cycle k's commanded setpoint, for a run that decides it as it goes (before the cycle is stamped)."""
        row, n = self.cells[k][0], self.joints
        row[Q_COMMANDED:Q_COMMANDED + n] = q
        row[QD_COMMANDED:QD_COMMANDED + n] = qd
        row[QDD_COMMANDED:QDD_COMMANDED + n] = qdd

    def start(self, t0: float, period: float) -> None:
        """The commanded times, once the first cycle's instant is known: cycle k's is t0 + k·period."""
        k = np.arange(len(self.cells))
        if not 0.0 <= t0 <= t0 + k[-1] * period < MAX_T_S:
            raise ValueError(f"the cycle journal cannot record commanded times from {t0!r} s by {period!r} s")
        self._shared[self._index, T_COMMANDED] = t0 + k[:self.room] * period
        self._local[:, T_COMMANDED] = t0 + k[self.room:] * period

    def counts(self) -> tuple[int, int]:
        """(cycles recorded, cycles dropped) so far: the stamped rows in the journal, and the stamped local ones."""
        stamped = sum(1 for row, _, _ in self.cells if row[T_MEASURED] == row[T_MEASURED])    # NaN: not stamped
        recorded = min(stamped, self.room)
        return recorded, stamped - recorded

    def measured(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the first `n` cycles' measured (t, q, qd), as arrays."""
        rows = np.array([row for row, _, _ in self.cells[:n]]).reshape(-1, WIDTH)
        j = self.joints
        return (rows[:, T_MEASURED].copy(), rows[:, Q_MEASURED:Q_MEASURED + j].copy(),
                rows[:, QD_MEASURED:QD_MEASURED + j].copy())

    def close(self) -> tuple[int, int]:
        """(cycles recorded, cycles dropped); the first call counts them (rows stamped later are not recorded)."""
        if self._closed is None:
            self._closed = self.counts()
            self._on_close(*self._closed)
        return self._closed


def filled(setpoints: Sequence, throw: int, seq_measured: int, seq_commanded: int) -> np.ndarray:
    """A run's rows before it starts: unstamped, each with its commanded setpoint, throw and sequences."""
    n = len(setpoints)
    a = _setpoint_array(setpoints, n)
    j = a.shape[2] if n else 0
    k = np.arange(n)
    rows = np.zeros((n, WIDTH))
    rows[:, T_MEASURED] = np.nan
    rows[:, Q_COMMANDED:Q_COMMANDED + j] = a[:, 0]
    rows[:, QD_COMMANDED:QD_COMMANDED + j] = a[:, 1]
    rows[:, QDD_COMMANDED:QDD_COMMANDED + j] = a[:, 2]
    rows[:, THROW] = throw
    rows[:, SEQ_MEASURED] = seq_measured + k
    rows[:, SEQ_COMMANDED] = seq_commanded + k
    rows[:, JOINTS] = j
    return rows


def _setpoint_array(setpoints: Sequence, n: int) -> np.ndarray:
    try:
        a = np.asarray(setpoints, float)
    except ValueError:                                  # ragged: not one (q, qd, qdd) shape for every cycle
        a = np.zeros(0)
    if n and not (a.ndim == 3 and a.shape[:2] == (n, 3) and 1 <= a.shape[2] <= MAX_JOINTS):
        got = f"an array of shape {a.shape[1:]}" if a.ndim == 3 else "ragged ones"
        raise ValueError(f"the cycle journal records setpoints (q, qd, qdd) of 1 to {MAX_JOINTS} joints, the same "
                         f"for every cycle; got {got} per cycle")
    return a.reshape(n, 3, -1) if n else a


def messages(row) -> tuple[tuple[str, float, dict, int], tuple[str, float, dict, int]]:
    """A stamped row's two messages, as (topic, t, message, sequence): measured, then commanded."""
    v = row.tolist()
    j = int(v[JOINTS])
    t, t_c = v[T_MEASURED], v[T_COMMANDED]
    return ((MEASURED, t, {"t": t, "q": v[Q_MEASURED:Q_MEASURED + j], "qd": v[QD_MEASURED:QD_MEASURED + j]},
             int(v[SEQ_MEASURED])),
            (COMMANDED, t_c, {"t": t_c, "throw": int(v[THROW]), "q": v[Q_COMMANDED:Q_COMMANDED + j],
                              "qd": v[QD_COMMANDED:QD_COMMANDED + j], "qdd": v[QDD_COMMANDED:QDD_COMMANDED + j]},
             int(v[SEQ_COMMANDED])))


def local_run(record: Callable[[str, float, dict], None], setpoints: Sequence, throw: int) -> Run:
    """A run for any `record` callable: local rows, whose messages reach `record` when the run closes."""
    rows = filled(setpoints, throw, 0, 0)

    def deliver(recorded: int, _dropped: int) -> None:
        for row in rows[:recorded]:                          # the loop stamps its cycles in order
            for topic, t, message, _ in messages(row):
                record(topic, t, message)
    return Run(rows, np.arange(len(rows)), rows[:0], deliver)


def dropped_run(setpoints: Sequence, throw: int, seq_measured: int, seq_commanded: int,
                on_close: Callable[[int, int], None]) -> Run:
    """A run with no room anywhere (the writer failed): every row local, every stamped one counted as dropped."""
    rows = filled(setpoints, throw, seq_measured, seq_commanded)
    return Run(rows, np.arange(0), rows, on_close)


class Journal:
    def __init__(self, fd: int):
        self.buf, size = shm.mapping(fd)
        self.capacity = (size - HEADER) // (WIDTH * 8)
        # the two counts as native aligned 8-byte words: each stored and loaded in one access
        self._counts = memoryview(self.buf)[:16].cast("Q")
        self.rows = np.frombuffer(self.buf, dtype=np.float64, count=self.capacity * WIDTH,
                                  offset=HEADER).reshape(self.capacity, WIDTH)
        self.next = self.read = 0

    # ------------------------------------------------------------------ producer (the control thread)
    def reserve(self, setpoints: Sequence, throw: int, seq_measured: int, seq_commanded: int,
                on_close: Callable[[int, int], None]) -> Run:
        """A run's rows: as many as the journal has room for, in it; the rest local (dropped)."""
        n = len(setpoints)
        m = max(0, min(n, self.capacity - (self.next - self._counts[1])))
        index = (self.next + np.arange(m)) % self.capacity
        rows = filled(setpoints, throw, seq_measured, seq_commanded)
        self.rows[index] = rows[:m]
        self._counts[0] = self.next + m                      # after the rows are complete
        start = self.next

        def closed(recorded: int, dropped: int) -> None:
            self.next = start + recorded                     # the next run starts at this one's first unstamped row
            on_close(recorded, dropped)

        return Run(self.rows, index, rows[m:], closed)

    # ------------------------------------------------------------------ consumer (the writer process)
    def take(self) -> list[tuple[str, float, dict, int]]:
        """The messages of every row stamped since the last take, in order."""
        end = self._counts[0]
        if not self.read <= end <= self.read + self.capacity:
            raise RuntimeError(f"cycle journal: reserved end {end} with {self.read} read (capacity {self.capacity})")
        out = []
        k = self.read
        while k < end:
            row = self.rows[k % self.capacity]
            if row[T_MEASURED] != row[T_MEASURED]:              # not stamped yet: the rest come later
                break
            out.extend(messages(row))
            k += 1
        self.read = k
        self._counts[1] = k
        return out
