"""A release window: a stretch of the throw over which the gripper may open anywhere and the object still lands
on the target.

A gripper opens tens of milliseconds early or late, and releasing δt late changes the release velocity by
(a_tcp − a_object)·δt: whatever the tool does besides following the object's own flight moves the landing. The
window is the motion the arm makes while the gripper may open: every joint at constant jerk (q, q̇, q̈ and the
jerk at the nominal release instant τ = 0), one phase of the profiles Ruckig joins at both ends (it reaches a
state with velocity and acceleration, and brakes from one). Its 24 numbers are chosen so that an object let go
anywhere in the window lands on the target: least squares on the landing errors at instants spread over the
window, with the joint speed, acceleration and jerk limits as penalties, and the floor's clearance along an
estimate of the swing into the window (`fit`: a hand rising through the window was lower before it). Constant acceleration (the
jerk held at 0) is not enough for far targets: where the joints are near their speed limit the window's ends
need other accelerations than its middle (37–62 mm worst errors on boards 1.7–2.1 m out, 4–5 mm with the
jerk). The seed deck's Method I (`method_one`) is the window with q̈ and the jerk at 0 (constant joint speed),
found by its own averaging iteration; both are scored the same way (`score`).

Pure: kinematics and the flight model in, arrays and dataclasses out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from throwctl.plan.flight import Plane, Projectile, fly, solve_velocity
from throwctl.plan.kinematics import SerialArm
from throwctl.plan.trajectory import MotionLimits


@dataclass(frozen=True)
class ReleaseWindow:
    """How early and how late (s, both ≥ 0) the gripper may open against the plan."""

    early_s: float = 0.030
    late_s: float = 0.070
    pad_s: float = 0.005      # the motion rides on this much beyond both ends (release jitter, a cycle's rounding)

    @property
    def start(self) -> float:
        return -self.early_s - self.pad_s

    @property
    def end(self) -> float:
        return self.late_s + self.pad_s


@dataclass(frozen=True)
class WindowState:
    """The arm at the nominal release: joint positions, speeds and accelerations, and the window's constant jerk."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray

    def at(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) at `tau` seconds from the nominal release."""
        return self.state(tau)[:2]

    def state(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈) at `tau` seconds from the nominal release."""
        j = self.jerk
        return (self.q + tau * (self.qd + tau * (self.qdd / 2 + tau * j / 6)), self.qd + tau * (self.qdd + tau * j / 2),
                self.qdd + tau * j)

    def peak_speeds(self, t0: float, t1: float) -> np.ndarray:
        """Per joint, the largest |q̇| over [t0, t1]: at an end, or inside where q̈ passes zero."""
        peak = np.maximum(np.abs(self.state(t0)[1]), np.abs(self.state(t1)[1]))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(self.jerk != 0.0, -self.qdd / self.jerk, np.nan)
        inside = (t > t0) & (t < t1)
        inner = np.abs(self.qd + t * (self.qdd + t * self.jerk / 2))
        return np.where(inside, np.maximum(peak, np.nan_to_num(inner)), peak)

    def vector(self) -> np.ndarray:
        return np.concatenate([self.q, self.qd, self.qdd, self.jerk])

    @classmethod
    def of(cls, x) -> "WindowState":
        x = np.asarray(x, float)
        n = len(x) // 4
        return cls(*(x[i * n:(i + 1) * n].copy() for i in range(4)))

    @classmethod
    def accelerating(cls, q, qd, qdd) -> "WindowState":
        """A window of constant acceleration through (q, q̇, q̈): where a fit starts from a single release state."""
        q = np.asarray(q, float)
        return cls(q.copy(), np.asarray(qd, float).copy(), np.asarray(qdd, float).copy(), np.zeros_like(q))

    def turned(self, yaw: float) -> "WindowState":
        """The same window about the base's vertical axis by `yaw` (joint 1 turned; an upright base)."""
        q = self.q.copy()
        q[0] += yaw
        return WindowState(q, self.qd.copy(), self.qdd.copy(), self.jerk.copy())

    def to_dict(self) -> dict:
        return {"q": self.q.tolist(), "qd": self.qd.tolist(), "qdd": self.qdd.tolist(), "jerk": self.jerk.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "WindowState":
        return cls(*(np.array(d[k], float) for k in ("q", "qd", "qdd", "jerk")))


MISSED = 10.0      # m: the error a release that never reaches the target's plane counts as


def landing_of(arm: SerialArm, q, qd, projectile: Projectile, plane: Plane) -> np.ndarray | None:
    """Where an object let go at joint state (q, q̇) lands on `plane` (drag-aware flight), or None."""
    f = fly(arm.fk(q)[:3, 3], arm.tcp_velocity(q, qd), projectile, plane)
    return None if f is None else f.landing


@dataclass(frozen=True)
class WindowScore:
    """What a window gives: the landing at the nominal release, the worst distance from the target over the
    window, and the steepest average slope from the on-time landing (mm per ms of release-time error)."""

    on_time_m: float            # on-time landing's distance from the target
    worst_m: float              # worst landing's distance from the target over the window
    sensitivity_mm_per_ms: float
    landing: np.ndarray         # the on-time landing

    def to_dict(self) -> dict:
        return {"on_time_m": self.on_time_m, "worst_m": self.worst_m,
                "sensitivity_mm_per_ms": self.sensitivity_mm_per_ms, "landing": self.landing.tolist()}


Sampler = Callable[[float], tuple]     # seconds from the nominal release -> (q, q̇) of the arm then


def score(arm: SerialArm, at: Sampler, target: np.ndarray, plane: Plane, projectile: Projectile,
          window: ReleaseWindow, step_ms: int = 5) -> WindowScore:
    """Landings every `step_ms` over the window (and on time) of the arm's motion `at` (a WindowState's `at`,
    or a planned trajectory's states around its release), against `target`."""
    ms = sorted(set(range(-round(window.early_s * 1e3), round(window.late_s * 1e3) + 1, step_ms)) | {0})
    land = {m: landing_of(arm, *at(m / 1e3), projectile, plane) for m in ms}
    on = land[0]
    if on is None or any(x is None for x in land.values()):
        return WindowScore(MISSED, MISSED, math.inf, np.full(3, np.nan) if on is None else on)
    worst = max(float(np.linalg.norm(x - target)) for x in land.values())
    slope = max(float(np.linalg.norm(x - on)) * 1e3 / abs(m) for m, x in land.items() if m != 0)   # mm per ms
    return WindowScore(float(np.linalg.norm(on - target)), worst, slope, on)


# --------------------------------------------------------------------------------------------- the fit
SAMPLES = 11              # instants over the window the fit weighs the landing at, besides the nominal release
ON_TIME_WEIGHT = 4.0      # the nominal release's landing counts this many times: where the limits do not allow
                          # the whole window, the throw still lands on time and the window's ends give way
SPEED_SHARE = 0.98        # of the throw's joint speed limit
ACCEL_SHARE = 0.95        # of the joint acceleration limit
JERK_SHARE = 0.9          # of the joint jerk limit
PENALTY_SPEED = 0.3       # m of landing error per rad/s over the limit: the fit treats an excess like a miss
PENALTY_ACCEL = 0.03      # m per rad/s² over
PENALTY_JERK = 3e-4       # m per rad/s³ over
PENALTY_CLEARANCE = 1.0   # m per m the swing's estimate comes nearer the floor than allowed
SWING_MARGIN_M = 0.05     # what the swing's estimate keeps above the clearance (it is an estimate)

Clearance = Callable[[np.ndarray], np.ndarray]    # joint positions (n, dof) -> height above what is allowed (n,)


def swing_path(state: WindowState, t_start: float, motion: MotionLimits) -> np.ndarray:
    """Joint positions (4, dof) along an estimate of the swing into the window's start: every joint gathering
    speed evenly from rest over the time the slowest needs (its speed over the acceleration limit, plus building
    its acceleration up at the jerk limit), as Ruckig's time-synchronised swing does to first order. A window
    whose hand rises through it was lower before it: this is where the arm comes nearest the floor."""
    q, qd, qdd = state.state(t_start)
    ramp = float(np.max(np.abs(qd) / motion.acceleration + np.abs(qdd) / motion.jerk))
    ts = ramp * np.array([0.25, 0.5, 0.75, 1.0])[:, None]
    return q - qd * ts + qd * ts * ts / (2.0 * max(ramp, 1e-9))


def _penalties(x: np.ndarray, taus: np.ndarray, motion: MotionLimits, clearance: Clearance | None) -> np.ndarray:
    """The limits as residuals: 0 inside them, in metres of landing error per unit over (PENALTY_*); with
    `clearance`, how far the swing's estimate (swing_path) comes below what the workspace allows."""
    s = WindowState.of(x)
    vmax, amax = motion.velocity * SPEED_SHARE, motion.acceleration * ACCEL_SHARE
    t0, t1 = taus[0], taus[-2]
    (_, qd0, a0), (_, qd1, a1) = s.state(t0), s.state(t1)
    # the speed peaks inside the window or at an end, or just beyond one: Ruckig's swing builds the acceleration
    # up at the jerk limit before the start, its brake takes it down after the end (trajectory.arrival_problem)
    beyond = np.concatenate([qd0 - a0 * np.abs(a0) / (2.0 * motion.jerk), qd1 + a1 * np.abs(a1) / (2.0 * motion.jerk)])
    low = (np.zeros(0) if clearance is None else
           np.maximum(0.0, SWING_MARGIN_M - clearance(swing_path(s, t0, motion))) * PENALTY_CLEARANCE)
    return np.concatenate([np.maximum(0.0, np.abs(beyond) - np.tile(vmax, 2)) * PENALTY_SPEED,
                           np.maximum(0.0, s.peak_speeds(t0, t1) - vmax) * PENALTY_SPEED,
                           np.maximum(0.0, np.abs(np.concatenate([a0, a1])) - np.tile(amax, 2)) * PENALTY_ACCEL,
                           np.maximum(0.0, np.abs(s.jerk) - motion.jerk * JERK_SHARE) * PENALTY_JERK, low])


EPS = 1e-6       # finite-difference step (m, m/s, rad)


def _landings(arm: SerialArm, x: np.ndarray, target: np.ndarray, plane: Plane, projectile: Projectile,
              taus: np.ndarray, with_jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The landing errors at `taus` (the last weighted ON_TIME_WEIGHT), and with_jacobian their derivatives in x.

    By the chain rule rather than by differencing the whole: per instant the landing's derivatives in the
    release position and velocity (six flights), those in the joint state (the Jacobian; the velocity's
    derivative in q by differences of the TCP velocity, no flight), and the joint state's in x (polynomial in τ).
    A quarter of the flights of differencing all 24 numbers."""
    s = WindowState.of(x)
    n = len(s.q)
    res = np.empty(3 * len(taus))
    jac = np.zeros((3 * len(taus), len(x))) if with_jacobian else None
    for k, t in enumerate(taus.tolist()):
        w = ON_TIME_WEIGHT if k == len(taus) - 1 else 1.0
        q, qd = s.at(t)
        p, v = arm.fk(q)[:3, 3], arm.tcp_velocity(q, qd)
        f = fly(p, v, projectile, plane)
        if f is None:
            res[3 * k:3 * k + 3] = MISSED * w
            continue
        res[3 * k:3 * k + 3] = (f.landing - target) * w
        if not with_jacobian:
            continue
        sens = np.zeros((3, 6))                   # d landing / d (p, v)
        for i in range(6):
            dp, dv = p.copy(), v.copy()
            (dp if i < 3 else dv)[i % 3] += EPS
            g = fly(dp, dv, projectile, plane)
            if g is not None:
                sens[:, i] = (g.landing - f.landing) / EPS
        jv = np.array(arm.jacobian_rows(q)[:3])
        dv_dq = np.column_stack([(arm.tcp_velocity(q + EPS * e, qd) - v) / EPS for e in np.eye(n)])
        eye = np.eye(n)
        dq_dx = np.hstack([eye, t * eye, t * t / 2 * eye, t ** 3 / 6 * eye])
        dqd_dx = np.hstack([0 * eye, eye, t * eye, t * t / 2 * eye])
        jac[3 * k:3 * k + 3] = w * (sens[:, :3] @ (jv @ dq_dx) + sens[:, 3:] @ (dv_dq @ dq_dx + jv @ dqd_dx))
    return res, jac


def _residuals(arm: SerialArm, x: np.ndarray, target: np.ndarray, plane: Plane, projectile: Projectile,
               taus: np.ndarray, motion: MotionLimits, clearance: Clearance | None, with_jacobian: bool = False):
    """The fit's residuals (landing errors, then penalties), and with_jacobian their Jacobian in x."""
    land, jl = _landings(arm, x, target, plane, projectile, taus, with_jacobian)
    pen = _penalties(x, taus, motion, clearance)
    r = np.concatenate([land, pen])
    if not with_jacobian:
        return r
    jp = np.empty((len(pen), len(x)))
    for i in range(len(x)):                      # no flights: differences are cheap
        dx = np.zeros(len(x))
        dx[i] = EPS
        jp[:, i] = (_penalties(x + dx, taus, motion, clearance) - pen) / EPS
    return r, np.vstack([jl, jp])


def fit(arm: SerialArm, start: WindowState, target: np.ndarray, plane: Plane, projectile: Projectile,
        motion: MotionLimits, window: ReleaseWindow, iterations: int = 30, tol_m: float = 2e-4,
        clearance: Clearance | None = None) -> WindowState:
    """The window near `start` whose releases land on `target` (Levenberg–Marquardt on the landing errors at
    SAMPLES instants over the window, with the limits as penalties, and with `clearance` the swing's estimated
    height). Stops after `iterations`, when no step lowers the cost, or when every sampled landing is within
    `tol_m` and no penalty is in force."""
    taus = np.append(np.linspace(window.start, window.end, SAMPLES), 0.0)     # the nominal release last
    x = start.vector()
    r = _residuals(arm, x, target, plane, projectile, taus, motion, clearance)
    cost, damping = float(r @ r), 1e-3
    for _ in range(iterations):
        if np.max(np.abs(r[:3 * SAMPLES])) < tol_m / math.sqrt(3) and not np.any(r[3 * SAMPLES + 3:]):
            break
        r, jac = _residuals(arm, x, target, plane, projectile, taus, motion, clearance, with_jacobian=True)
        a, g = jac.T @ jac, jac.T @ r
        while True:
            try:
                step = -np.linalg.solve(a + damping * np.diag(np.diag(a) + 1e-12), g)
            except np.linalg.LinAlgError:           # a degenerate start (no landing anywhere): keep what there is
                return WindowState.of(x)
            r_new = _residuals(arm, x + step, target, plane, projectile, taus, motion, clearance)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                x, r, cost, damping = x + step, r_new, c_new, damping * 0.3
                break
            damping *= 10.0
            if damping > 1e8:
                return WindowState.of(x)
    return WindowState.of(x)


# --------------------------------------------------------------------------------------------- Method I
def _hitting_qd(arm: SerialArm, q: np.ndarray, target: np.ndarray, plane: Plane, projectile: Projectile,
                elevation_rad: float, weights: np.ndarray) -> np.ndarray | None:
    """The joint speeds (limit-weighted least norm) that give the TCP at q the release velocity that lands on
    `target` at `elevation_rad`, or None."""
    rv = solve_velocity(arm.fk(q)[:3, 3], target, plane, projectile, elevation_rad)
    if rv is None:
        return None
    jv = arm.jacobian(q)[:3] * weights
    return weights * (jv.T @ np.linalg.solve(jv @ jv.T, rv.velocity))


def method_one(arm: SerialArm, q: np.ndarray, target: np.ndarray, plane: Plane, projectile: Projectile,
               elevation_rad: float, window: ReleaseWindow, weights: np.ndarray,
               iterations: int = 40) -> WindowState | None:
    """The seed deck's Method I: from q, the q̇ that hits; q_rt = q + q̇·rt and its own q̇_rt; q ← q_mean −
    q̇_mean·rt/2; scored by the landings at both ends of the window with q̇_mean, kept while the score falls
    (stopping at the first iteration that does not lower it, or after `iterations`). rt is the window's
    length; the window starts at q, so the nominal release is `early_s` into it. None when no q̇ hits."""
    rt = window.end - window.start
    best, best_score = None, math.inf
    q = np.asarray(q, float)
    for _ in range(iterations):
        qd = _hitting_qd(arm, q, target, plane, projectile, elevation_rad, weights)
        if qd is None:
            break
        q_rt = q + qd * rt
        qd_rt = _hitting_qd(arm, q_rt, target, plane, projectile, elevation_rad, weights)
        if qd_rt is None:
            break
        q_mean, qd_mean = 0.5 * (q + q_rt), 0.5 * (qd + qd_rt)
        q = q_mean - qd_mean * rt / 2
        ends = [landing_of(arm, q, qd_mean, projectile, plane),
                landing_of(arm, q + qd_mean * rt, qd_mean, projectile, plane)]
        s = sum(MISSED if e is None else float(np.linalg.norm(e - target)) for e in ends)
        if s >= best_score:
            break
        best, best_score = WindowState.accelerating(q + qd_mean * -window.start, qd_mean, np.zeros_like(q)), s
    return best
