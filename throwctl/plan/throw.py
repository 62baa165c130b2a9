"""Plan one throw: target → release state → joint release state → Ruckig trajectory → envelope check.

The release is made robust to release-time error: besides the ballistic position and velocity, the TCP is
given the projectile's own acceleration (−g) at the release instant, so an object leaving a little early or
late starts on nearly the same parabola. The joint acceleration that does this is the limit-weighted
minimum-norm solution, which puts the work on the light wrist joints; when the limits do not allow all of it
(the acceleration limits, or the speed limit a joint decelerating into the release passes just before it), the
largest feasible share is used and reported as `accel_match`.

The preferred release is planned first; only when its trajectory cannot be had inside the envelope are the other
release candidates tried, so that a target some release reaches is thrown, and one none reaches is refused.

That matching holds at the release instant only: the brake follows at once, so a gripper opening tens of
milliseconds late throws from a decelerating hand. `plan_window_throw` instead rides a release window
(throwctl.plan.release_window) between the swing and the brake, fitted from a seed (a robust map's); each plan's
`robustness` says which of the two it is and, for a planner with a map, why the map was not used.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from operator import mul
from typing import Iterator

import numpy as np

from throwctl.plan import envelope
from throwctl.plan.envelope import EnvelopeReport, Workspace
from throwctl.plan.flight import G, Plane, Projectile, ReleaseVelocity, fly, solve_velocity
from throwctl.plan.kinematics import SerialArm
from throwctl.plan.release_window import ReleaseWindow, WindowScore, WindowState, fit, score
from throwctl.plan.trajectory import (ConstantJerk, JointTrajectory, MotionLimits, TrajectoryError,
                                      arrival_problem, brake, reach)


# Farther than any arm throws, by orders of magnitude; refused by name here rather than as "out of reach"
# after numpy's overflow warnings (the flight math squares distances).
FARTHEST_TARGET_M = 1000.0


class PlanRefused(ValueError):
    """The target cannot be thrown at safely; the message says why. Nothing has moved."""


@dataclass(frozen=True)
class Target:
    position: np.ndarray
    normal: np.ndarray
    radius: float
    sticky: bool = True           # a board that holds what hits it (False: a bin or floor, the object rolls on)

    @cached_property
    def plane(self) -> Plane:
        """Made once: a plan's flight solves and timing probes all fly onto it."""
        return Plane(point=self.position, normal=self.normal)


@dataclass(frozen=True)
class ThrowSettings:
    release_points: np.ndarray    # (k, 2): candidate (forward, up) from the base, in the plane towards the target
    seed_q: np.ndarray            # joint configuration family of the release pose (chooses the IK branch)
    elevations_rad: tuple[float, ...]
    motion: MotionLimits          # what throws may use (≤ the maker's limits)
    approach_speed: float         # fraction of `motion` for the move to the wind-up pose
    windup_margin: float          # wind-up distance as a multiple of the shortest accelerating distance
    period_s: float               # control period: the release command is put on the cycle grid
    tracking_lag_s: float         # calibrated: setpoint → measured motion
    release_delay_s: float        # calibrated: open command → object free
    prefer: str = "robust"        # "robust": least sensitive to release-time error; "sensitive": see SENSITIVE_DECEL
    # Per arm, the release poses at heading 0 (_heading_zero_poses), made on first use: a memo, so it is neither
    # compared nor shown, and dataclasses.replace starts an empty one (the poses depend on the settings).
    _poses: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @cached_property
    def approach_motion(self) -> MotionLimits:
        """The limits of the move to the wind-up pose."""
        return self.motion.scaled(self.approach_speed, self.approach_speed ** 2)

    @cached_property
    def elevation_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The elevations, 2 cos², tan and (cos, sin) rows (k, 2): what _candidates ranks with, made once per
        settings rather than per plan."""
        th = np.asarray(self.elevations_rad, float)
        return th, 2 * np.cos(th) ** 2, np.tan(th), np.stack([np.cos(th), np.sin(th)], axis=1)


@dataclass(frozen=True)
class ReleaseState:
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    speed: float
    elevation_rad: float
    accel_match: float            # share of the ballistic acceleration the TCP has at release (1 = all)
    timing_sensitivity_mm_per_ms: float


@dataclass(frozen=True)
class Robustness:
    """How a plan forgives the gripper's timing, and where its release came from."""

    source: str                       # "release candidate", or "robust map FILE"
    note: str                         # why a robust map in force was not used, else ""
    window: ReleaseWindow | None      # the window the release rides; None: one release state (see the module)
    state: WindowState | None         # the arm's motion through it (at the nominal release)
    score: WindowScore | None         # what the window gives, over its whole length

    def noted(self, note: str) -> "Robustness":
        return Robustness(self.source, note, self.window, self.state, self.score)

    def to_dict(self) -> dict:
        w = self.window
        return {"source": self.source, "note": self.note,
                "window_ms": None if w is None else [-w.early_s * 1e3, w.late_s * 1e3],
                "state": None if self.state is None else self.state.to_dict(),
                **({} if self.score is None else self.score.to_dict())}


