"""Real-time scheduling for the control loop while it runs (Linux; elsewhere a no-op with a note).

What a real cell does for a 500 Hz loop, applied only for the duration of one `Loop.run`:

* **SCHED_FIFO** for the control thread. It then preempts every normal (SCHED_OTHER) thread the moment its
  sample is due, is never time-sliced away mid-cycle, and sleeps without the 50 µs timer slack normal
  threads get (on the 2-core VM: `time.sleep(1e-4)` takes 183 µs normally, 132 µs under SCHED_FIFO).
* The device's **helper threads** (`arm.helper_threads`: native ids of the driver's own I/O threads, e.g.
  ur_rtde's receive threads) get priority + 1. The control thread waits on them, busy-waiting at times
  (`RobotClock` spins for the sample the receive thread delivers; ur_rtde's blocking calls such as
  `servoStop` spin until the controller answers): below the control thread on a shared core they would be
  starved by the very wait that needs them (seen: the controller watchdog fired), so they must preempt it.
* The process's other Python threads (the recorder's feeder, the emulator-truth poller) are left alone.
  Raising them too (one step below the loop, against priority inversion through the GIL) was measured on
  the 2-core VM and made things worse: 4 of 5 runs of 30 s stalled for 35 ms or more, one for over 100 ms
  (the connection was lost), against at most 21 ms in 5 runs without.
* Optionally one **CPU** for the control thread (`cpu`), so that it does not migrate, and one for the helper
  threads (`helper_cpu`; by default another CPU of the process's set than the loop's, the loop's where it has
  only one). On the loop's core each of their wake-ups preempts it (ur_rtde 1.6.5's receive threads poll their
  socket every 100 µs, 14–15 % of a core each, idle or not; the hosted client's cycle thread yields on each of
  its polls). Measured on the 2-core VM with `bench/rtde_loop.py` (the other core the emulator's), two runs each
  way: helpers on the other core, loop work p50 60 µs, period error p99 0.54 / 0.60 ms, 2 / 3 missed cycles
  of 15001; helpers on the loop's core, work p50 126–129 µs, p99 0.66 / 0.62 ms, 19 / 47 missed. On a machine
  that also runs the controller emulator, give the emulator a CPU other than the loop's: a spinning wait at
  equal priority on a shared core holds off the very thread that is to publish the sample.
* A short **GIL switch interval** (`switch_interval_s`, 0.5 ms; Python's default is 5 ms): when another
  Python thread took the GIL while the loop was in a driver call, the loop gets it back within that time
  instead of up to 5 ms later. Measured on the 2-core VM: period error p99 0.51 ms in both of two 30 s runs,
  against 0.62 and 0.71 ms with the default interval in the runs between them.
Garbage collection is off during every `Loop.run`, real-time or not (throwctl.control.loop).

Everything is restored on exit: each thread's previous policy and priority, the CPU sets and the switch
interval.
Where the host does not permit real-time scheduling (no root / CAP_SYS_NICE, RLIMIT_RTPRIO 0, not Linux),
the loop runs with normal scheduling and `note` says so; nothing raises. `mlockall` is not available from
the Python standard library, so pages are not locked.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Iterable

DEFAULT_PRIORITY = 50     # mid-range: above every normal thread, below the kernel's own RT threads (99)


@dataclass(frozen=True)
class Realtime:
    """How the control loop runs while a throw executes (see the module doc)."""

    priority: int = DEFAULT_PRIORITY     # SCHED_FIFO priority of the control thread (2–97)
    cpu: int | None = None               # pin the control thread to this CPU (None: not pinned, nor the helpers)
    helper_cpu: int | None = None        # pin the helper threads here (None: another CPU than `cpu`, if any)
    switch_interval_s: float | None = 5e-4   # sys.setswitchinterval for the run (None: leave it)

    @classmethod
    def for_arm(cls, arm) -> "Realtime | None":
        """From the rig's `[arm]` (realtime, realtime_priority, realtime_cpu, realtime_helper_cpu); None when
        realtime is off."""
        if not getattr(arm, "realtime", False):
            return None
        cpu, helper = getattr(arm, "realtime_cpu", -1), getattr(arm, "realtime_helper_cpu", -1)
        return cls(priority=getattr(arm, "realtime_priority", DEFAULT_PRIORITY), cpu=None if cpu < 0 else cpu,
                   helper_cpu=None if helper < 0 else helper)


def _fifo_supported() -> bool:
    return all(hasattr(os, n) for n in ("sched_setscheduler", "sched_getscheduler", "sched_getparam",
                                        "SCHED_FIFO", "sched_param"))


def _other_cpu(cpu: int | None) -> int | None:
    """The first CPU of this process's set other than `cpu`; `cpu` itself where the set has no other."""
    if cpu is None:
        return None
    return next((c for c in sorted(os.sched_getaffinity(0)) if c != cpu), cpu)


