"""A shared-memory ring of fixed-size records for the control-rate streams, from the control thread straight
to the writer process.

Why: the generic path (deque → feeder thread → pickle → pipe) costs the control thread nothing per message,
but the feeder's pickling holds the GIL, and at 500 Hz that shows in the loop's p99 cycle time (measured: 1.8×
the cycle work with recording off). Packing a joint state into shared memory is about a µs on the control
thread and needs no other thread in this process at all: the writer process reads the ring itself.

Layout (native byte order, one producer, one consumer): a 64-byte header — the count of records written, then
the count read — and `capacity` slots of SLOT.size bytes. The producer writes a slot, then publishes the new
write count; the consumer reads slots up to the write count, then publishes its read count. A full ring drops
(the caller counts it). The memory is an anonymous file (memfd) inherited by the writer process, so nothing is
left behind when either side dies.

A slot holds one message of a topic in LAYOUTS (a control loop's own joint states go through the cycle journal,
journal.py, instead); a joint state of any arm up to MAX_JOINTS joints, its count in the slot's head. Every put
is one straight-line `pack_into` of exactly the slot's fields; a message whose keys or lengths do not match its
layout exactly is not packed (the caller sends it the generic way), so what the ring carries reads back as
written.
"""
from __future__ import annotations

import struct

from throwctl.record import shm
from throwctl.record.journal import COMMANDED, MAX_JOINTS, MEASURED

POSE = "/projectile/pose"

# topic → (id, fields as (name, doubles per joint, fixed doubles)…, whether the slot's integer is the "throw")
LAYOUTS: dict[str, tuple[int, tuple[tuple[str, int, int], ...], bool]] = {
    MEASURED: (0, (("q", 1, 0), ("qd", 1, 0)), False),
    COMMANDED: (1, (("q", 1, 0), ("qd", 1, 0), ("qdd", 1, 0)), True),
    POSE: (2, (("position", 0, 3), ("orientation_wxyz", 0, 4)), True),
}
_BY_ID = {ident: (topic, fields, throw) for topic, (ident, fields, throw) in LAYOUTS.items()}
_HEAD = "=IIiId"                              # id, sequence, throw, joints, t
_HEAD_SIZE = struct.calcsize(_HEAD)
VALUES = 3 * MAX_JOINTS                        # the longest record's: commanded q, qd, qdd
SLOT = struct.Struct(f"{_HEAD}{VALUES}d")      # a shorter record leaves the rest of its slot as it was
_SIZE = SLOT.size
_PACK = [struct.Struct(f"{_HEAD}{n}d") for n in range(VALUES + 1)]   # by number of doubles
_UNPACK_HEAD = struct.Struct(_HEAD)
_SEQ = 0xFFFFFFFF
_FAILED = (KeyError, TypeError, ValueError, struct.error)
HEADER = 64
CAPACITY = 32768                              # default slots: ~65 s of a 500 Hz stream


def create(capacity: int = CAPACITY) -> int:
    """A file descriptor of zeroed shared memory for a ring of `capacity` slots (inheritable)."""
    return shm.create("throwctl-record-ring", HEADER + capacity * SLOT.size)


class Ring:
    def __init__(self, fd: int):
        self.buf, size = shm.mapping(fd)
        self.capacity = (size - HEADER) // SLOT.size
        # The two counts as native, aligned 8-byte words: each is stored and loaded in one access, so the
        # other process never sees half an update (struct's "=Q" packs byte by byte).
        self._counts = memoryview(self.buf)[:16].cast("Q")
        self.written = self._counts[0]
        self.read = self._counts[1]
        # per topic, the put that packs it (Recorder.write looks the topic up here)
        self.puts = {MEASURED: self.put_measured, COMMANDED: self.put_commanded, POSE: self.put_pose}

    # ------------------------------------------------------------------ producer (the control thread)
    # Each put returns True (packed), False (the ring is full: the caller counts a drop) or None (the message
    # does not fit the layout: the caller sends it the generic way). One producer only.
    # This is the control loop's per-cycle cost: each put checks the shape, finds the next slot (re-reading the
    # consumer's count only when the ring looks full), packs once, then publishes the new write count.
    def _free_slot(self) -> int | None:
        """The byte offset of the next slot, or None when the ring is full (after looking again at what the
        consumer has taken since)."""
        w = self.written
        if w - self.read >= self.capacity:
            self.read = self._counts[1]
            if w - self.read >= self.capacity:
                return None
        return HEADER + (w % self.capacity) * _SIZE

    def _publish(self) -> None:
        self.written += 1
        self._counts[0] = self.written                 # after the slot is complete

    def put_measured(self, seq: int, t: float, message: dict) -> bool | None:
        try:
            q, qd = message["q"], message["qd"]
            n, j = len(message), len(q)
            if not 0 < j <= MAX_JOINTS or len(qd) != j or not (n == 2 or n == 3 and "t" in message):
                return None
            offset = self._free_slot()
            if offset is None:
                return False
            _PACK[2 * j].pack_into(self.buf, offset, 0, seq & _SEQ, 0, j, t, *q, *qd)
        except _FAILED:
            return None
        self._publish()
        return True

    def put_commanded(self, seq: int, t: float, message: dict) -> bool | None:
        try:
            throw, q, qd, qdd = message["throw"], message["q"], message["qd"], message["qdd"]
            n, j = len(message), len(q)
            if (type(throw) is not int or not 0 < j <= MAX_JOINTS or len(qd) != j or len(qdd) != j
                    or not (n == 4 or n == 5 and "t" in message)):
                return None
            offset = self._free_slot()
            if offset is None:
                return False
            _PACK[3 * j].pack_into(self.buf, offset, 1, seq & _SEQ, throw, j, t, *q, *qd, *qdd)
        except _FAILED:
            return None
        self._publish()
        return True

    def put_pose(self, seq: int, t: float, message: dict) -> bool | None:
        try:
            throw, p, o = message["throw"], message["position"], message["orientation_wxyz"]
            n = len(message)
            if type(throw) is not int or len(p) != 3 or len(o) != 4 or not (n == 3 or n == 4 and "t" in message):
                return None
            offset = self._free_slot()
            if offset is None:
                return False
            _PACK[7].pack_into(self.buf, offset, 2, seq & _SEQ, throw, 0, t, *p, *o)
        except _FAILED:
            return None
        self._publish()
        return True

    # ------------------------------------------------------------------ consumer (the writer process)
    def take(self) -> list[tuple[str, float, dict, int]]:
        """Every message written since the last take, as (topic, t, message, sequence)."""
        end = self._counts[0]
        if not self.read <= end <= self.read + self.capacity:
            raise RuntimeError(f"record ring: write count {end} with {self.read} read (capacity {self.capacity})")
        out = []
        for k in range(self.read, end):
            offset = HEADER + (k % self.capacity) * _SIZE
            ident, seq, throw, joints, t = _UNPACK_HEAD.unpack_from(self.buf, offset)
            layout = _BY_ID.get(ident)
            if layout is None or joints > MAX_JOINTS:
                raise RuntimeError(f"record ring: slot {k} has no known record (id {ident}, {joints} joints)")
            topic, fields, has_throw = layout
            sizes = [per_joint * joints + fixed for _, per_joint, fixed in fields]
            v = _PACK[sum(sizes)].unpack_from(self.buf, offset)[5:]
            msg: dict = {"t": t}
            if has_throw:
                msg["throw"] = throw
            i = 0
            for (name, _, _), n in zip(fields, sizes):
                msg[name] = list(v[i:i + n])
                i += n
            out.append((topic, t, msg, seq))
        self.read = end
        self._counts[1] = end
        return out