ROBUST_BY_RELEASE = Robustness("release candidate", "", None, None, None)


@dataclass(frozen=True)
class Aim:
    """Where the plan aimed its physics: the target itself, or, with a residual in force, the point whose
    physics landing plus the miss learned there is the target (throwctl.plan.residual)."""

    source: str                   # "physics alone", or "residual RECORD"
    position: np.ndarray | None   # the aim (None: the target's own position)
    expected_miss_m: np.ndarray   # what the residual expects physics to miss by there (world, in the plane)
    sigma_m: float | None         # the residual's σ there (None: physics alone)

    def to_dict(self) -> dict:
        return {"source": self.source, "position": None if self.position is None else self.position.tolist(),
                "expected_miss_m": self.expected_miss_m.tolist(), "sigma_m": self.sigma_m}


PHYSICS_AIM = Aim("physics alone", None, np.zeros(3), None)
WINDOW_FIT_STEPS = 6          # Levenberg–Marquardt steps from a robust map's seed (a neighbour's window)
WINDOW_ON_TIME_M = 0.002      # a window whose on-time landing is farther from the target is not used


@dataclass(frozen=True)
class ThrowPlan:
    target: Target
    release: ReleaseState
    predicted_landing: np.ndarray
    flight_time_s: float
    q_start: np.ndarray
    q_windup: np.ndarray
    trajectory: JointTrajectory = field(repr=False)
    t_release: float              # trajectory time at which the *commanded* state is the release state
    tracking_lag_s: float
    release_delay_s: float
    envelope: EnvelopeReport
    robustness: Robustness
    aim: Aim

    @property
    def duration(self) -> float:
        return self.trajectory.duration

    def sample(self, t: float) -> tuple:
        """(q, qd, qdd) at trajectory time t: what the loop streams."""
        return self.trajectory.sample(t)

    @property
    def t_release_measured(self) -> float:
        """Trajectory time at which the measured arm passes the release state."""
        return self.t_release + self.tracking_lag_s

    @property
    def t_release_command(self) -> float:
        """Trajectory time at which to tell the gripper to open."""
        return self.t_release_measured - self.release_delay_s

    def to_dict(self) -> dict:
        r = self.release
        return {
            "target": {"position": self.target.position.tolist(), "normal": self.target.normal.tolist(),
                       "radius": self.target.radius},
            "release": {"q": r.q.tolist(), "qd": r.qd.tolist(), "qdd": r.qdd.tolist(),
                        "position": r.position.tolist(), "velocity": r.velocity.tolist(), "speed": r.speed,
                        "elevation_deg": math.degrees(r.elevation_rad), "accel_match": r.accel_match,
                        "timing_sensitivity_mm_per_ms": r.timing_sensitivity_mm_per_ms},
            "predicted_landing": self.predicted_landing.tolist(), "flight_time_s": self.flight_time_s,
            "q_start": self.q_start.tolist(), "q_windup": self.q_windup.tolist(),
            "segments": [{"name": n, "start_s": s, "end_s": self.trajectory.end_of(n)}
                         for n, s in zip(self.trajectory.names, self.trajectory.starts)],
            "hold_s": self.trajectory.hold_s, "duration_s": self.trajectory.duration,
            "t_release": self.t_release, "t_release_measured": self.t_release_measured,
            "t_release_command": self.t_release_command,
            "tracking_lag_s": self.tracking_lag_s, "release_delay_s": self.release_delay_s,
            "envelope": self.envelope.to_dict(), "robustness": self.robustness.to_dict(), "aim": self.aim.to_dict(),
        }


def weighted_min_norm_map(J, scale) -> list[tuple[float, float, float]]:
    """M (6 rows of 3) with x = M b minimising |x / scale| subject to J x = b (J: 3 rows of 6, of full row rank):
    joints share the demand in proportion to their limits. Jᵀ(JJᵀ)⁻¹ of the scaled Jacobian, in plain floats
    with the symmetric 3×3 inverse by cofactors (numpy's per-call overhead would be most of the cost);
    np.linalg.LinAlgError when JJᵀ is singular, as np.linalg.inv raises."""
    r0, r1, r2 = (list(map(mul, row, scale)) for row in J)
    a, b, c = sum(map(mul, r0, r0)), sum(map(mul, r0, r1)), sum(map(mul, r0, r2))
    d, e, f = sum(map(mul, r1, r1)), sum(map(mul, r1, r2)), sum(map(mul, r2, r2))
    i00, i01, i02 = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * i00 + b * i01 + c * i02
    if det == 0.0:
        raise np.linalg.LinAlgError("singular matrix")
    i00, i01, i02 = i00 / det, i01 / det, i02 / det
    i11, i12, i22 = (a * f - c * c) / det, (b * c - a * e) / det, (a * d - b * b) / det
    return [(s * (x * i00 + y * i01 + z * i02), s * (x * i01 + y * i11 + z * i12), s * (x * i02 + y * i12 + z * i22))
            for s, x, y, z in zip(scale, r0, r1, r2)]


