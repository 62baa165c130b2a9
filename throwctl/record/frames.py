"""Length-prefixed pickle frames over a pipe, between the recorder and its writer process."""
from __future__ import annotations

import os
import pickle
import select
import struct
from typing import Any

_HEADER = struct.Struct("<I")


def send(fd: int, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)       # blocks while the pipe is full (never on the control thread)
        view = view[n:]


class FrameReader:
    """Reads whole frames from a file descriptor; `poll(timeout)` returns the next one or None."""

    def __init__(self, fd: int):
        self.fd = fd
        self.buf = bytearray()
        self.eof = False

    def _frame(self):
        if len(self.buf) < _HEADER.size:
            return None
        (n,) = _HEADER.unpack_from(self.buf)
        if len(self.buf) < _HEADER.size + n:
            return None
        data = bytes(self.buf[_HEADER.size:_HEADER.size + n])
        del self.buf[:_HEADER.size + n]
        return pickle.loads(data)

    def poll(self, timeout: float | None) -> Any:
        """The next frame, waiting at most `timeout` s (None: forever); None on timeout or end of file."""
        while True:
            frame = self._frame()
            if frame is not None or self.eof:
                return frame
            ready, _, _ = select.select([self.fd], [], [], timeout)
            if not ready:
                return None
            chunk = os.read(self.fd, 1 << 16)
            if not chunk:
                self.eof = True
            self.buf += chunk
