"""Jerk-limited joint trajectories (Ruckig): reach a state *with velocity and acceleration*, brake to rest.

A `JointTrajectory` is a sequence of segments (plus an optional leading hold) sampled on one time axis: Ruckig's,
and `ConstantJerk` (a throw's release window: every joint at a constant jerk, one phase of Ruckig's own form,
which Ruckig joins at both ends).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import chain

import numpy as np
import ruckig


@dataclass(frozen=True)
class MotionLimits:
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def scaled(self, speed: float = 1.0, accel: float = 1.0) -> "MotionLimits":
        return MotionLimits(self.velocity * speed, self.acceleration * accel, self.jerk * accel)


class TrajectoryError(ValueError):
    pass


def arrival_problem(qd, qdd, limits: MotionLimits) -> str | None:
    """Why no jerk-limited motion can arrive at velocity `qd` with acceleration `qdd`, or None. Besides a speed or
    an acceleration beyond the limits: a joint that arrives accelerating was moving at qd − qdd·|qdd| / 2·jerk
    an instant before (its acceleration can build up no faster than the jerk limit allows), and that speed must
    be within the limit too. Ruckig refuses such a target state by the same test, without naming the joint."""
    rows = zip(np.asarray(qd, float).tolist(), np.asarray(qdd, float).tolist(), limits.velocity.tolist(),
               limits.acceleration.tolist(), limits.jerk.tolist())
    for i, (v, a, v_max, a_max, j_max) in enumerate(rows, start=1):
        before = abs(v - a * abs(a) / (2.0 * j_max))
        if abs(v) > v_max:
            return f"joint {i} would arrive at {abs(v):.2f} rad/s, above its limit {v_max:.2f}"
        if abs(a) > a_max:
            return f"joint {i} would arrive accelerating at {abs(a):.1f} rad/s², above its limit {a_max:.1f}"
        if before > v_max:
            return (f"joint {i} would pass {before:.2f} rad/s, above its limit {v_max:.2f}, on its way to "
                    f"{abs(v):.2f} rad/s at {abs(a):.1f} rad/s²")
    return None


# One Ruckig per number of joints, made once. Offline `calculate(input, trajectory)` keeps nothing between calls
# (its calculator's buffers are scratch, overwritten by every calculation), and the bindings never release the
# GIL, so threads planning at once cannot share a calculation; building one per segment cost a tenth of a solve.
_RUCKIG: dict[int, ruckig.Ruckig] = {}


def _solve(inp: ruckig.InputParameter, what: str) -> ruckig.Trajectory:
    dof = inp.degrees_of_freedom
    traj = ruckig.Trajectory(dof)
    otg = _RUCKIG.get(dof)
    if otg is None:
        otg = _RUCKIG[dof] = ruckig.Ruckig(dof)
    try:
        result = otg.calculate(inp, traj)
    except ruckig.RuckigError as e:               # an input Ruckig refuses outright: its message, on one line
        said = " ".join(str(e).replace("[ruckig]", "").split())
        raise TrajectoryError(f"no jerk-limited trajectory {what}: {said}") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TrajectoryError(f"no jerk-limited trajectory {what} ({result.name})")
    return traj


def _row(v) -> list:
    """A joint vector as the list Ruckig's setters take (list() of a numpy array would box every element)."""
    return v.tolist() if isinstance(v, np.ndarray) else list(v)


def _input(q, qd, qdd, limits: MotionLimits) -> ruckig.InputParameter:
    inp = ruckig.InputParameter(len(q))
    inp.current_position, inp.current_velocity, inp.current_acceleration = _row(q), _row(qd), _row(qdd)
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    return inp


def reach(q0, q1, qd1, qdd1, limits: MotionLimits, qd0=None, qdd0=None) -> ruckig.Trajectory:
    """Time-optimal, time-synchronised motion from (q0, qd0, qdd0) to the state (q1, qd1, qdd1)."""
    rest = [0.0] * len(q0)
    inp = _input(q0, rest if qd0 is None else qd0, rest if qdd0 is None else qdd0, limits)
    inp.target_position, inp.target_velocity, inp.target_acceleration = _row(q1), _row(qd1), _row(qdd1)
    try:
        return _solve(inp, "to the target state")
    except TrajectoryError:
        why = arrival_problem(qd1, qdd1, limits)     # asked only on failure: it costs nothing when Ruckig succeeds
        if why:
            raise TrajectoryError(why) from None
        raise