def _mat_vec(rows, v) -> list[float]:
    """rows · v in plain floats (a 6×3 or 3×6 product: numpy's call overhead would dominate)."""
    return [sum(map(mul, row, v)) for row in rows]


def target_problem(target: Target) -> str | None:
    """Why `target` is not a target at all (a position that is not a point, a normal that is not a direction, a
    radius that is not positive), or None. NaN fails every comparison: without this it would pass the checks
    that follow and be refused, much later, as unreachable."""
    p, n = np.asarray(target.position, float).tolist(), np.asarray(target.normal, float).tolist()
    if not all(map(math.isfinite, p)):
        return f"target position ({', '.join(f'{x:g}' for x in p)}) m is not a point (finite numbers)"
    if not (all(map(math.isfinite, n)) and abs(math.hypot(*n) - 1.0) < 1e-6):   # hypot: no overflow on huge parts
        return f"target normal ({', '.join(f'{x:g}' for x in n)}) is not a direction (finite numbers, not all zero)"
    if not (math.isfinite(target.radius) and target.radius > 0):
        return f"target radius {target.radius:g} m must be a positive number"
    return None


def _check_target(target: Target, ws: Workspace, projectile: Projectile) -> None:
    why = target_problem(target)
    if why:
        raise PlanRefused(why)
    p, base = target.position.tolist(), ws.base_position.tolist()
    if p[2] < ws.floor_z - 1e-6:
        raise PlanRefused(f"target z={p[2]:.2f} m is below the floor (z={ws.floor_z:.2f} m)")
    if max(abs(x - b) for x, b in zip(p, base)) > FARTHEST_TARGET_M:
        raise PlanRefused(f"target ({', '.join(f'{x:g}' for x in p)}) m is beyond any throw's reach "
                          f"(more than {FARTHEST_TARGET_M:g} m from the robot's base)")
    horizontal = math.hypot(p[0] - base[0], p[1] - base[1])
    if horizontal < ws.base_keepout_radius + target.radius + 0.2:
        raise PlanRefused(f"target is {horizontal:.2f} m from the robot's base axis: the throw would "
                          f"hit the robot itself (must be ≥ {ws.base_keepout_radius + target.radius + 0.2:.2f} m)")


def release_pose(arm: SerialArm, seed_q: list, rotation: list, yaw: float,
                 point) -> tuple[list, list] | None:
    """Joint configuration and TCP position (plain floats) for a release at `point` = (forward, up) from the base,
    in the vertical plane at heading `yaw` from the base, the tool turned `rotation` (world, 3 rows: the seed
    pose's turned by yaw) and `seed_q` choosing the IK branch; None when the arm cannot take that pose."""
    bx, by, bz = arm.base[:3, 3].tolist()
    fwd, up = point
    p = [bx + fwd * math.cos(yaw), by + fwd * math.sin(yaw), bz + up]
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rotation
    q = arm.ik_rows((r00, r01, r02, p[0], r10, r11, r12, p[1], r20, r21, r22, p[2]), seed_q)
    return None if q is None else (q, p)


@dataclass(frozen=True)
class _Pose:
    """A release pose and what the ranking and the release state need of it, in plain floats."""

    q: list               # joint positions
    p: list               # TCP position
    J: list               # linear Jacobian, 3 rows of 6
    map: list             # TCP velocity -> joint velocity (limit-weighted minimum norm), 6 rows of 3


def _solved_pose(arm: SerialArm, seed_q: list, rotation: list, yaw: float, point, vmax: list) -> _Pose | None:
    """The release pose at `point` (release_pose) with its Jacobian and velocity map; None where the arm cannot
    take it or it is singular."""
    pose = release_pose(arm, seed_q, rotation, yaw, point)
    if pose is None:
        return None
    q, p = pose
    J = arm.jacobian_rows(q)[:3]
    try:
        return _Pose(q, p, J, weighted_min_norm_map(J, vmax))
    except np.linalg.LinAlgError:                        # a singular pose: the TCP cannot move every way
        return None


