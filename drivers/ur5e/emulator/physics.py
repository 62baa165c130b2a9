"""The real-time thread: one controller cycle (program pass + 2 ms of MuJoCo) per 2 ms of wall time.

Pacing is sleep-then-spin against an absolute schedule (no drift): sleep until `SPIN_S` before the deadline,
then spin. If the machine stalls the thread by more than `MAX_BEHIND_S`, the schedule is re-anchored (the
controller clock then runs behind the wall clock by the stall; it never races to catch up).

Each cycle publishes a `Snapshot`; readers take `latest` (an atomic reference read) and may wait on their own
`threading.Event`, set after each publish. Nobody waits on the physics: a subscriber's wait has a timeout.
"""
from __future__ import annotations

import threading
import time

SPIN_S = 1e-4
MAX_BEHIND_S = 0.05


def sleep_until(deadline: float) -> None:
    remaining = deadline - time.perf_counter()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.perf_counter() < deadline:
        pass


class RealtimeLoop:
    def __init__(self, controller, period_s: float = 0.002, on_cycle=None):
        self.controller = controller
        self.period = period_s
        self.on_cycle = on_cycle            # on_cycle(snapshot), after each publish (fault timers)
        self.latest = controller.snapshot
        self.cycles = 0
        self.reanchors = 0
        self.max_late_s = 0.0
        self.error: BaseException | None = None
        self._subscribers: set[threading.Event] = set()
        self._sub_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="physics", daemon=True)

    # ------------------------------------------------------------------ readers
    def subscribe(self) -> threading.Event:
        ev = threading.Event()
        with self._sub_lock:
            self._subscribers.add(ev)
        return ev

    def unsubscribe(self, ev: threading.Event) -> None:
        with self._sub_lock:
            self._subscribers.discard(ev)

    # ------------------------------------------------------------------ thread
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        c = self.controller
        anchor = time.perf_counter()
        k = 0
        t = self.latest.t
        try:
            while not self._stop.is_set():
                snap = c.tick(t)
                t = snap.t
                self.latest = snap
                self.cycles += 1
                with self._sub_lock:
                    subs = list(self._subscribers)
                for ev in subs:
                    ev.set()
                if self.on_cycle is not None:
                    self.on_cycle(snap)
                k += 1
                deadline = anchor + k * self.period
                late = time.perf_counter() - deadline
                if late > MAX_BEHIND_S:
                    self.reanchors += 1
                    anchor, k = time.perf_counter(), 0
                    continue
                self.max_late_s = max(self.max_late_s, late)
                sleep_until(deadline)
        except BaseException as e:          # keep the process up so the failure can be reported
            self.error = e
            import traceback
            traceback.print_exc()