def brake(q0, qd0, qdd0, limits: MotionLimits) -> ruckig.Trajectory:
    """Come to rest as fast as the limits allow, wherever that is (checked by the envelope afterwards)."""
    inp = _input(q0, qd0, qdd0, limits)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.target_velocity = [0.0] * len(q0)
    inp.target_acceleration = [0.0] * len(q0)
    return _solve(inp, "to brake")


class ConstantJerk:
    """Every joint at constant jerk for `duration` s from (q0, q̇0, q̈0): what Ruckig's trajectories offer the
    samplers below (duration, at_time, the phases as rows), for one phase."""

    def __init__(self, q0, qd0, qdd0, jerk, duration: float):
        self.q0, self.qd0, self.qdd0, self.jerk = (np.asarray(x, float) for x in (q0, qd0, qdd0, jerk))
        self.duration = float(duration)

    def at_time(self, t: float) -> tuple[list, list, list]:
        q, v, a, j = self.q0, self.qd0, self.qdd0, self.jerk
        return ((q + t * (v + t * (a / 2 + t * j / 6))).tolist(), (v + t * (a + t * j / 2)).tolist(),
                (a + t * j).tolist())

    def rows(self) -> list[tuple]:
        """Per joint, the 40 numbers a Ruckig profile gives `_Profiles`: 0, seven phase durations, eight phase-start
        positions, speeds and accelerations, seven jerks, 0 (the one phase first, then the end state held)."""
        q1, qd1, qdd1 = self.at_time(self.duration)
        return [(0.0, self.duration, *[0.0] * 6, p, *[p1] * 7, v, *[v1] * 7, a, *[a1] * 7, j, *[0.0] * 7)
                for p, v, a, j, p1, v1, a1 in zip(self.q0.tolist(), self.qd0.tolist(), self.qdd0.tolist(),
                                                  self.jerk.tolist(), q1, qd1, qdd1)]

    def extrema(self) -> tuple[list, list]:
        """Per joint, the lowest and highest position: at an end, or where the speed passes zero inside."""
        lo, hi = [], []
        for p, v, a, j in zip(self.q0.tolist(), self.qd0.tolist(), self.qdd0.tolist(), self.jerk.tolist()):
            stops = [0.0, self.duration]
            if j != 0.0:                                  # v + a t + j t²/2 = 0
                disc = a * a - 2.0 * j * v
                if disc >= 0.0:
                    stops += [(-a + sign * math.sqrt(disc)) / j for sign in (-1.0, 1.0)]
            elif a != 0.0:
                stops.append(-v / a)
            xs = [p + t * (v + t * (a / 2 + t * j / 6)) for t in stops if 0.0 <= t <= self.duration]
            lo.append(min(xs))
            hi.append(max(xs))
        return lo, hi


def _rows(traj) -> list[tuple]:
    if isinstance(traj, ConstantJerk):
        return traj.rows()
    return [(0.0, *p.t, *p.p, *p.v, *p.a, *p.j, 0.0) for p in traj.profiles[0]]


def _extrema(traj) -> tuple[list, list]:
    if isinstance(traj, ConstantJerk):
        return traj.extrema()
    return [e.min for e in traj.position_extrema], [e.max for e in traj.position_extrema]