def _solved_poses(arm: SerialArm, settings: ThrowSettings, yaw: float) -> list[_Pose | None]:
    """Per release point, its pose at heading `yaw` from the base (_solved_pose)."""
    vmax = settings.motion.velocity.tolist()
    c, s = math.cos(yaw), math.sin(yaw)
    r0, r1, r2 = arm.fk(settings.seed_q)[:3, :3].tolist()          # the seed pose's tool, turned to the heading
    rotation = [[c * x - s * y for x, y in zip(r0, r1)], [s * x + c * y for x, y in zip(r0, r1)], r2]
    seed_q = settings.seed_q.tolist()
    seed_q[0] += yaw
    return [_solved_pose(arm, seed_q, rotation, yaw, point, vmax) for point in settings.release_points.tolist()]


def _turns_with_joint_1(arm: SerialArm, seed_1: float, yaw: float) -> bool:
    """Whether the IK at heading `yaw` is the IK at heading 0 with joint 1 turned by yaw. Turning the pose about
    joint 1's axis turns every closed-form branch's joint 1 alike, and ik_rows puts each branch's joint 1 on the
    turn nearest the seed's (also turned), within π of it; unless that π-band crosses joint 1's limits (at
    heading 0 or at yaw), no branch is shifted by a turn there, so each keeps its distance from the seed and the
    nearest branch stays the nearest."""
    lo, hi = float(arm.lower[0]), float(arm.upper[0])
    return lo <= seed_1 + yaw - math.pi and seed_1 + yaw + math.pi <= hi


def _heading_zero_poses(arm: SerialArm, settings: ThrowSettings) -> list[_Pose | None] | None:
    """The release poses at heading 0 (_solved_poses), made once per arm and settings; None when other headings
    do not follow from them by turning joint 1: a base whose axis is not vertical, or a seed too near joint 1's
    limits (_turns_with_joint_1)."""
    memo = settings._poses
    if arm not in memo:
        upright = arm.base[:3, 2].tolist() == [0.0, 0.0, 1.0]
        memo[arm] = (_solved_poses(arm, settings, 0.0)
                     if upright and _turns_with_joint_1(arm, float(settings.seed_q[0]), 0.0) else None)
    return memo[arm]


def _turned(pose: _Pose, yaw: float, point: list, base: list) -> _Pose:
    """`pose` (at heading 0) turned to heading `yaw` about the base's vertical axis: joint 1 turns by yaw, the TCP
    position (as release_pose puts it), the Jacobian's columns (per joint, a TCP velocity) and the map's rows turn
    with it (J' = R J, so J'ᵀ(J'J'ᵀ)⁻¹ = Jᵀ(JJᵀ)⁻¹ Rᵀ)."""
    c, s = math.cos(yaw), math.sin(yaw)
    q = list(pose.q)
    q[0] += yaw
    fwd, up = point
    jx, jy, jz = pose.J
    return _Pose(q, [base[0] + fwd * c, base[1] + fwd * s, base[2] + up],
                 [[c * x - s * y for x, y in zip(jx, jy)], [s * x + c * y for x, y in zip(jx, jy)], jz],
                 [(c * x - s * y, s * x + c * y, z) for x, y, z in pose.map])


def _poses_towards(arm: SerialArm, settings: ThrowSettings, yaw: float) -> list[_Pose | None]:
    """The release poses at heading `yaw`: the heading-0 poses turned (a few float operations instead of an IK
    solve, Jacobian and map per release point per plan) where they carry over, else solved at yaw."""
    zero = _heading_zero_poses(arm, settings)
    if zero is None or not _turns_with_joint_1(arm, float(settings.seed_q[0]), yaw):
        return _solved_poses(arm, settings, yaw)
    base = arm.base[:3, 3].tolist()
    return [None if pose is None else _turned(pose, yaw, point, base)
            for pose, point in zip(zero, settings.release_points.tolist())]


@dataclass(frozen=True)
class _Candidate:
    ratio: float          # peak joint speed / allowed speed (drag-free estimate, then exact)
    q: list               # joint positions (plain floats, as everything else here: 3- and 6-vectors)
    p: list               # TCP position
    J: list               # linear Jacobian, 3 rows of 6
    map: list             # TCP velocity -> joint velocity (limit-weighted minimum norm), 6 rows of 3
    elevation: float


