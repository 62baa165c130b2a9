"""The real-time loop: one setpoint per control period on an injected clock, the release fired from the
measured robot clock, and the arm stopped on Ctrl-C, on any exception and on a streak of missed deadlines from
`prepare_servo` on (before it, nothing was sent).

Before anything moves (and before `prepare_servo`) the loop samples the trajectory at every cycle's instant
(a sampler must be a function of time only) and checks each setpoint against the arm's limits: a run with a
bad setpoint anywhere is refused (`RunRefused`) before its first one, and a cycle looks its setpoint up instead
of sampling it (bench/cold_cycle.py: code run once every 2 ms takes 5-10 times as long as back to back, caches
gone cold; only the release timer still samples, in the few cycles round the release).

Each cycle: wait for the cycle's instant (in lock-step simulation this advances the physics) → read the
measured state → look up the setpoint → send it → fire the gripper at the release command time,
on the measured robot clock or, given the arm's tracking lag, when the measured joint state has reached the
release command's point of the trajectory (throwctl.control.release). With something recording, the run's
joint states go through the cycle journal (throwctl.record.journal): its rows hold the run's setpoints from
before the first cycle, each cycle reads the measured state into its row (`Arm.state_into(q, qd)`) and stamps
the row once the setpoint was sent; no recording call per cycle.

The arm's run hooks (drivers.base.Arm, no-ops by default): `prepare_servo()` before the first cycle (ur5e.rtde
arms the controller's watchdog there: a blocking round trip of several ms that would otherwise make the first
cycles late), `finish_servo()` after the last (ur5e.rtde ends the stream and disarms the watchdog, which would
otherwise stop the controller's program between runs); a run that raises from `prepare_servo` on stops the
arm instead. With `realtime` set, each run executes under `throwctl.control.realtime` (SCHED_FIFO when
permitted, the arm's `helper_threads` above the loop, optional CPU); `LoopResult.realtime` says what was
applied. No run has garbage-collection pauses (`_no_collections`).
"""
from __future__ import annotations

import gc
import logging
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable

import numpy as np

from drivers.base import Arm, BadMeasurement, Clock, Gripper, JointState
from throwctl.control.realtime import Realtime, RealtimeSection
from throwctl.control.release import ReleaseTimer, Sampler
from throwctl.record.journal import MAX_T_S, T_MEASURED, Run, local_run
from throwctl.record.writer import cycle_journal

Record = Callable[[str, float, dict], None]
log = logging.getLogger(__name__)


class DeadlineMissed(RuntimeError):
    """The loop missed too many control periods in a row; the arm was stopped."""


class RunRefused(ValueError):
    """A run's setpoints break the arm's limits: refused before its first setpoint was sent."""


class SetpointRefused(RuntimeError):
    """A streaming run's controller gave a setpoint that breaks the arm's limits: not sent; the arm was stopped."""


Controller = Callable[[float, JointState], tuple]   # (run time, measured state) -> (q, qd, qdd), decided live


@dataclass(frozen=True)
class MeasuredStates:
    """The measured joint states of a run's cycles, one row each (kept when asked: calibration fits them)."""

    t: np.ndarray                  # (n,) device time
    q: np.ndarray                  # (n, dof)
    qd: np.ndarray


@dataclass
class LoopResult:
    t_start: float                 # device time of the first cycle
    cycles: int
    missed_deadlines: int
    max_late_s: float
    t_open_command: float | None   # device time the gripper was told to open
    release_shift_s: float | None  # when it was: after (+) the clock's instant by how far the arm ran behind
    stopped_early: bool            # `until` ended the run before the trajectory did
    work_s: np.ndarray | None      # per-cycle loop work (wall seconds), when profiling
    realtime: str = "off"          # what real-time scheduling the run had (RealtimeSection.note)
    measured: MeasuredStates | None = None   # every cycle's measured state, when the run was asked to keep them


def discard(topic: str, t: float, msg: dict) -> None:
    """The `record` of a loop that records nothing (not even its runs' joint states)."""


