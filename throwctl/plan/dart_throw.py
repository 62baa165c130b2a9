"""DartBot's base throw and the four numbers its policy chooses (the paper's Table I).

The throw is a fixed joint-space path, the same for every dart: seven waypoints passed at the paper's 3.14 rad/s
(throwctl.plan.waypoints), the base joint turned by ψ, the gripper told to open `t` after the grip was loosened.
The path waits `settle_s` at its first waypoint with the grip loosened (the dart starts to pivot), then runs; its
waypoints are the rig's ([dart_throw]). The built-in cell's are an overhand swing from a wound-up pose, the hand
up, over the shoulder and forward, braking before the release window, so that a dart pivoting in the loosened
fingers has swung round to lead with its head and spins little when let go. On it the landing's height over t
peaks ~8 ms before the window's centre and falls gently past it: at the centre ±2 ms (the gripper's jitter) moves
a dart ~3 mm, 10 ms later lowers it ~2 cm, the window's late end ~10 cm, and its early end is off the board. At one
t the darts land within ~2 cm of each other in height, the heavier higher: t picks the height for the dart held
and decides whether a heavier dart has swung round yet (the heaviest wants ~6 ms past the centre). ψ aims sideways
(±2° ≈ ±6 cm at 1.7 m); h_o and α_o move the dart in the fingers (the regrasp), which changes how it pivots.

Pure: the plan is checked against the arm's envelope by the caller's planner (`check`), and refused in one line.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from throwctl.plan.envelope import EnvelopeReport
from throwctl.plan.flight import Projectile, fly
from throwctl.plan.throw import PlanRefused, Target
from throwctl.plan.trajectory import JointTrajectory, MotionLimits, TrajectoryError
from throwctl.plan.waypoints import through

# Table I: each action component's range, the policy's [-1, 1] mapped linearly onto it
PSI_RANGE_RAD = (math.radians(-2.0), math.radians(2.0))
HEIGHT_RANGE_M = (-0.001, 0.001)
ANGLE_RANGE_RAD = (0.0, math.radians(3.0))
RELEASE_RANGE_S = (0.76, 0.84)
RANGES = (PSI_RANGE_RAD, HEIGHT_RANGE_M, ANGLE_RANGE_RAD, RELEASE_RANGE_S)
TABLE_I_FIELDS = ("psi_deg", "height_mm", "angle_deg", "release_s")     # how people write an action
TABLE_I_UNITS = (180.0 / math.pi, 1e3, 180.0 / math.pi, 1.0)              # each from SI
NO_FLIGHT_S = 1.0              # the flight time a plan assumes when the hand's path misses the target's plane (the
#                                executor still waits for the landing itself)
ENVELOPE_STEP_S = 0.005        # the path is sampled this finely for the envelope check (≤ 0.3 mm between samples)


@dataclass(frozen=True)
class DartAction:
    """One throw's choice: ψ the base joint's offset (rad), the regrasp's height h_o (m) along the sensor's y and
    angle α_o (rad) about its x, and the release time t (s from the path's start)."""

    psi_rad: float
    height_m: float
    angle_rad: float
    release_s: float

    @classmethod
    def from_unit(cls, a) -> "DartAction":
        """The action from the policy's Box(-1, 1)^4 (values outside are clipped onto Table I's ranges)."""
        a = np.clip(np.asarray(a, float).reshape(4), -1.0, 1.0)
        return cls(*(lo + (x + 1.0) * (hi - lo) / 2 for x, (lo, hi) in zip(a.tolist(), RANGES)))

    def unit(self) -> np.ndarray:
        """The policy's view of this action, in [-1, 1]^4."""
        return np.array([2 * (x - lo) / (hi - lo) - 1.0 for x, (lo, hi) in zip(self._values(), RANGES)])

    def to_dict(self) -> dict:
        return dict(zip(TABLE_I_FIELDS, (x * k for x, k in zip(self._values(), TABLE_I_UNITS))))

    def _values(self) -> tuple[float, float, float, float]:
        return self.psi_rad, self.height_m, self.angle_rad, self.release_s

    @classmethod
    def parse(cls, text: str) -> "DartAction":
        """An action written as Table I's four values in its units, `ψ°,h_o mm,α_o°,t s` (`0,0,1.5,0.80` is the
        base throw); ValueError naming a value that is missing, not a number or outside its range."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 4:
            raise ValueError(f"{text!r}: four comma-separated values, {','.join(TABLE_I_FIELDS)}")
        values = []
        for name, part, unit, (lo, hi) in zip(TABLE_I_FIELDS, parts, TABLE_I_UNITS, RANGES):
            try:
                x = float(part)
            except ValueError:
                raise ValueError(f"{name} {part!r}: not a number") from None
            if not lo * unit - 1e-9 <= x <= hi * unit + 1e-9:
                raise ValueError(f"{name} {x:g}: outside Table I's {lo * unit:g} to {hi * unit:g}")
            values.append(min(max(x / unit, lo), hi))     # a range's end as written, exactly
        return cls(*values)


CENTRE = DartAction.from_unit(np.zeros(4))      # the middle of every range: the base throw as it is


@dataclass(frozen=True)
class BaseThrow:
    waypoints: np.ndarray          # (7, dof) joint positions at ψ = 0
    joint_speed: float             # rad/s the path is paced at
    motion: MotionLimits           # what throws may use (the path's pace must be within its velocity)
    settle_s: float                # at the first waypoint, the grip loosened, before the path starts (t from 0)


@dataclass(frozen=True)
class DartPlan:
    """A base throw with its action applied: what the executor streams (the `Motion` shape)."""

    target: Target
    action: DartAction
    trajectory: JointTrajectory
    t_release_command: float
    tracking_lag_s: float
    release_delay_s: float
    release_q: np.ndarray
    release_qd: np.ndarray
    release_position: np.ndarray
    release_velocity: np.ndarray
    predicted_landing: np.ndarray | None   # the hand's point flown from its release state (a dart pivots: a
    #                                        guide); None: that flight never reaches the target's plane
    flight_time_s: float
    envelope: EnvelopeReport

    @property
    def duration(self) -> float:
        return self.trajectory.duration

    @property
    def t_release_measured(self) -> float:
        return self.t_release_command + self.release_delay_s

    def sample(self, t: float) -> tuple:
        return self.trajectory.sample(t)

    def to_dict(self) -> dict:
        v = self.release_velocity
        speed = float(np.linalg.norm(v))
        return {
            "kind": "dart_throw", "action": self.action.to_dict(),
            "target": {"position": self.target.position.tolist(), "normal": self.target.normal.tolist(),
                       "radius": self.target.radius},
            "release": {"q": self.release_q.tolist(), "qd": self.release_qd.tolist(),
                        "position": self.release_position.tolist(), "velocity": v.tolist(), "speed": speed,
                        "elevation_deg": math.degrees(math.atan2(v[2], math.hypot(v[0], v[1]))),
                        "accel_match": None},
            "predicted_landing": None if self.predicted_landing is None else self.predicted_landing.tolist(),
            "flight_time_s": self.flight_time_s,
            "segments": [{"name": n, "start_s": s, "end_s": self.trajectory.end_of(n)}
                         for n, s in zip(self.trajectory.names, self.trajectory.starts)],
            "hold_s": self.trajectory.hold_s, "duration_s": self.duration, "t_release_command": self.t_release_command,
            "t_release_measured": self.t_release_measured, "tracking_lag_s": self.tracking_lag_s,
            "release_delay_s": self.release_delay_s, "envelope": self.envelope.to_dict(),
        }


def waypoints_at(base: BaseThrow, psi_rad: float) -> np.ndarray:
    w = np.array(base.waypoints, float)
    w[:, 0] += psi_rad
    return w


def plan_dart_throw(base: BaseThrow, action: DartAction, target: Target, *, check, tcp_state,
                    projectile: Projectile, tracking_lag_s: float, release_delay_s: float) -> DartPlan:
    """The base throw turned by ψ, its release at t, checked whole (`check(ts, q, qd, qdd)` → EnvelopeReport)
    before anything moves; `tcp_state(q, qd)` → (position, velocity) of the grasp point."""
    allowed = float(np.min(base.motion.velocity))
    if base.joint_speed > allowed + 1e-9:
        raise PlanRefused(f"the base throw's {base.joint_speed:.2f} rad/s is above the {allowed:.2f} rad/s throws "
                          "may use here ([arm] speed_fraction of the joints' limit)")
    limits = MotionLimits(np.full(len(base.waypoints[0]), base.joint_speed), base.motion.acceleration,
                          base.motion.jerk)
    try:
        traj = through(waypoints_at(base, action.psi_rad), base.joint_speed, limits,
                       names=[f"leg {i}" for i in range(1, len(base.waypoints))], hold_s=base.settle_s)
    except TrajectoryError as e:
        raise PlanRefused(f"the base throw: {e}") from None
    if not 0.0 < action.release_s < traj.duration:
        raise PlanRefused(f"release at {action.release_s:.3f} s: the base throw lasts {traj.duration:.3f} s")
    ts = np.append(np.arange(0.0, traj.duration, ENVELOPE_STEP_S), traj.duration)
    q, qd = traj.sample_many(ts)
    qdd = np.gradient(qd, ts, axis=0)
    report = check(ts, q, qd, qdd)
    if not report.ok:
        raise PlanRefused(f"the base throw leaves the envelope: {report.reason}")
    t_free = action.release_s + release_delay_s        # the object leaves the measured hand then
    q_r, qd_r, _ = traj.sample(t_free - tracking_lag_s)
    q_r, qd_r = np.array(q_r), np.array(qd_r)
    p, v = tcp_state(q_r, qd_r)
    flight = fly(np.asarray(p, float), np.asarray(v, float), projectile, target.plane)
    return DartPlan(target=target, action=action, trajectory=traj, t_release_command=action.release_s,
                    tracking_lag_s=tracking_lag_s, release_delay_s=release_delay_s, release_q=q_r,
                    release_qd=qd_r, release_position=np.asarray(p, float), release_velocity=np.asarray(v, float),
                    predicted_landing=None if flight is None else flight.landing,
                    flight_time_s=NO_FLIGHT_S if flight is None else flight.time_s, envelope=report)