def _candidates(arm: SerialArm, settings: ThrowSettings, target: Target, radius: float,
                keep: int | None) -> list[_Candidate]:
    """The `keep` (None: all) best (release point, elevation) pairs, ranked by the joint speed their drag-free
    throw needs.

    Drag-free speeds are closed-form, so ranking every pair is cheap; only the best few get the drag solve."""
    vmax = settings.motion.velocity.tolist()
    th, two_cos2, tan, cos_sin = settings.elevation_table
    aim = (target.position + radius * target.normal).tolist()      # the centre's position at touch-down
    base = arm.base[:3, 3].tolist()
    yaw = math.atan2(target.position[1] - base[1], target.position[0] - base[0])
    poses, dists, rises, unit_speeds = [], [], [], []
    for pose in _poses_towards(arm, settings, yaw):
        if pose is None:
            continue
        p = pose.p
        dx, dy = aim[0] - p[0], aim[1] - p[1]
        dist = math.sqrt(dx * dx + dy * dy)
        if dist < 1e-6:
            continue
        ux, uy = dx / dist, dy / dist
        poses.append(pose)
        dists.append(dist)
        rises.append(aim[2] - p[2])
        # joint speeds (shares of their limits) per m/s of TCP speed towards the target and upwards
        unit_speeds.append(([(m[0] * ux + m[1] * uy) / v for m, v in zip(pose.map, vmax)],
                            [m[2] / v for m, v in zip(pose.map, vmax)]))
    if not poses:
        return []
    dist = np.array(dists)[:, None]                      # (release points, 1) against (elevations,)
    den = two_cos2 * (dist * tan - np.array(rises)[:, None])
    ok = den > 1e-9
    speed = np.sqrt(G * dist ** 2 / np.where(ok, den, 1.0))
    # (release points, elevations, joints): cos·towards + sin·up of the unit speeds; the peak times the speed
    peak = np.abs(np.matmul(cos_sin, np.array(unit_speeds))).max(axis=2)
    scores = np.where(ok, speed * peak, np.inf)
    flat, n_el = scores.ravel().tolist(), scores.shape[1]
    out = []
    for b in np.argsort(scores, axis=None)[:keep].tolist():
        if math.isfinite(flat[b]):
            i, k = divmod(b, n_el)
            pose = poses[i]
            out.append(_Candidate(flat[b], pose.q, pose.p, pose.J, pose.map, float(th[k])))
    return out


CANDIDATES_SOLVED = 2     # how many of the best-ranked releases get the full drag solve
SPEED_MARGIN = 0.9        # releases below this share of the joint speed limit count as comfortable
SPEED_MAX = 0.98          # no release may need more of the joint speed limit than this
TIMING_PROBE_S = 0.002    # release-time error used to measure a release's sensitivity
# prefer="sensitive" (calibration throws, which must *show* the release delay in the landing). A robust release
# is a stationary point of landing(release time): the swing accelerates up to it and the brake decelerates
# after it, so the landing is furthest (floor) or lowest (board) when the object leaves on time and moves the
# same way whether it leaves early or late: < 2 mm/ms near it on the built-in rig, and early/late ambiguous.
# A sensitive release instead decelerates every joint in proportion to its speed (the TCP slows along its
# path) at this share of the joint acceleration limit: the speed peak moves ~ (this · a_max / jerk) before the
# release, so from there on through the brake a later release always lands shorter (floor) with a slope of
# several mm per ms at the planned instant. Among the candidate releases the most sensitive one is taken; its
# position and velocity land on the target as a robust one's do when the delay is right.
SENSITIVE_DECEL = 0.9


@dataclass(frozen=True)
class _Option:
    candidate: _Candidate
    rv: ReleaseVelocity
    qd: list
    qdd: list
    ratio: float
    share: float
    sensitivity: float    # landing shift per ms of release-time error (mm/ms), first order


# Slack under the jerk-limited arrival bound (arrival_share), so that rounding cannot put the state Ruckig gets
# just past it.
ARRIVAL_SLACK = 1e-6


def arrival_share(qd, qdd, limits: MotionLimits) -> float:
    """The largest share s ≤ 1 of `qdd` the swing can arrive with at `qd`. A joint arriving with acceleration a
    was moving at qd − a·|a| / 2·jerk an instant before (trajectory.arrival_problem); within the speed limit
    that needs (s·a)² / 2·jerk ≤ limit + sign(a)·qd, the speed it may still lose or gain before the release."""
    worst = 0.0                                   # plain floats: numpy's per-call overhead would dominate
    for v, a, v_max, j_max in zip(qd, qdd, limits.velocity.tolist(), limits.jerk.tolist()):
        room = v_max + (v if a > 0 else -v)
        worst = max(worst, a * a / (2.0 * j_max * max(room, 1e-12)))
    return 1.0 if worst <= 1.0 else (1.0 - ARRIVAL_SLACK) / math.sqrt(worst)


GRAVITY = (0.0, 0.0, -G)


