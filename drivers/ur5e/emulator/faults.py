"""Fault injection for tests: the robot vanishing, a protective stop, and a slow or jittery link.

* `drop_at_s`: at that controller time every socket (listeners and connections) is closed and the emulator
  answers nothing more until it is restarted; the process keeps running (physics too) until SIGINT/SIGTERM.
* `protective_stop_at_s`: the controller raises a protective stop at that controller time.
* `latency_s` / `jitter_s`: each outgoing RTDE data package is held back latency ± jitter (uniform) before it
  is sent, in order (a package never overtakes the one before it); at most `DelayLine.capacity` packages wait,
  the oldest is dropped beyond that, so nothing queues without bound.
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass


MAX_DELAY_S = 10.0          # a link slower than this is a dead one (the driver's stale limit is 80 ms)


@dataclass(frozen=True)
class Faults:
    drop_at_s: float | None = None
    protective_stop_at_s: float | None = None
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self):
        if not all(0 <= x <= MAX_DELAY_S for x in (self.latency_s, self.jitter_s)):   # (NaN fails too)
            raise ValueError(f"latency and jitter must be numbers from 0 to {MAX_DELAY_S * 1e3:g} ms "
                             f"(got {self.latency_s * 1e3:g} and {self.jitter_s * 1e3:g} ms)")
        for name, t in (("drop at", self.drop_at_s), ("protective stop at", self.protective_stop_at_s)):
            if t is not None and not math.isfinite(t):
                raise ValueError(f"{name}: a controller time in seconds, got {t:g}")

    @property
    def delays_packages(self) -> bool:
        return self.latency_s > 0 or self.jitter_s > 0


class DelayLine:
    """Ordered, bounded delay of outgoing packages: push(now, pkt); pop_due(now) → packages to send now."""

    def __init__(self, latency_s: float, jitter_s: float, period_s: float, rng: random.Random | None = None):
        self.latency = latency_s
        self.jitter = jitter_s
        self.capacity = int(math.ceil((latency_s + jitter_s) / period_s)) + 8
        self._queue: deque = deque()
        self._last_due = -math.inf
        self._rng = rng or random.Random()
        self.dropped = 0

    def push(self, now: float, package: bytes) -> None:
        delay = self.latency + (self._rng.uniform(-self.jitter, self.jitter) if self.jitter > 0 else 0.0)
        due = max(now + max(delay, 0.0), self._last_due)     # keep order
        self._last_due = due
        if len(self._queue) >= self.capacity:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append((due, package))

    def pop_due(self, now: float) -> list[bytes]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(self._queue.popleft()[1])
        return out

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None
