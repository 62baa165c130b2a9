"""A joint-space path through waypoints at a joint speed, the corners rounded: what a UR program's blended `movej`
does, made jerk-limited with Ruckig.

Ruckig's community version has no intermediate waypoints, so each leg is its own Ruckig solve from one waypoint's
state to the next's. An inner waypoint is passed, not stopped at: its state is what one jerk-limited
rest-to-rest trapezoid along the whole path would have there (speed, and the acceleration of speeding up or
braking), along the mean direction of its two legs, with a joint that turns back there at rest. Each leg then
reaches its end state time-optimally, so the path bends smoothly near a waypoint rather than through a corner —
the role of a blend radius, with the jerk limited too — and waypoints on a line run nearly as one leg would. The
last waypoint is reached at rest.
"""
from __future__ import annotations

import numpy as np

from throwctl.plan.trajectory import JointTrajectory, MotionLimits, reach

PASS_SHARE = 1.0 - 1e-6
SHARE_OF_ACCEL = 0.5       # a waypoint passed while speeding up or braking: at this share of the path's acceleration


def _reachable(distance: float, a: float, j: float) -> float:
    """The speed reached from rest over `distance` accelerating at up to `a` with jerk `j`: the root of
    v²/2a + v·a/2j = distance (the acceleration ramps up over a/j first)."""
    return -a * a / (2 * j) + np.sqrt(a ** 4 / (4 * j * j) + 2 * a * distance)


def pass_states(waypoints: np.ndarray, speed: float, acceleration: np.ndarray,
                jerk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, dof) joint velocities and accelerations at the waypoints: rest at the ends; at an inner one, along the
    mean of its two legs' directions, the state a rest-to-rest jerk-limited trapezoid along the whole path has
    there (the path measured by its leading joint, paced at `speed`, accelerating as fast as the tightest joint
    of the two legs allows: SHARE_OF_ACCEL of that while speeding up or braking), and rest for a joint turning
    back there. Passing every waypoint at full speed instead would make Ruckig back up on a short leg to run."""
    w = np.asarray(waypoints, float)
    legs = np.diff(w, axis=0)
    lead = np.maximum(np.abs(legs).max(axis=1), 1e-12)             # each leg's largest joint move
    unit = legs / lead[:, None]                                     # per rad of the leading joint
    with np.errstate(divide="ignore"):            # the leading joint's acceleration and jerk, per leg
        accel = np.min(np.asarray(acceleration, float) / np.abs(unit), axis=1)
        jerks = np.min(np.asarray(jerk, float) / np.abs(unit), axis=1)
    s = np.concatenate([[0.0], np.cumsum(lead)])
    v, acc = np.zeros_like(w), np.zeros_like(w)
    for i in range(1, len(w) - 1):
        a, j = min(accel[i - 1], accel[i]), min(jerks[i - 1], jerks[i])
        up, down = _reachable(s[i], a, j), _reachable(s[-1] - s[i], a, j)
        pace = min(speed * PASS_SHARE, up, down)
        direction = (unit[i - 1] + unit[i]) / 2
        direction[legs[i - 1] * legs[i] <= 0.0] = 0.0
        direction /= max(np.abs(direction).max(), 1.0)
        v[i] = pace * direction
        if pace < speed * PASS_SHARE:                  # still speeding up, or already braking
            acc[i] = SHARE_OF_ACCEL * a * direction * (1.0 if up < down else -1.0)
    # a joint arriving braking at a was moving at |v| + a²/2j just before (jerk-limited): a is kept to what leaves
    # that within the speed
    room = np.sqrt(2 * np.asarray(jerk, float) * np.maximum(speed * PASS_SHARE - np.abs(v), 0.0))
    braking = acc * v < 0.0
    acc[braking] = np.clip(acc, -room, room)[braking]
    return v, acc


def through(waypoints, speed: float, limits: MotionLimits, names: list[str] | None = None,
            hold_s: float = 0.0) -> JointTrajectory:
    """The jerk-limited path from the first waypoint (at rest, after `hold_s` standing there) through the others
    to the last (at rest), each leg a segment named `names[i]` (default "leg 1", …)."""
    w = np.asarray(waypoints, float)
    if w.ndim != 2 or len(w) < 2:
        raise ValueError("a path needs at least two waypoints of one joint count")
    v, acc = pass_states(w, speed, limits.acceleration, limits.jerk)
    names = names or [f"leg {i}" for i in range(1, len(w))]
    return JointTrajectory([(name, reach(w[i], w[i + 1], v[i + 1], acc[i + 1], limits, qd0=v[i], qdd0=acc[i]))
                            for i, name in enumerate(names)], hold_s=hold_s)