def _timing_sensitivity(c: _Candidate, rv: ReleaseVelocity, a_tcp: list, projectile: Projectile,
                        plane: Plane) -> float:
    """How far (mm per ms, first order) the landing moves when the object leaves `TIMING_PROBE_S` late from a TCP
    accelerating at `a_tcp` through the release."""
    dt = TIMING_PROBE_S
    v = rv.velocity.tolist()
    late = fly([p + w * dt + 0.5 * a * dt * dt for p, w, a in zip(c.p, v, a_tcp)],
               [w + a * dt for w, a in zip(v, a_tcp)], projectile, plane)
    return math.inf if late is None else math.dist(late.landing.tolist(), rv.flight.landing.tolist()) / dt


def _release_state(arm: SerialArm, c: _Candidate, rv: ReleaseVelocity, motion: MotionLimits, target: Target,
                   projectile: Projectile, prefer: str = "robust") -> _Option:
    """Joint velocity for the release velocity, and the joint acceleration that gives the TCP the projectile's
    own acceleration (−g) as far as the limits allow (prefer="sensitive": a proportional deceleration instead,
    see SENSITIVE_DECEL), in both cases no more than the swing can arrive with (arrival_share); then how far
    the landing moves when the object leaves `TIMING_PROBE_S` late from that TCP motion."""
    vmax, amax = motion.velocity.tolist(), motion.acceleration.tolist()
    qd = _mat_vec(c.map, rv.velocity.tolist())
    ratio = max(abs(v) / m for v, m in zip(qd, vmax))
    jdot_qd = arm.jdot_qd(c.q, qd)[:3].tolist()
    if prefer == "sensitive":
        k = -SENSITIVE_DECEL / max(max(abs(v) / a for v, a in zip(qd, amax)), 1e-9)
        qdd = [k * v for v in qd]
        s = arrival_share(qd, qdd, motion)
        qdd = [x * s for x in qdd]
        a_tcp = [x + y for x, y in zip(_mat_vec(c.J, qdd), jdot_qd)]
        return _Option(c, rv, qd, qdd, ratio, 0.0, _timing_sensitivity(c, rv, a_tcp, projectile, target.plane))
    need = [g - x for g, x in zip(GRAVITY, jdot_qd)]
    qdd_full = _mat_vec(weighted_min_norm_map(c.J, amax), need)
    share = min(1.0, 0.9 / max(max(abs(x) / a for x, a in zip(qdd_full, amax)), 1e-9),
                arrival_share(qd, qdd_full, motion))
    a_tcp = [g - (1.0 - share) * x for g, x in zip(GRAVITY, need)]
    return _Option(c, rv, qd, [x * share for x in qdd_full], ratio, share,
                   _timing_sensitivity(c, rv, a_tcp, projectile, target.plane))


def _preference(prefer: str):
    """Sort key of options, preferred first: among releases with speed margin the one least sensitive to
    release-time error (the seed's release-robust configuration; prefer="sensitive": the most sensitive one);
    then, without margin, the one that needs the least joint speed."""
    sign = -1.0 if prefer == "sensitive" else 1.0

    def key(o: _Option) -> tuple[bool, float]:
        relaxed = o.ratio <= SPEED_MARGIN
        return (not relaxed, sign * o.sensitivity if relaxed else o.ratio)
    return key


def _options(arm: SerialArm, settings: ThrowSettings, target: Target, projectile: Projectile,
             ranked: list[_Candidate]) -> Iterator[_Option]:
    """Releases to try, in order: the drag-solved best-ranked candidates, preferred first; then, only asked for
    when none of those can be planned, every other candidate in rank order while its drag-free joint speed (a
    lower bound: drag only costs range) is within SPEED_MAX."""
    def solved(c: _Candidate) -> _Option | None:
        rv = solve_velocity(c.p, target.position, target.plane, projectile, c.elevation)
        return None if rv is None else _release_state(arm, c, rv, settings.motion, target, projectile,
                                                       settings.prefer)
    yield from sorted((o for o in map(solved, ranked) if o is not None), key=_preference(settings.prefer))
    for c in _candidates(arm, settings, target, projectile.radius_m, None)[len(ranked):]:
        if c.ratio > SPEED_MAX:
            return
        o = solved(c)
        if o is not None:
            yield o


def release_states(arm: SerialArm, target: Target, settings: ThrowSettings, projectile: Projectile,
                   n: int) -> list[WindowState]:
    """The joint states (q, q̇, q̈) of up to `n` of the releases plan_throw would try at `target`, in its order:
    where a release window's fit can start."""
    ranked = _candidates(arm, settings, target, projectile.radius_m, CANDIDATES_SOLVED)
    out = []
    for option in _options(arm, settings, target, projectile, ranked):
        out.append(WindowState.accelerating(option.candidate.q, option.qd, option.qdd))
        if len(out) == n:
            break
    return out