class RealtimeSection:
    """Apply `Realtime` to the calling thread (and the given helper threads) for a `with` block.

    `note` says what was applied, e.g. "SCHED_FIFO 50 (2 helper threads at 51), cpu 1, switch interval
    0.5 ms", or why not ("SCHED_FIFO not applied (Operation not permitted); normal scheduling")."""

    def __init__(self, config: Realtime | None, helper_threads: Iterable[int] = ()):
        self.config = config
        self.helpers = [int(t) for t in helper_threads]
        self.note = "off"
        self._restore: list[tuple[int, int, int]] = []     # (tid, policy, priority)
        self._affinity: list[tuple[int, set[int]]] = []   # (tid, CPU set before)
        self._switch: float | None = None

    def __enter__(self) -> "RealtimeSection":
        c = self.config
        if c is None:
            return self
        parts = []
        if not _fifo_supported():
            parts.append("SCHED_FIFO not available on this platform; normal scheduling")
        else:
            try:
                self._set(0, c.priority)                # 0 = the calling thread (Linux: per thread)
            except OSError as e:
                parts.append(f"SCHED_FIFO not applied ({e.strerror or e}); normal scheduling")
            else:
                helper = min(c.priority + 1, 98)
                n_help = sum(self._try_set(t, helper) for t in self.helpers)
                parts.append(f"SCHED_FIFO {c.priority} ({n_help} helper threads at {helper})")
        if hasattr(os, "sched_setaffinity"):
            helper_cpu = _other_cpu(c.cpu) if c.helper_cpu is None else c.helper_cpu   # before the loop is pinned
            if c.cpu is not None:
                parts.append(self._pin([0], c.cpu, "cpu"))
            if helper_cpu is not None and self.helpers:
                parts.append(self._pin(self.helpers, helper_cpu, "helpers on cpu"))
        if c.switch_interval_s is not None:
            self._switch = sys.getswitchinterval()
            sys.setswitchinterval(c.switch_interval_s)
            parts.append(f"switch interval {c.switch_interval_s * 1e3:g} ms")
        self.note = ", ".join(parts)
        return self

    def _pin(self, tids: list[int], cpu: int, what: str) -> str:
        """Pin threads to one CPU (0: the calling thread), keeping each one's CPU set to restore."""
        pinned = 0
        for tid in tids:
            try:
                before = os.sched_getaffinity(tid)
                os.sched_setaffinity(tid, {cpu})
            except OSError as e:
                if tid == 0:
                    return f"{what} {cpu} refused ({e.strerror or e})"
                continue          # a helper that has ended
            self._affinity.append((tid, before))
            pinned += 1
        return f"{what} {cpu}" if tids == [0] or pinned == len(tids) else f"{pinned} {what} {cpu}"

    def _set(self, tid: int, priority: int) -> None:
        policy, prio = os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        self._restore.append((tid, policy, prio))

    def _try_set(self, tid: int, priority: int) -> bool:
        try:
            self._set(tid, priority)
            return True
        except OSError:           # the thread has ended, or not permitted for it
            return False

    def __exit__(self, *exc) -> None:
        for tid, policy, prio in reversed(self._restore):
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(prio))
            except OSError:
                pass
        self._restore.clear()
        for tid, cpus in reversed(self._affinity):
            try:
                os.sched_setaffinity(tid, cpus)
            except OSError:
                pass
        self._affinity.clear()
        if self._switch is not None:
            sys.setswitchinterval(self._switch)
            self._switch = None

