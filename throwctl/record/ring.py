"""A shared-memory ring of fixed-size records for the control-rate streams, from the control thread straight
to the writer process.

Why: the generic path (deque → feeder thread → pickle → pipe) costs the control thread nothing per message,
but the feeder's pickling holds the GIL, and at 500 Hz that shows in the loop's p99 cycle time (measured: 1.8×
the cycle work with recording off). Packing a joint state into shared memory is a couple of µs on the control
thread and needs no other thread in this process at all: the writer process reads the ring itself.

Layout (native byte order, one producer, one consumer): a 64-byte header — the count of records written, then
the count read — and `capacity` slots of SLOT.size bytes. The producer writes a slot, then publishes the new
write count; the consumer reads slots up to the write count, then publishes its read count. A full ring drops
(the caller counts it). The memory is an anonymous file (memfd) inherited by the writer process, so nothing is
left behind when either side dies.
"""
from __future__ import annotations

import mmap
import os
import struct

# topic → (id, fields: (name, number of doubles)…, whether the slot's integer is the message's "throw")
LAYOUTS: dict[str, tuple[int, tuple[tuple[str, int], ...], bool]] = {
    "/arm/joint_state/measured": (0, (("q", 6), ("qd", 6)), False),
    "/arm/joint_state/commanded": (1, (("q", 6), ("qd", 6), ("qdd", 6)), True),
    "/projectile/pose": (2, (("position", 3), ("orientation_wxyz", 4)), True),
}
_BY_ID = {ident: (topic, fields, throw) for topic, (ident, fields, throw) in LAYOUTS.items()}
VALUES = 18
SLOT = struct.Struct(f"=IIdi4x{VALUES}d")      # topic id, sequence, t, throw, values (zero-padded)
# per topic, the same slot prefix with exactly its values: one pack_into straight from the message's lists
_PACK = {topic: struct.Struct(f"=IIdi4x{sum(n for _, n in fields)}d")
         for topic, (_, fields, _) in LAYOUTS.items()}
MEASURED = "/arm/joint_state/measured"         # the busiest stream gets its own straight-line packing
_PACK_MEASURED = _PACK[MEASURED]
HEADER = 64
CAPACITY = 32768                              # default: ~20 s of 500 Hz measured + commanded + pose


def create(capacity: int = CAPACITY) -> int:
    """A file descriptor of zeroed shared memory for a ring of `capacity` slots (inheritable)."""
    size = HEADER + capacity * SLOT.size
    fd = os.memfd_create("throwctl-record-ring", 0) if hasattr(os, "memfd_create") else _tmpfile_fd()
    os.ftruncate(fd, size)
    os.set_inheritable(fd, True)
    return fd


def _tmpfile_fd() -> int:
    import tempfile
    fd, path = tempfile.mkstemp(prefix="throwctl-ring-")
    os.unlink(path)
    return fd


class Ring:
    def __init__(self, fd: int):
        size = os.fstat(fd).st_size
        self.capacity = (size - HEADER) // SLOT.size
        # populate now: a first touch of each page later would be a page fault in the control loop
        flags = mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)
        self.buf = mmap.mmap(fd, size, flags=flags)
        # The two counts as native, aligned 8-byte words: each is stored and loaded in one access, so the
        # other process never sees half an update (struct's "=Q" packs byte by byte).
        self._counts = memoryview(self.buf)[:16].cast("Q")
        self.written = self._counts[0]
        self.read = self._counts[1]

    # ------------------------------------------------------------------ producer (the control thread)
    def put(self, topic: str, seq: int, t: float, message: dict) -> bool | None:
        """Pack one message: True; False when the ring is full; None when the message does not fit the layout
        (the caller sends it the generic way). One producer only."""
        if self.written - self.read >= self.capacity:
            self.read = self._counts[1]                         # what the consumer has taken since
            if self.written - self.read >= self.capacity:
                return False
        offset = HEADER + (self.written % self.capacity) * SLOT.size
        try:
            if topic == MEASURED:
                _PACK_MEASURED.pack_into(self.buf, offset, 0, seq & 0xFFFFFFFF, t, 0, *message["q"], *message["qd"])
            else:
                ident, fields, has_throw = LAYOUTS[topic]
                values = [x for name, _ in fields for x in message[name]]
                _PACK[topic].pack_into(self.buf, offset, ident, seq & 0xFFFFFFFF, t,
                                       int(message["throw"]) if has_throw else 0, *values)
        except (KeyError, TypeError, ValueError, struct.error):
            return None
        self.written += 1
        self._counts[0] = self.written                 # publish after the slot is complete
        return True

    # ------------------------------------------------------------------ consumer (the writer process)
    def take(self) -> list[tuple[str, float, dict, int]]:
        """Every record written since the last take, as (topic, t, message, sequence)."""
        end = self._counts[0]
        if not self.read <= end <= self.read + self.capacity:
            raise RuntimeError(f"record ring: write count {end} with {self.read} read (capacity {self.capacity})")
        out = []
        for k in range(self.read, end):
            ident, seq, t, throw, *values = SLOT.unpack_from(self.buf, HEADER + (k % self.capacity) * SLOT.size)
            topic, fields, has_throw = _BY_ID[ident]
            msg: dict = {"t": t}
            if has_throw:
                msg["throw"] = throw
            i = 0
            for name, n in fields:
                msg[name] = values[i:i + n]
                i += n
            out.append((topic, t, msg, seq))
        self.read = end
        self._counts[1] = end
        return out