def plan_throw(arm: SerialArm, target: Target, q_now: np.ndarray, settings: ThrowSettings,
               projectile: Projectile, ws: Workspace, joint_velocity_limit: np.ndarray) -> ThrowPlan:
    """The throw at `target`, from rest at `q_now`, through the first release (see _options) whose trajectory
    Ruckig gives and the envelope accepts. When none does, PlanRefused saying why the preferred one failed, in
    one line: no other exception for any input."""
    _check_target(target, ws, projectile)
    if not all(map(math.isfinite, np.asarray(q_now, float).tolist())):
        raise PlanRefused(f"the arm's joint positions ({', '.join(f'{x:g}' for x in q_now)}) rad are not numbers")
    ranked = _candidates(arm, settings, target, projectile.radius_m, CANDIDATES_SOLVED)
    if not ranked:
        raise PlanRefused("no release pose of the arm can throw towards the target")
    refusals = []
    for option in _options(arm, settings, target, projectile, ranked):
        try:
            return _plan_release(arm, target, q_now, settings, ws, joint_velocity_limit, option)
        except PlanRefused as e:
            refusals.append(e)
    if not refusals:
        raise PlanRefused(f"no throw lands on {np.round(target.position, 2).tolist()} (out of reach)")
    if len(refusals) == 1:
        raise refusals[0]
    raise PlanRefused(f"no release candidate reachable ({len(refusals)} tried): {refusals[0]}")


def _segment(name: str, solve, *args):
    """One Ruckig segment of the throw; PlanRefused naming the segment when there is none."""
    try:
        return solve(*args)
    except TrajectoryError as e:
        raise PlanRefused(f"{name}: {e}") from None


@dataclass(frozen=True)
class _Motion:
    """The throw's trajectory from rest at q_now: wind-up, swing, the release window (if any), brake."""

    trajectory: JointTrajectory
    q_windup: list
    t_release: float          # trajectory time at which the commanded state is the nominal release
    envelope: EnvelopeReport


def _throw_motion(arm: SerialArm, q_now: np.ndarray, settings: ThrowSettings, ws: Workspace,
                  joint_velocity_limit: np.ndarray, arrive: tuple, window: ConstantJerk | None,
                  release_in_window_s: float) -> _Motion:
    """Wind-up, the swing to `arrive` = (q, q̇, q̈), `window` from there (None: the release is `arrive` itself),
    the brake from where it ends, a hold so the release command falls on a control cycle, and the envelope
    check; PlanRefused naming the segment or the limit that fails."""
    q_a, qd_a, qdd_a = (list(x) for x in arrive)
    # Wind-up: back along the arrival velocity, far enough to reach it under the acceleration limits.
    t_acc = max(abs(v) / a + a / j for v, a, j in zip(qd_a, settings.motion.acceleration.tolist(),
                                                       settings.motion.jerk.tolist()))
    back = 0.5 * t_acc * settings.windup_margin
    q_w = [q - v * back for q, v in zip(q_a, qd_a)]
    zero = [0.0] * len(q_a)
    approach = _segment("approach", reach, q_now, q_w, zero, zero, settings.approach_motion)
    swing = _segment("swing", reach, q_w, q_a, qd_a, qdd_a, settings.motion)
    leave = arrive if window is None else window.at_time(window.duration)
    stop = _segment("brake", brake, *leave, settings.motion)
    t_rel = approach.duration + swing.duration + release_in_window_s
    t_cmd = t_rel + settings.tracking_lag_s - settings.release_delay_s
    hold = (-t_cmd) % settings.period_s
    if t_cmd + hold < 0:
        raise PlanRefused("release delay is longer than the whole throw")
    middle = [] if window is None else [("window", window)]
    traj = JointTrajectory([("approach", approach), ("swing", swing), *middle, ("brake", stop)], hold_s=hold)
    report = envelope.check(traj, arm, joint_velocity_limit, ws)
    if not report.ok:
        raise PlanRefused(f"unsafe: {report.reason}")
    return _Motion(traj, q_w, hold + t_rel, report)


def _plan_release(arm: SerialArm, target: Target, q_now: np.ndarray, settings: ThrowSettings, ws: Workspace,
                  joint_velocity_limit: np.ndarray, option: _Option) -> ThrowPlan:
    """The throw through one release: wind-up, swing, brake and the envelope check; PlanRefused saying why not."""
    if option.ratio > SPEED_MAX:
        raise PlanRefused(f"the target needs {option.rv.speed:.2f} m/s at release, {option.ratio:.0%} of what the "
                          f"joints may give there (out of reach)")
    c, rv = option.candidate, option.rv
    motion = _throw_motion(arm, q_now, settings, ws, joint_velocity_limit, (c.q, option.qd, option.qdd), None, 0.0)
    release = ReleaseState(q=np.array(c.q), qd=np.array(option.qd), qdd=np.array(option.qdd), position=np.array(c.p),
                           velocity=rv.velocity, speed=rv.speed, elevation_rad=rv.elevation_rad,
                           accel_match=option.share, timing_sensitivity_mm_per_ms=option.sensitivity)
    return _throw_plan(target, release, rv.flight, q_now, settings, motion, ROBUST_BY_RELEASE)


