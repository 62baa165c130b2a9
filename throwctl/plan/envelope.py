"""The safety envelope every trajectory must stay inside over its whole duration, checked before motion."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from throwctl.plan.kinematics import SerialArm
from throwctl.plan.trajectory import JointTrajectory


@dataclass(frozen=True)
class Workspace:
    base_position: np.ndarray
    floor_z: float
    min_clearance: float      # lowest any moving frame (elbow … TCP) may go above the floor
    fence_radius: float       # no moving point farther than this from the base axis (the cell fence)
    base_keepout_radius: float


@dataclass(frozen=True)
class EnvelopeReport:
    ok: bool
    reason: str
    min_height_m: float
    max_radius_m: float
    min_base_distance_m: float
    max_speed_ratio: float

    def to_dict(self) -> dict:
        return asdict(self)


# Sampling step per segment. Between samples a point can stray from the sampled path by about a·h²/8 (a its
# acceleration): ≲ 0.6 mm for the swing and brake (≤ ~40 m/s², 10 ms) and for the slower approach (≤ ~5 m/s²,
# 30 ms) — far inside the envelope's margins.
SAMPLE_S = {"approach": 0.03}
DEFAULT_SAMPLE_S = 0.01


def check(traj: JointTrajectory, arm: SerialArm, velocity_limit: np.ndarray, ws: Workspace) -> EnvelopeReport:
    """Joint positions (exact extrema), joint speeds and the workspace (sampled) along `traj`."""
    ts, q, qd = traj.sample_segments(SAMPLE_S, DEFAULT_SAMPLE_S)
    return check_samples(ts, q, qd, arm, velocity_limit, ws, position_range=traj.position_range())


def check_samples(ts: np.ndarray, q: np.ndarray, qd: np.ndarray, arm: SerialArm, velocity_limit: np.ndarray,
                  ws: Workspace, *, position_range: tuple[np.ndarray, np.ndarray] | None = None,
                  qdd: np.ndarray | None = None, acceleration_limit: np.ndarray | None = None) -> EnvelopeReport:
    """The same checks on sampled setpoints (n, 6), e.g. a logged throw about to be replayed; the joint range
    is the samples' own unless `position_range` gives the exact extrema; accelerations when both are given.
    A setpoint that is not a number fails first (NaN fails no comparison: every other check would pass it)."""
    for name, values in (("position", q), ("speed", qd), ("acceleration", qdd)):
        # a NaN or an infinity carries through the sum: one reduction decides, the mask only when it fails
        if values is not None and not math.isfinite(values.sum()) and not np.isfinite(values).all():
            k, i = np.argwhere(~np.isfinite(values))[0]
            return EnvelopeReport(False, f"joint {i + 1} {name} at t={ts[k]:.3f} s is {values[k, i]} "
                                         f"(a setpoint must be a finite number)", np.nan, np.nan, np.nan, np.nan)
    bz = float(ws.base_position[2])
    heights, radial2 = arm.heights_and_radii(q, ws.base_position[:2])
    # the moving frames (elbow … TCP), (6, n); squared radii: the root of an extreme is the extreme of the roots
    heights, radial2 = heights[2:], radial2[2:]
    # Points low enough to hit the pedestal or the base must keep out of the cylinder around the base axis.
    near_base = heights[2:] < bz + 0.25
    min_height = float(heights.min()) - ws.floor_z
    max_radius = math.sqrt(radial2.max())
    base_dist = math.sqrt(np.where(near_base, radial2[2:], np.inf).min())
    speed_ratio = float((np.abs(qd) / velocity_limit).max())
    lo, hi = position_range if position_range is not None else (q.min(axis=0), q.max(axis=0))

    def report(reason: str = "") -> EnvelopeReport:
        return EnvelopeReport(not reason, reason, min_height, max_radius, base_dist, speed_ratio)

    for i, (low, high, lower, upper) in enumerate(zip(lo.tolist(), hi.tolist(), arm.lower.tolist(),
                                                      arm.upper.tolist())):
        if low < lower or high > upper:
            return report(f"joint {i + 1} would travel to [{low:.2f}, {high:.2f}] rad, outside its limits "
                          f"[{lower:.2f}, {upper:.2f}]")
    if speed_ratio > 1.0 + 1e-6:
        return report(f"a joint would move at {speed_ratio:.0%} of its speed limit")
    # The positions themselves, not only the speeds that come with them: setpoints that jump (a logged stream
    # edited, or corrupted) would be followed at whatever speed the jump takes. A smooth trajectory's
    # differences are averages of its speed and acceleration, so they stay within the same limits.
    dt = ts[1:] - ts[:-1]
    step = dt > 0                                  # a plan's samples may repeat an instant at segment ends
    dts = dt[step]
    v = (q[1:] - q[:-1])[step] / dts[:, None]
    moved = np.abs(v) / velocity_limit
    if moved.size and moved.max() > 1.0 + 1e-3:
        k, i = np.unravel_index(np.argmax(moved), moved.shape)
        t0 = ts[:-1][step][k]
        return report(f"joint {i + 1} would move {abs(v[k, i]) * dts[k]:.3f} rad between the setpoints at "
                      f"t={t0:.3f} s and {t0 + dts[k]:.3f} s: {moved[k, i]:.0%} of its speed limit")
    if qdd is not None and acceleration_limit is not None:
        ratio = np.abs(qdd) / acceleration_limit
        if ratio.max() > 1.0 + 1e-6:
            i = int(np.argmax(ratio.max(axis=0)))
            return report(f"joint {i + 1} would accelerate at {ratio.max():.0%} of its limit "
                          f"({acceleration_limit[i]:.1f} rad/s²)")
        if step.all() and len(v) > 1:              # a stream, no instant repeated: its positions' acceleration
            a = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
            ratio = np.abs(a) / acceleration_limit
            if ratio.max() > 1.0 + 1e-3:
                k, i = np.unravel_index(np.argmax(ratio), ratio.shape)
                return report(f"joint {i + 1}'s setpoints would accelerate at {ratio[k, i]:.0%} of its limit "
                              f"({acceleration_limit[i]:.1f} rad/s²) at t={ts[k + 1]:.3f} s")
    if min_height < ws.min_clearance:
        k = int(np.argmin((heights - ws.floor_z).min(axis=0)))
        return report(f"the arm would come within {min_height:.2f} m of the floor at t={ts[k]:.2f} s "
                      f"(minimum clearance {ws.min_clearance:.2f} m)")
    if max_radius > ws.fence_radius:
        return report(f"the arm would reach {max_radius:.2f} m from the base axis "
                      f"(fence radius {ws.fence_radius:.2f} m)")
    if base_dist < ws.base_keepout_radius:
        return report(f"the arm would pass {base_dist:.2f} m from the base axis "
                      f"(keep-out radius {ws.base_keepout_radius:.2f} m)")
    return report()