class _Profiles:
    """The jerk profiles of a trajectory's segments as one table, evaluated for many (segment, time) pairs at once.

    For the ~130 instants of a plan's envelope check, reading every profile once and evaluating its cubics with
    numpy costs less than Ruckig's at_time per instant (each call builds Python lists); the cubic is Ruckig's own
    expression, so the values are the same."""

    def __init__(self, trajs: list[ruckig.Trajectory]):
        per_segment = [_rows(traj) for traj in trajs]
        dof = len(per_segment[0])
        # per joint profile: 0 and its phase durations, then its phase start p, v, a and its jerks (0 after the last
        # phase: a joint that has arrived keeps its final state)
        rows = [row for seg in per_segment for row in seg]
        table = np.fromiter(chain.from_iterable(rows), float, 40 * len(rows)).reshape(len(trajs), dof, 5, 8)
        table[:, :, 0] = np.cumsum(table[:, :, 0], axis=2)          # the phases' start times
        # the first phase start after t is where a time's phase ends; +inf: the last phase has no end
        self.ends = np.concatenate((table[:, :, 0], np.full((len(trajs), dof, 1), np.inf)), axis=2)
        self.table = table.reshape(-1)          # (start, p, v, a, j) of a (segment, joint, phase) 8 apart
        self.final = table[-1, :, 1, 7], table[-1, :, 2, 7]           # the last segment's final position and speed
        self.joint_offsets = np.arange(dof) * 40                      # a joint's first entry within a segment
        self.field_offsets = np.arange(0, 40, 8)[:, None, None]
        self.trajs = trajs
        # Pre-braking phases (an initial state beyond the limits) are rare: those segments sample Ruckig itself.
        self.exact = [i for i, traj in enumerate(trajs) if not isinstance(traj, ConstantJerk)
                      and any(p.brake.duration > 0 or p.accel.duration > 0 for p in traj.profiles[0])]

    def __call__(self, seg: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd), (n, dof), at times `local` (n,) from the start of segments `seg` (n,), 0 ≤ local."""
        k = np.argmax(local[:, None, None] < self.ends[seg], axis=2) - 1       # (n, dof) phase: the one before
        phase = seg[:, None] * (40 * len(self.joint_offsets)) + self.joint_offsets + k
        start, p, v, a, j = self.table[self.field_offsets + phase]
        dt = local[:, None] - start
        q, qd = p + dt * (v + dt * (a / 2 + dt * j / 6)), v + dt * (a + dt * j / 2)
        for i in self.exact:
            at = np.flatnonzero(seg == i)
            if at.size:
                states = [self.trajs[i].at_time(t)[:2] for t in local[at].tolist()]
                q[at], qd[at] = (np.array(x) for x in zip(*states))
        return q, qd


class JointTrajectory:
    """Segments back to back; `hold_s` of standing still at the first segment's start comes first."""

    def __init__(self, segments: list[tuple[str, "ruckig.Trajectory | ConstantJerk"]], hold_s: float = 0.0):
        self.names = [name for name, _ in segments]
        self._trajs = [t for _, t in segments]
        self.hold_s = hold_s
        starts = [hold_s]
        for t in self._trajs:
            starts.append(starts[-1] + t.duration)
        self.starts = starts[:-1]
        self.duration = starts[-1]
        self._q_first = np.array(self._trajs[0].at_time(0.0)[0])
        self._table = None        # the profiles as arrays, read when the trajectory is first sampled many times

    def _profiles(self) -> _Profiles:
        if self._table is None:
            self._table = _Profiles(self._trajs)
        return self._table

    def start_of(self, name: str) -> float:
        return self.starts[self.names.index(name)]

    def end_of(self, name: str) -> float:
        i = self.names.index(name)
        return self.starts[i] + self._trajs[i].duration

    def sample(self, t: float) -> tuple[list, list, list]:
        """(q, qd, qdd) at time t, clamped to [0, duration]."""
        if t <= self.hold_s:
            zero = [0.0] * len(self._q_first)
            return self._q_first.tolist(), zero, zero
        for start, traj in zip(reversed(self.starts), reversed(self._trajs)):
            if t >= start:
                return traj.at_time(min(t - start, traj.duration))
        raise AssertionError("unreachable")

    def sample_many(self, ts) -> tuple[np.ndarray, np.ndarray]:
        """(q, qd) at many times at once, evaluating Ruckig's jerk profiles as polynomials (vectorised)."""
        ts = np.clip(np.asarray(ts, float), 0.0, self.duration)
        q = np.empty((len(ts), len(self._q_first)))
        qd = np.zeros_like(q)
        q[:] = self._q_first
        seg = np.searchsorted(self.starts, ts, side="right") - 1      # the segment each time falls in; -1: the hold
        moving = np.flatnonzero(seg >= 0)
        if moving.size:
            seg = seg[moving]
            q[moving], qd[moving] = self._profiles()(seg, ts[moving] - np.asarray(self.starts)[seg])
        return q, qd

    def sample_segments(self, steps: dict[str, float], default: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, q, qd) with each segment sampled every `steps.get(name, default)` seconds, plus the two ends."""
        per_segment = [np.arange(0.0, traj.duration, steps.get(name, default))
                       for name, traj in zip(self.names, self._trajs)]
        seg = np.repeat(np.arange(len(per_segment)), [len(x) for x in per_segment])
        local = np.concatenate(per_segment)
        profiles = self._profiles()
        n = len(local) + 2
        ts, q, qd = np.empty(n), np.empty((n, len(self._q_first))), np.empty((n, len(self._q_first)))
        ts[0], q[0], qd[0] = 0.0, self._q_first, 0.0
        ts[1:-1] = np.asarray(self.starts)[seg] + local
        q[1:-1], qd[1:-1] = profiles(seg, local)
        ts[-1], (q[-1], qd[-1]) = self.duration, profiles.final         # the final state, straight from the profiles
        return ts, q, qd

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact per-joint extrema over the whole trajectory (Ruckig's analytic extrema)."""
        lows, highs = zip(*(_extrema(t) for t in self._trajs))
        return np.min(lows, axis=0), np.max(highs, axis=0)
