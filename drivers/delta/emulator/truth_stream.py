"""The emulator's truth pushed to subscribers as UDP datagrams, one every EVERY_CYCLES cycles (20 ms).

Why a push and not a poll: each `GET /throwctl/status` costs a Python HTTP exchange (requests and digest on
the client, http.server on the emulator) that holds each side's GIL in pieces, and a control loop waiting for
its GIL is late. At 50 Hz the polls took the EGM loop's period error p99 from 0.32 ms to 0.8–1.2 ms (and the
emulator's own send offset p99 from 0.08 to 0.3 ms: its cycle thread waited behind the RWS thread). A
datagram costs the emulator's cycle thread one `json.dumps` and one `sendto` after its step, and the reader
one `recv` and one `json.loads`.

A subscriber (`POST /throwctl/subscribe`, form host=IPv4 port=N: where its socket listens) gets the
same JSON object `GET /throwctl/status` returns in its `_state[0]`, `_type` included. At most MAX_SUBSCRIBERS
are kept (the oldest forgotten first: a session that ended without unsubscribing goes eventually). Sending is
best effort, as UDP goes: a full buffer or an unreachable port loses that datagram only.
"""
from __future__ import annotations

import json
import socket
import threading

__all__ = ["TruthStream", "EVERY_CYCLES", "MAX_SUBSCRIBERS"]

EVERY_CYCLES = 5            # 20 ms at EGM's 4 ms: a landing is known at most ~25 ms late
MAX_SUBSCRIBERS = 8


class TruthStream:
    def __init__(self, truth, host: str):
        self.truth = truth
        self.host = host
        self.sent = 0
        self._subscribers: dict[tuple[str, int], None] = {}     # insertion-ordered
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._k = 0

    def start(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((self.host, 0))
        s.setblocking(False)
        self._sock = s

    def stop(self) -> None:
        s, self._sock = self._sock, None
        if s is not None:
            s.close()

    def subscribe(self, addr: tuple[str, int]) -> None:
        with self._lock:
            self._subscribers.pop(addr, None)
            self._subscribers[addr] = None
            while len(self._subscribers) > MAX_SUBSCRIBERS:
                del self._subscribers[next(iter(self._subscribers))]

    def unsubscribe(self, addr: tuple[str, int]) -> None:
        with self._lock:
            self._subscribers.pop(addr, None)

    def on_cycle(self) -> None:
        """From the cycle thread, after its step."""
        self._k += 1
        if self._k % EVERY_CYCLES or self._sock is None:
            return
        with self._lock:
            to = list(self._subscribers)
        if not to:
            return
        data = json.dumps({"_type": "throwctl-status", "_title": "status", **self.truth.truth_status()}).encode()
        for addr in to:
            try:
                self._sock.sendto(data, addr)
                self.sent += 1
            except OSError:
                pass