@contextmanager
def _no_collections():
    """No garbage collection while the loop runs: a collection is a pause of up to milliseconds in the middle
    of a cycle, and the loop's own garbage is freed by reference counting anyway (no cycles). `gc.freeze()`
    also moves what exists into the permanent generation, so the first collection after the run does not
    walk the whole heap in one go either. Both are undone at exit."""
    enabled = gc.isenabled()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if enabled:
            gc.enable()


class Loop:
    def __init__(self, arm: Arm, gripper: Gripper, clock: Clock, *, record: Record = discard,
                 max_missed_streak: int = 5, realtime: Realtime | None = None):
        self.arm, self.gripper, self.clock = arm, gripper, clock
        self.period = arm.period_s
        self.record = record
        self.max_missed_streak = max_missed_streak
        self.realtime = realtime       # None: normal scheduling (lock-step sims are CPU-bound: never FIFO)

    @property
    def record(self) -> Record:
        return self._record

    @record.setter
    def record(self, record: Record) -> None:
        # a run's joint states go through the cycle journal (no recording call per cycle); nothing at all when
        # nothing records
        self._record = record
        self.journal = None if record is discard else cycle_journal(record)

    def run(self, sample: Sampler, duration: float, *, t_open: float | None = None, lag_s: float | None = None,
            until: Callable[[JointState], bool] | None = None, on_cycle: Callable[[float], None] | None = None,
            profile: bool = False, tag: int = 0, keep_states: bool = False) -> LoopResult:
        """Execute `sample` over [0, duration]; open the gripper at start + t_open on the measured clock or, with
        `lag_s` (the arm's tracking lag), when the measured arm has reached trajectory time t_open − lag_s.
        `until(state)` ends the run early; the state it is given may be a view of the journal's row: copy what
        is to be kept beyond the call. `keep_states`: the result holds every cycle's measured state."""
        setpoints = self._checked_setpoints(sample, duration)
        timer = None if t_open is None or lag_s is None else ReleaseTimer(sample, t_open, lag_s, self.period)
        return self._execute(setpoints, None, timer, t_open, until, on_cycle, profile, tag, keep_states)

    def stream(self, controller: Controller, duration: float, *, t_open: float | None = None,
               until: Callable[[JointState], bool] | None = None, on_cycle: Callable[[float], None] | None = None,
               profile: bool = False, tag: int = 0, keep_states: bool = False) -> LoopResult:
        """A run whose setpoints are decided as it goes (a policy, a reactive correction): each cycle
        `controller(t, measured state)` gives the setpoint for run time t, which is checked against the arm's
        limits before it is sent; a bad one is never sent, the arm is stopped and SetpointRefused raised. At most
        `duration` long; the gripper opens once the measured clock passes start + t_open. Recorded like a
        planned run (the commanded values written into each cycle's row before it is stamped)."""
        n = int(math.ceil(duration / self.period - 1e-9)) + 1
        blank = np.zeros((n, 3, self.arm.dof))          # the rows' commanded part, filled in cycle by cycle
        return self._execute(blank, controller, None, t_open, until, on_cycle, profile, tag, keep_states)

    def _execute(self, setpoints, controller, timer, t_open, until, on_cycle, profile, tag,
                 keep_states) -> LoopResult:
        journal = (self.journal(setpoints, tag) if self.journal is not None
                   else local_run(discard, setpoints, tag) if keep_states else None)
        try:
            try:
                self.arm.prepare_servo()
            except BaseException:
                self.arm.stop()
                raise
            with _no_collections(), RealtimeSection(self.realtime, self.arm.helper_threads) as rt:
                res = self._run(setpoints, controller, journal, timer, t_open, until, on_cycle, profile, tag)
            res.realtime = rt.note
            self.arm.finish_servo()
            if keep_states:
                res.measured = MeasuredStates(*journal.measured(res.cycles))
        except BaseException:
            if journal is not None:           # counts what a run that raised recorded; its own error comes first
                try:
                    journal.close()
                except Exception:             # noqa: BLE001
                    log.exception("recording the joint states of a run that failed")
            raise
        if journal is not None:
            journal.close()                   # after finish_servo: a local record gets its messages here
        return res

    def _checked_setpoints(self, sample: Sampler, duration: float) -> list[tuple]:
        """Every cycle's setpoint, each checked against the arm's limits: a stream with one bad setpoint is
        refused before its first one is sent, not stopped where it goes wrong."""
        period = self.period
        setpoints = [sample(k * period) for k in range(int(math.ceil(duration / period - 1e-9)) + 1)]
        broken = self.arm.limits.first_broken(setpoints)
        if broken is not None:
            k, why = broken
            raise RunRefused(f"setpoint {k} of {len(setpoints)} (t = {k * period:.3f} s) breaks the arm's limits, "
                             f"nothing sent: {why}")
        return setpoints

    def _run(self, setpoints, controller: Controller | None, journal: Run | None, timer: ReleaseTimer | None,
             t_open, until, on_cycle, profile, tag) -> LoopResult:
        period, arm, record, clock, max_t = self.period, self.arm, self.record, self.clock, MAX_T_S
        check = arm.limits.check
        wall = time.perf_counter
        n = len(setpoints)
        work = np.zeros(n) if profile else None
        clock.begin_run()                             # a paced sim clock re-anchors its wall grid here
        # the first cycle is the clock's next instant: the current one was already served (by the cycle that
        # ended the previous run, if any), and two setpoints for one instant would reach the arm as two steps
        t0 = clock.now() + period
        cells = None
        if journal is not None:
            journal.start(t0, period)
            cells = journal.cells
            state_into = arm.state_into
        t_fire = None if t_open is None else t0 + t_open - 1e-9
        missed = streak = 0
        max_late = 0.0
        opened: float | None = None
        k = 0
        try:
            for k in range(n):
                tk = t0 + k * period
                clock.wait_until(tk)
                w0 = wall()
                late = clock.lateness(tk)
                if late > max_late:
                    max_late = late
                if late >= period - 1e-9:     # the next cycle's instant has come: this one was missed
                    missed += 1
                    streak += 1
                    if streak >= self.max_missed_streak:
                        raise DeadlineMissed(f"missed {streak} control periods in a row "
                                             f"(last {late * 1e3:.1f} ms late)")
                else:
                    streak = 0
                if cells is None:
                    s = arm.state()
                else:
                    row, q_row, qd_row = cells[k]
                    s = state_into(q_row, qd_row)      # the measured state straight into its journal row
                if not 0.0 <= s.t < max_t:            # (NaN too) the release timing and the record need a time
                    raise BadMeasurement(f"the arm's measured state has time {s.t!r} (cycle {k}): the arm was "
                                         f"stopped")
                if controller is None:
                    q, qd, qdd = setpoints[k]
                else:
                    q, qd, qdd = controller(k * period, s)
                    why = check(q, qd)
                    if why:
                        raise SetpointRefused(f"the controller's setpoint for cycle {k} (t = {k * period:.3f} s) "
                                              f"breaks the arm's limits, not sent; the arm was stopped: {why}")
                    if cells is not None:
                        journal.command(k, q, qd, qdd)
                arm.servo(q, qd, qdd)
                if cells is not None:
                    row[T_MEASURED] = s.t             # the stamp: the cycle's record is complete, its setpoint sent
                if t_fire is not None and opened is None and (s.t >= t_fire if timer is None
                                                              else timer.due(s.t - t0, s.q)):
                    opened = self.gripper.release()
                    record("/gripper/command", opened, {"t": opened, "throw": tag, "command": "open"})
                if on_cycle is not None:
                    on_cycle(tk)
                if work is not None:
                    work[k] = wall() - w0
                if until is not None and until(s):
                    break
        except BaseException:
            arm.stop()
            raise
        return LoopResult(t_start=t0, cycles=k + 1, missed_deadlines=missed, max_late_s=max_late,
                          t_open_command=opened, release_shift_s=None if timer is None else timer.shift_s,
                          stopped_early=k + 1 < n,
                          work_s=None if work is None else work[:k + 1])
