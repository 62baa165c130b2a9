"""Jerk-limited joint trajectories (Ruckig): reach a state *with velocity and acceleration*, brake to rest.

A `JointTrajectory` is a sequence of Ruckig segments (plus an optional leading hold) sampled on one time axis.
"""
from __future__ import annotations

from dataclasses import dataclass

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


def _solve(inp: ruckig.InputParameter, what: str) -> ruckig.Trajectory:
    traj = ruckig.Trajectory(inp.degrees_of_freedom)
    try:
        result = ruckig.Ruckig(inp.degrees_of_freedom).calculate(inp, traj)
    except ruckig.RuckigError as e:               # an input Ruckig refuses outright: its message, on one line
        said = " ".join(str(e).replace("[ruckig]", "").split())
        raise TrajectoryError(f"no jerk-limited trajectory {what}: {said}") from None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TrajectoryError(f"no jerk-limited trajectory {what} ({result.name})")
    return traj


def _input(q, qd, qdd, limits: MotionLimits) -> ruckig.InputParameter:
    inp = ruckig.InputParameter(len(q))
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(q), list(qd), list(qdd)
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    return inp


def reach(q0, q1, qd1, qdd1, limits: MotionLimits, qd0=None, qdd0=None) -> ruckig.Trajectory:
    """Time-optimal, time-synchronised motion from (q0, qd0, qdd0) to the state (q1, qd1, qdd1)."""
    n = len(q0)
    inp = _input(q0, np.zeros(n) if qd0 is None else qd0, np.zeros(n) if qdd0 is None else qdd0, limits)
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(q1), list(qd1), list(qdd1)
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


class _Polynomials:
    """One Ruckig trajectory's jerk profiles as arrays, evaluated for many times at once."""

    def __init__(self, traj: ruckig.Trajectory):
        profs = traj.profiles[0]
        self.traj = traj
        # Pre-braking phases (an initial state beyond the limits) are rare: then sample Ruckig itself.
        self.exact = any(p.brake.duration > 0 or p.accel.duration > 0 for p in profs)
        self.edges = np.cumsum(np.array([[0.0, *p.t] for p in profs]), axis=1)   # (dof, 8) phase starts
        self.p = np.array([p.p for p in profs])
        self.v = np.array([p.v for p in profs])
        self.a = np.array([p.a for p in profs])
        self.j = np.array([[*p.j, 0.0] for p in profs])   # after its last phase a joint keeps its final state
        self.dof = np.arange(len(profs))

    def __call__(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.exact:
            q, qd, _ = zip(*(self.traj.at_time(float(t)) for t in ts))
            return np.array(q), np.array(qd)
        k = np.clip((ts[:, None, None] >= self.edges[None]).sum(axis=2) - 1, 0, 7)   # (n, dof) phase
        d = self.dof
        dt = ts[:, None] - self.edges[d, k]
        v0, a0, j = self.v[d, k], self.a[d, k], self.j[d, k]
        return self.p[d, k] + dt * (v0 + dt * (a0 / 2 + dt * j / 6)), v0 + dt * (a0 + dt * j / 2)


class JointTrajectory:
    """Segments back to back; `hold_s` of standing still at the first segment's start comes first."""

    def __init__(self, segments: list[tuple[str, ruckig.Trajectory]], hold_s: float = 0.0):
        self.names = [name for name, _ in segments]
        self._trajs = [t for _, t in segments]
        self.hold_s = hold_s
        starts = [hold_s]
        for t in self._trajs:
            starts.append(starts[-1] + t.duration)
        self.starts = starts[:-1]
        self.duration = starts[-1]
        self._q_first = np.array(self._trajs[0].at_time(0.0)[0])
        self._polys = [_Polynomials(t) for t in self._trajs]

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
        n = len(self._q_first)
        q = np.empty((len(ts), n))
        qd = np.zeros((len(ts), n))
        q[:] = self._q_first
        bounds = self.starts + [self.duration]
        for i, poly in enumerate(self._polys):
            sel = (ts >= bounds[i]) & ((ts < bounds[i + 1]) | (i == len(self._polys) - 1))
            if sel.any():
                q[sel], qd[sel] = poly(ts[sel] - bounds[i])
        return q, qd

    def sample_segments(self, steps: dict[str, float], default: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, q, qd) with each segment sampled every `steps.get(name, default)` seconds, plus the two ends."""
        ts, qs, qds = [np.zeros(1)], [self._q_first[None]], [np.zeros((1, len(self._q_first)))]
        for name, start, poly in zip(self.names, self.starts, self._polys):
            local = np.arange(0.0, poly.traj.duration, steps.get(name, default))
            q, qd = poly(local)
            ts.append(start + local)
            qs.append(q)
            qds.append(qd)
        last = self._polys[-1]
        ts.append(np.array([self.duration]))
        qs.append(last.p[None, :, -1])          # the final state, straight from the profiles
        qds.append(last.v[None, :, -1])
        return np.concatenate(ts), np.concatenate(qs), np.concatenate(qds)

    def position_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact per-joint extrema over the whole trajectory (Ruckig's analytic extrema)."""
        lo = np.array([[e.min for e in t.position_extrema] for t in self._trajs]).min(axis=0)
        hi = np.array([[e.max for e in t.position_extrema] for t in self._trajs]).max(axis=0)
        return lo, hi
