"""The real-time thread: one controller cycle (program pass + 2 ms of MuJoCo) per 2 ms of wall time.

Pacing is sleep-then-spin against an absolute schedule (no drift): sleep until `SPIN_S` before the deadline,
then spin. If the machine stalls the thread past the next cycle's instant, the schedule is re-anchored: the
controller clock pauses with its physics and then runs behind the wall clock by the stall. It never races to
catch up. A real controller never stalls; racing would show its client a robot clock running many times too
fast, with samples arriving faster than it can answer them (every one counted late, a missed-deadline streak
stopping a throw after a 20 ms hiccup of the emulator's own process). The controller counts these pauses
(`clock_stalls`, `clock_stalled_s`, and the latest ones' host-clock instants in `throwctl status`).

Output timing. A cycle starts at its instant k × 2 ms, runs the controller (inputs that arrived before that
instant, the program pass, the physics step) and publishes its snapshot `PUBLISH_S` after the instant, not
whenever its work happens to end. The work varies (0.25–0.5 ms, more under load); a real controller's RTDE
output leaves on a fixed cadence, and the client paces its loop on these samples, so output jitter here
would show up one-to-one as the client's period error. A cycle whose work overruns `PUBLISH_S` publishes
as soon as it is done. Commands the client sends in reply to a snapshot still reach the next cycle: they
have the rest of the period (about 1.5 ms) to arrive. Measured on the 2-core VM (emulator and client under
SCHED_FIFO on their own CPUs, 10 s): publish instant off the grid p99 0.30 → 0.05 ms, and the client's
period error p50 0.27 → 0.15 ms, p99 0.69 → 0.42 ms.

Each cycle publishes a `Snapshot`; readers take `latest` (an atomic reference read) and may wait on their own
`threading.Event`, set after each publish. Nobody waits on the physics: a subscriber's wait has a timeout.
Senders (`add_sender(fn)`) are called on this thread right after each publish with the snapshot: the RTDE
connections send their data package from here, so it leaves at the publish instant instead of one thread
wake-up (and GIL hand-over) later. A sender must never block; it returns at once when it cannot send.
"""
from __future__ import annotations

import threading
import time

SPIN_S = 1e-4
PUBLISH_S = 5e-4          # a cycle's snapshot goes out this long after the cycle's instant (see the doc)


def sleep_until(deadline: float) -> None:
    remaining = deadline - time.perf_counter()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.perf_counter() < deadline:
        pass


class RealtimeLoop:
    def __init__(self, controller, period_s: float = 0.002, on_cycle=None, publish_s: float = PUBLISH_S):
        self.controller = controller
        self.period = period_s
        self.publish_s = min(publish_s, 0.5 * period_s)
        self.on_cycle = on_cycle            # on_cycle(snapshot), after each publish (fault timers)
        self.latest = controller.snapshot
        self.cycles = 0
        self.max_late_s = 0.0
        self.error: BaseException | None = None
        self._subscribers: set[threading.Event] = set()
        self._senders: tuple = ()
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

    def add_sender(self, fn) -> None:
        """Call fn(snapshot) on the physics thread after each publish (in the order added); fn must not block."""
        with self._sub_lock:
            self._senders = (*self._senders, fn)

    def remove_sender(self, fn) -> None:
        with self._sub_lock:
            self._senders = tuple(f for f in self._senders if f is not fn)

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
                start = anchor + k * self.period
                snap = c.tick(t)
                t = snap.t
                sleep_until(start + self.publish_s)      # returns at once when the work overran
                self.latest = snap
                self.cycles += 1
                for send in self._senders:               # (a tuple: replaced, never mutated)
                    send(snap)
                with self._sub_lock:
                    subs = list(self._subscribers)
                for ev in subs:
                    ev.set()
                if self.on_cycle is not None:
                    self.on_cycle(snap)
                k += 1
                deadline = anchor + k * self.period
                late = time.perf_counter() - deadline
                if late > self.period:              # the next cycle's instant has passed too: pause, never race
                    anchor, k = time.perf_counter(), 0
                    c.clock_stalled(anchor, late)
                    continue
                self.max_late_s = max(self.max_late_s, late)
                sleep_until(deadline)
        except BaseException as e:          # keep the process up so the failure can be reported
            self.error = e
            import traceback
            traceback.print_exc()