def _throw_plan(target: Target, release: ReleaseState, flight, q_now, settings: ThrowSettings, motion: _Motion,
                robustness: Robustness) -> ThrowPlan:
    return ThrowPlan(target=target, release=release, predicted_landing=flight.landing, flight_time_s=flight.time_s,
                     q_start=np.asarray(q_now, float), q_windup=np.array(motion.q_windup),
                     trajectory=motion.trajectory, t_release=motion.t_release, tracking_lag_s=settings.tracking_lag_s,
                     release_delay_s=settings.release_delay_s, envelope=motion.envelope, robustness=robustness,
                     aim=PHYSICS_AIM)


def _clearance(arm: SerialArm, ws: Workspace):
    """Per row of joint positions, how far the lowest moving frame (elbow … TCP, as the envelope checks) is above
    the floor's clearance: what a window's fit keeps its swing's estimate above."""
    def above(q: np.ndarray) -> np.ndarray:
        heights, _ = arm.heights_and_radii(q, ws.base_position[:2])
        return heights[2:].min(axis=0) - (ws.floor_z + ws.min_clearance)
    return above


def plan_window_throw(arm: SerialArm, target: Target, q_now: np.ndarray, settings: ThrowSettings,
                      projectile: Projectile, ws: Workspace, joint_velocity_limit: np.ndarray, state: WindowState,
                      window: ReleaseWindow, source: str, fit_steps: int = WINDOW_FIT_STEPS) -> ThrowPlan:
    """The throw whose release rides `window` (fitted from `state` onto this target), or PlanRefused saying why
    not: the fit misses the target, the window needs more than the joints may give, or its trajectory cannot
    be had inside the envelope."""
    _check_target(target, ws, projectile)
    if not all(map(math.isfinite, np.asarray(q_now, float).tolist())):
        raise PlanRefused(f"the arm's joint positions ({', '.join(f'{x:g}' for x in q_now)}) rad are not numbers")
    plane = target.plane
    state = fit(arm, state, target.position, plane, projectile, settings.motion, window, iterations=fit_steps,
                clearance=_clearance(arm, ws))
    got = score(arm, state.at, target.position, plane, projectile, window)
    if got.on_time_m > WINDOW_ON_TIME_M:
        raise PlanRefused(f"the release window's fit lands {got.on_time_m * 100:.1f} cm from the target on time")
    start, end = state.state(window.start), state.state(window.end)
    seg = ConstantJerk(*start, state.jerk, window.end - window.start)
    m = settings.motion
    over = state.peak_speeds(window.start, window.end) / m.velocity
    if over.max() > 1.0:
        raise PlanRefused(f"the release window needs joint {int(np.argmax(over)) + 1} at {over.max():.0%} of its "
                          f"speed limit")
    why = arrival_problem(start[1], start[2], m)
    if why:
        raise PlanRefused(f"the release window's start: {why}")
    for name, (value, limit, unit) in (("acceleration", (np.maximum(np.abs(start[2]), np.abs(end[2])),
                                                         m.acceleration, "rad/s²")),
                                       ("jerk", (np.abs(state.jerk), m.jerk, "rad/s³"))):
        if np.any(value > limit):
            i = int(np.argmax(value / limit))
            raise PlanRefused(f"the release window needs joint {i + 1} at {value[i]:.1f} {unit} of {name}, above "
                              f"{limit[i]:.1f}")
    motion = _throw_motion(arm, q_now, settings, ws, joint_velocity_limit, start, seg, -window.start)
    p, v = arm.fk(state.q)[:3, 3], arm.tcp_velocity(state.q, state.qd)
    a_tcp = arm.tcp_acceleration(state.q, state.qd, state.qdd)
    speed = float(np.linalg.norm(v))
    flight = fly(p, v, projectile, plane)
    release = ReleaseState(q=state.q, qd=state.qd, qdd=state.qdd, position=p, velocity=v, speed=speed,
                           elevation_rad=math.asin(max(-1.0, min(1.0, v[2] / speed))),
                           accel_match=float(min(1.0, max(0.0, -a_tcp[2] / G))),
                           timing_sensitivity_mm_per_ms=got.sensitivity_mm_per_ms)
    return _throw_plan(target, release, flight, q_now, settings, motion, Robustness(source, "", window, state, got))
