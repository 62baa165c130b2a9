"""The seed deck's delta throw (000_a98e49b9a344d2db.txt, section 3) as the delta's planner: a straight line of
constant Cartesian acceleration up to the release, a release phase that rides the object's own arc, a brake to
rest, every setpoint mapped to the joints and checked before anything moves.

Why this shape. A delta moves its TCP in straight lines as easily as anything: the deck accelerates along one
at a launch angle (pitch) searched from 45° upward, with the acceleration's duration found by bisection so the
release state hits. It then holds the horizontal velocity and lets the vertical one fall by g, which is the
path the object itself takes once free (drag aside): whenever the gripper lets go within that phase, the object
starts on the same parabola, so the release instant matters little. What is left to the planner is what the
deck leaves open (facts/delta-egm.md); every such choice is a field of `DeltaThrowSettings`, documented there.

The trajectory, on the control period's grid (4 ms on EGM), all of it from rest to rest:

  approach   a rest-to-rest straight line (quintic time scaling) from where the arm is to the wind-up point
             W at the bottom of the working volume, as far towards the target as the throw's path allows
             (fit_start; none when the arm is already there);
  accelerate N intervals of constant acceleration a along u (azimuth towards the target, pitch θ up); the
             first has the reduced acceleration a·τ/h (τ = T − (N−1)h), so that the end state is exactly
             (W + s(T)·u, a·T·u) for any duration T, not only multiples of h — the deck's interpolated first step;
  release    constant horizontal velocity, vertical velocity falling by g: long enough for the gripper to open
             on it (the calibrated delay plus a jitter margin before the planned release) and for the deck's
             robustness window (the object leaving `window_early_s` early … `window_late_s` late) on it;
  brake      constant deceleration against the velocity, the last interval reduced so it ends exactly at rest.

The release is planned in *commanded* trajectory time (t_release); the measured arm passes it
`tracking_lag_s` later and the gripper is told to open `release_delay_s` before that (ThrowPlan's properties),
as on the UR5e; the release phase's start is chosen so that the open command falls on a control cycle.

Pure: numpy and the delta's kinematics (drivers/delta/kinematics.py); no I/O, no MuJoCo.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from drivers.delta import kinematics as dk
from drivers.delta.kinematics import DeltaGeometry
from throwctl.plan.envelope import EnvelopeReport, Workspace
from throwctl.plan.flight import G, Plane, Projectile, fly
from throwctl.plan.sampled import SampledTrajectory
from throwctl.plan.throw import (FARTHEST_TARGET_M, PHYSICS_AIM, ROBUST_BY_RELEASE, PlanRefused, ReleaseState,
                                 Target, ThrowPlan, target_problem)

# How long `fly` may look for the touch-down while the duration is bisected: a throw from a delta at ≤ 10 m/s
# comes down within ~2 s; a flight that needs longer falls short (its duration is too short).
FLIGHT_LIMIT_S = 3.0
TIMING_PROBE_S = 0.001     # the release-time error the sensitivity is measured with (±, along the release phase)
AT_GOAL_M = 1e-5           # closer than this (TCP) and the same yaw: no move needed
BISECTION_STEPS = 60       # more than enough: the bracket halves each step, from ~0.2 s to below 1e-12 s


@dataclass(frozen=True)
class DeltaThrowSettings:
    """What the deck leaves open, decided here (facts/delta-egm.md lists what it leaves open).

    acceleration_m_s2    the constant Cartesian acceleration of the acceleration phase: the deck's one figure
                         (its plot: 50 m/s²), half the class's 100 m/s². The working height, not the
                         acceleration, limits the throw; 100 m/s² saves ~3 cm of rise, ~0.15 m of range.
    brake_accel_m_s2     the brake's deceleration: the class's TCP figure less a fifth (80 of 100 m/s²), since
                         every centimetre the arm still rises while braking comes off the 250 mm working height.
    pitch_*_deg          launch angles tried, from 45° up to 89° in steps of 1°: the first one that hits and
                         passes every check is thrown (the deck: "increasing from 45° until a feasible target hit
                         is achieved"); 1° keeps the pitch near the lowest feasible one, which rises least.
    hit_tolerance_m      the search on the acceleration's duration (the deck's bisection, with false-position
                         steps) stops when the centre passes the target's touch-down point within a quarter of
                         this (0.1 mm) at the target's horizontal distance; the landing on the real plane is
                         then checked to within 1 mm (it is within a few µm).
    window_early_s,      the robustness window the release phase must cover around the planned release: the
    window_late_s        object may leave up to 30 ms early or 70 ms late and still start on the planned arc (the
                         deck's demo: the gripper opening 30 ms before or 70 ms after the nominal instant; the sim
                         test's true delay 30 ms shorter or 70 ms longer than calibrated). Issue 17's other
                         reading, the *calibration* off by −30/+70 ms (the object leaving 30 ms late or 70 ms
                         early), is window_early_s=0.070, window_late_s=0.030 (about the same range), both at once
                         ±70 ms. The window costs range (the arm rides the arc, rising, all the while): floor bins
                         to 1.66 m from the base's foot with −30/+70, 1.50 m with ±70, 2.26 m with none.
    jitter_margin_s      added at both ends of the release phase: 5 ms, 2.5 times the simulated vacuum cup's
                         ±2 ms jitter (issue 17: 35 ms ± 2 ms).
    start_margin_m       the wind-up point W's distance inside the working volume's bottom and rim.
    start_radius_share   how far from the base axis W may lie, as a share of the working radius at its depth
                         (the bottom): W is tried at the front rim, on the target's side, and moved back only as
                         far as the path needs to stay inside (fit_start): range grows with every cm forward.
    speed_fraction       the share of the model's joint speed limit (arm_speed_rad_s) a plan may use (the rig's
                         `[arm] speed_fraction`).
    joint_accel_rad_s2   the upper arms' acceleration limit (ABB gives none, only the TCP's 100 m/s²): 500 rad/s²,
                         what the model's nominal 100 N·m (drivers/delta/model.py) gives the mechanism's effective
                         inertia at mid-volume, 0.18 kg·m² a motor with the payload (drivers/sim/models/delta.py),
                         ~550 rad/s², less a margin for gravity and the velocity terms. (The TCP's 100 m/s² at rest
                         needs up to 960 rad/s² in the worst direction at the bottom rim, ~500 at the top: that
                         figure is not to be had everywhere with these torques.) The default throws use ≤ ~340.
    max_cond             cond(J) limit of every setpoint; None: the geometry's (10).
    move_speed_m_s,      peak TCP speed and acceleration of the approach and of `move` (quintic rest-to-rest
    move_accel_m_s2      lines): an unhurried reposition, a fifth of the class's figures.
    period_s             the control period the trajectory is sampled at (EGM: 4 ms).
    prefer               "robust": the deck's release phase (the object's own arc, 0.01–0.08 mm/ms); "sensitive":
                         a release phase at constant velocity instead, so a release-delay error shows in the
                         landing (a later release lands farther, ~1.2–1.9 mm/ms), for calibration throws. It
                         rises faster: floor bins to ~1.3 m only.
    """

    acceleration_m_s2: float = 50.0
    brake_accel_m_s2: float = 80.0
    pitch_min_deg: float = 45.0
    pitch_max_deg: float = 89.0
    pitch_step_deg: float = 1.0
    hit_tolerance_m: float = 1e-4
    window_early_s: float = 0.030
    window_late_s: float = 0.070
    jitter_margin_s: float = 0.005
    start_margin_m: float = 0.002
    start_radius_share: float = 0.9
    speed_fraction: float = 0.9
    joint_accel_rad_s2: float = 500.0
    max_cond: float | None = None
    move_speed_m_s: float = 2.0
    move_accel_m_s2: float = 20.0
    period_s: float = 0.004
    prefer: str = "robust"

    @property
    def pitches_rad(self) -> list[float]:
        n = int((self.pitch_max_deg - self.pitch_min_deg) / self.pitch_step_deg + 1e-9)
        return [math.radians(self.pitch_min_deg + i * self.pitch_step_deg) for i in range(n + 1)]


@dataclass(frozen=True)
class DeltaThrow:
    """The Cartesian throw a plan streams (world frame; times on the plan's trajectory), for records and tests."""

    pitch_rad: float
    acceleration_m_s2: float
    acceleration_time_s: float             # T, the bisected duration
    start: np.ndarray                      # W, the wind-up point (TCP, world)
    acceleration_end: np.ndarray           # the TCP's position …
    acceleration_end_velocity: np.ndarray  # … and velocity at the end of the acceleration phase
    release_phase_acceleration: np.ndarray  # (0, 0, −g), or 0 for prefer="sensitive"
    t_acceleration: float                  # acceleration phase start
    t_release_phase: float                 # … its end = the release phase's start
    t_brake: float                         # the release phase's end = the brake's start
    t_rest: float                          # the brake's end
    ts: np.ndarray = field(repr=False)     # the knots' times
    positions: np.ndarray = field(repr=False)      # (n, 3) TCP, world
    velocities: np.ndarray = field(repr=False)     # (n, 3)
    accelerations: np.ndarray = field(repr=False)  # (n, 3) from each knot on (the right limit)

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position, velocity) at trajectory time t in the release phase: the commanded arc, exactly."""
        if not self.t_release_phase - 1e-12 <= t <= self.t_brake + 1e-12:
            raise ValueError(f"t={t:.4f} s is outside the release phase [{self.t_release_phase:.4f}, "
                             f"{self.t_brake:.4f}] s")
        dt = t - self.t_release_phase
        a = self.release_phase_acceleration
        return (self.acceleration_end + self.acceleration_end_velocity * dt + 0.5 * a * dt * dt,
                self.acceleration_end_velocity + a * dt)

    def to_dict(self) -> dict:
        return {"pitch_deg": math.degrees(self.pitch_rad), "acceleration_m_s2": self.acceleration_m_s2,
                "acceleration_time_s": self.acceleration_time_s, "start": self.start.tolist(),
                "acceleration_end": self.acceleration_end.tolist(),
                "acceleration_end_velocity": self.acceleration_end_velocity.tolist(),
                "release_phase_acceleration": self.release_phase_acceleration.tolist(),
                "t_acceleration": self.t_acceleration, "t_release_phase": self.t_release_phase,
                "t_brake": self.t_brake, "t_rest": self.t_rest}


@dataclass(frozen=True)
class DeltaThrowPlan(ThrowPlan):
    """A ThrowPlan (what the session records and replays) with the Cartesian throw it was made from."""

    throw: DeltaThrow = field(repr=False)

    def to_dict(self) -> dict:
        return {**super().to_dict(), "delta": self.throw.to_dict()}


# ------------------------------------------------------------------------------------------ joint space
@lru_cache(maxsize=16)
def _arm_units(g: DeltaGeometry) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of the arms' azimuths (asked several times a plan; a geometry is frozen, so cached)."""
    phi = np.radians(g.arm_angles_deg)
    return np.cos(phi), np.sin(phi)


@dataclass(frozen=True)
class _Closure:
    """Each arm's closure vector a_i = S_i − P and its derivative terms at (N,) poses, one (N, 3 arms) array per
    coordinate: what the joint rates, accelerations and cond(J) are all made of (computed once per check)."""

    ax: np.ndarray
    ay: np.ndarray
    az: np.ndarray
    st: np.ndarray             # sin θ_i, cos θ_i
    ct: np.ndarray
    radial: np.ndarray         # a_i · ê_i
    inv_b: np.ndarray          # 1 / (a_i · S_i'), inf at an arm's boundary


def _closure(g: DeltaGeometry, q, x) -> _Closure:
    q, x = np.atleast_2d(q), np.atleast_2d(x)
    c, s = _arm_units(g)
    L = g.upper_arm
    th = q[:, :3]
    ct, st = np.cos(th), np.sin(th)
    rad = g.base_radius - g.platform_radius + L * ct
    ax = rad * c - x[:, 0:1]
    ay = rad * s - x[:, 1:2]
    az = -L * st - (x[:, 2:3] + g.tcp_offset)
    radial = ax * c + ay * s
    with np.errstate(divide="ignore"):
        inv_b = 1.0 / (-L * (st * radial + ct * az))
    return _Closure(ax, ay, az, st, ct, radial, inv_b)


def joint_motion(g: DeltaGeometry, q, x, v, *accelerations, closure: _Closure | None = None
                 ) -> tuple[np.ndarray, ...]:
    """Upper-arm rates (N, dof) for TCP velocities v, and their accelerations for each TCP acceleration given
    ((N, ≥3) each), at joint angles q and TCP positions x (base frame).

    Why not J⁻¹·(a − J̇·q̇): differentiating each arm's closure |S_i − P|² = l² once and twice gives both per arm,
    with no matrix and no J̇: (a_i·S_i')·θ̇_i = a_i·Ṗ and (a_i·S_i')·θ̈_i = a_i·P̈ − |S_i'·θ̇_i − Ṗ|² −
    (a_i·S_i'')·θ̇_i², a_i = S_i − P (kinematics.py's A·Ṗ = B·θ̇; inf where an arm is at its boundary). Each
    coordinate is an (N, 3 arms) array of its own: stacking them costs more than the arithmetic. The rotation
    axis passes its rate and acceleration through (the 4th column of v and a, 0 when they have none)."""
    k = closure or _closure(g, q, x)
    v = np.atleast_2d(v)
    c, s = _arm_units(g)
    L = g.upper_arm
    ax, ay, az, st, ct = k.ax, k.ay, k.az, k.st, k.ct
    with np.errstate(invalid="ignore"):
        w = (ax * v[:, 0:1] + ay * v[:, 1:2] + az * v[:, 2:3]) * k.inv_b
        dx, dy, dz = -L * st * c * w - v[:, 0:1], -L * st * s * w - v[:, 1:2], -L * ct * w - v[:, 2:3]
        curv = -L * (ct * k.radial - st * az)                    # a_i · S_i''
        common = dx * dx + dy * dy + dz * dz + curv * w * w
        out = [w]
        for a in accelerations:
            a = np.atleast_2d(a)
            out.append((ax * a[:, 0:1] + ay * a[:, 1:2] + az * a[:, 2:3] - common) * k.inv_b)
    if g.rotation_axis:
        cols = [v] + [np.atleast_2d(a) for a in accelerations]
        out = [np.hstack([o, m[:, 3:4] if m.shape[1] > 3 else np.zeros((len(o), 1))]) for o, m in zip(out, cols)]
    return tuple(out)


def closure_condition(k: _Closure) -> np.ndarray:
    """cond(J) of the translational Jacobian at each pose (N,), from the closure terms: J = A⁻¹B has the
    condition number of M = B⁻¹A, whose rows are a_i / b_i. The same closed form as kinematics.condition (the
    eigenvalues of MᵀM by the trigonometric solution of its cubic), on per-coordinate arrays, since this is the
    single largest cost of checking a plan's setpoints that way; inf where an arm is at its boundary.
    tests/unit/test_delta_throw.py holds it to kinematics.condition."""
    with np.errstate(invalid="ignore"):
        mx, my, mz = k.ax * k.inv_b, k.ay * k.inv_b, k.az * k.inv_b
        sxx, syy, szz = (mx * mx).sum(1), (my * my).sum(1), (mz * mz).sum(1)
        sxy, sxz, syz = (mx * my).sum(1), (mx * mz).sum(1), (my * mz).sum(1)
        q = (sxx + syy + szz) / 3.0
        d0, d1, d2 = sxx - q, syy - q, szz - q
        off = sxy * sxy + sxz * sxz + syz * syz
        p = np.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * off) / 6.0)
        det = d0 * (d1 * d2 - syz * syz) - sxy * (sxy * d2 - syz * sxz) + sxz * (sxy * syz - d1 * sxz)
        with np.errstate(divide="ignore"):
            r = np.clip(np.where(p > 0.0, det / (2.0 * p ** 3), 0.0), -1.0, 1.0)
        phi = np.arccos(r) / 3.0
        hi = q + 2.0 * p * np.cos(phi)
        lo = q + 2.0 * p * np.cos(phi + 2.0 * math.pi / 3.0)
        with np.errstate(divide="ignore"):
            cond = np.sqrt(hi / lo)
    finite = np.isfinite(k.inv_b).all(axis=1)
    return np.where(finite & (lo > 0.0), cond, np.inf)


def joint_accelerations(g: DeltaGeometry, q, qd, x, v, a) -> np.ndarray:
    """Upper-arm accelerations (N, dof) for TCP acceleration a at joint angles q, TCP position x and velocity v
    (joint_motion; `qd` is implied by v and accepted for the reader's sake)."""
    return joint_motion(g, q, x, v, a)[1]


# ------------------------------------------------------------------------------------------ Cartesian pieces
def quintic_line(x0: np.ndarray, x1: np.ndarray, speed: float, accel: float, h: float):
    """A rest-to-rest straight line x0 → x1 ((dof,) task coordinates) on the grid h: knots' positions,
    velocities and accelerations, (n+1, dof) each. Quintic time scaling (zero speed and acceleration at both
    ends, so the servo sees no step); its duration the shortest multiple of h within the peak speed
    (15/8·D/T) and acceleration (10/√3·D/T²)."""
    d = x1 - x0
    dist = float(np.linalg.norm(d[:3]))
    yaw = float(np.abs(d[3:]).max()) if len(d) > 3 else 0.0
    # the yaw (rotation axis) moves at most 2 rad/s, 20 rad/s²: it has no TCP figure of its own
    t = max(15.0 / 8.0 * dist / speed, math.sqrt(10.0 / math.sqrt(3.0) * dist / accel),
            15.0 / 8.0 * yaw / 2.0, math.sqrt(10.0 / math.sqrt(3.0) * yaw / 20.0), h)
    n = int(math.ceil(t / h - 1e-9))
    T = n * h
    s = np.arange(n + 1) / n
    pos = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    vel = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
    acc = (60 * s - 180 * s ** 2 + 120 * s ** 3) / (T * T)
    pos[-1], vel[-1], acc[-1] = 1.0, 0.0, 0.0
    return x0 + pos[:, None] * d, vel[:, None] * d, acc[:, None] * d


def first_step_profile(T: float, h: float) -> tuple[int, float, float]:
    """The acceleration phase of duration T on the grid h: (N intervals, the first one's share τ/h of the full
    acceleration, the distance covered per unit acceleration). With the first interval at a·τ/h and the other
    N−1 at a, the end speed is a·T and the distance a·(T²/2 + τ·(h − τ)/2): continuous and increasing in T, so
    the bisection can run on the discrete profile itself and its end state is met exactly."""
    n = max(1, int(math.ceil(T / h - 1e-12)))
    tau = T - (n - 1) * h
    return n, tau / h, 0.5 * T * T + 0.5 * tau * (h - tau)


def release_window(timing_delay: float, timing_lag: float, settings: DeltaThrowSettings) -> tuple[float, int]:
    """(pre, N): the release phase runs `pre` before the planned release and N intervals in all. `pre` covers
    the gripper's opening (the calibrated delay) and the early side of the window, plus the jitter margin, and
    is rounded up so that the open command (release + lag − delay, measured) falls on a control cycle; the
    phase ends on the grid at least `window_late_s` + margin after the release."""
    h = settings.period_s
    pre = max(settings.window_early_s, timing_delay) + settings.jitter_margin_s
    pre += (timing_delay - timing_lag - pre) % h
    post = max(settings.window_late_s, 0.0) + settings.jitter_margin_s
    return pre, int(math.ceil((pre + post) / h - 1e-9))


# ------------------------------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class _Problem:
    """One target's throw, everything fixed but the pitch and the duration (base frame unless said)."""

    g: DeltaGeometry
    base: np.ndarray           # the base frame's origin, world
    heading: np.ndarray        # (3,) horizontal unit vector, base axis → target
    start: np.ndarray          # W (base frame, TCP, (3,))
    start_limit: float         # how far W may be from the axis either way (inside the bottom's rim)
    yaw: tuple                 # () or (yaw,) the rotation axis holds
    aim: Plane                 # the virtual plane: "touch-down" there = at the target's horizontal distance
    aim_z: float               # the height of the centre's touch-down point
    aim_along: float           # … and its horizontal distance from the base axis
    pre: float                 # release phase before the release
    n_release: int             # release phase intervals
    release_accel: np.ndarray  # (3,) during the release phase


def _check_target(target: Target, ws: Workspace, g: DeltaGeometry, base: np.ndarray) -> None:
    """Refuse a target that is not one (NaN, no direction), below the floor, absurdly far, under the robot (the
    object would fall through its own arms: a delta drops there, it does not throw), or facing away from it."""
    why = target_problem(target)
    if why:
        raise PlanRefused(why)
    p, n = target.position, target.normal
    if p[2] < ws.floor_z - 1e-6:
        raise PlanRefused(f"target z={p[2]:.2f} m is below the floor (z={ws.floor_z:.2f} m)")
    if float(np.max(np.abs(p - base))) > FARTHEST_TARGET_M:
        raise PlanRefused(f"target ({', '.join(f'{x:g}' for x in p)}) m is beyond any throw's reach "
                          f"(more than {FARTHEST_TARGET_M:g} m from the robot's base)")
    horizontal = float(np.hypot(*(p[:2] - base[:2])))
    least = max(0.5 * g.envelope_diameter, ws.base_keepout_radius) + target.radius
    if horizontal < least:
        raise PlanRefused(f"target is {horizontal:.2f} m from the robot's axis, under its working volume: the "
                          f"throw would fall through the robot (must be ≥ {least:.2f} m)")
    middle = base[2] - 0.5 * (g.depth_min + g.depth_max)
    if float((np.array([base[0], base[1], middle]) - p) @ n) <= 0.0:
        raise PlanRefused("the target faces away from the robot: a throw would have to come through it")


def _problem(g, base, target, projectile, timing_delay, timing_lag, q_now, settings) -> _Problem:
    c = target.position + projectile.radius_m * target.normal   # the centre's position at touch-down
    d = c[:2] - base[:2]
    heading = np.array([d[0], d[1], 0.0]) / float(np.hypot(*d))
    depth = g.depth_max - settings.start_margin_m
    rim = dk.working_radius(g, depth) - settings.start_margin_m
    limit = settings.start_radius_share * max(rim, 0.0)
    start = limit * heading + np.array([0.0, 0.0, -depth])        # the front rim: fit_start moves it back
    # the virtual plane through c facing back along the heading: fly "lands" there at c's horizontal distance
    aim = Plane(point=c + projectile.radius_m * heading, normal=-heading)
    pre, n_release = release_window(timing_delay, timing_lag, settings)
    release_accel = np.array([0.0, 0.0, -G]) if settings.prefer != "sensitive" else np.zeros(3)
    yaw = (float(q_now[3]),) if g.rotation_axis else ()
    return _Problem(g, base, heading, start, limit, yaw, aim, float(c[2]), float(np.hypot(*d)), pre, n_release,
                    release_accel)


def _release_of(pb: _Problem, u: np.ndarray, a: float, T: float, h: float):
    """(end of acceleration: position, velocity; release: position, velocity), base frame, for duration T."""
    _, _, dist = first_step_profile(T, h)
    p_end = pb.start + (a * dist) * u
    v_end = (a * T) * u
    p_rel = p_end + v_end * pb.pre + 0.5 * pb.release_accel * pb.pre ** 2
    v_rel = v_end + pb.release_accel * pb.pre
    return p_end, v_end, p_rel, v_rel


def _height_error(pb: _Problem, projectile: Projectile, u, a, T, h) -> float:
    """How far above the target's touch-down point the centre passes its horizontal distance (m; −inf when it
    never gets there): increasing in T (a faster release from a point farther along an upward u)."""
    _, _, p_rel, v_rel = _release_of(pb, u, a, T, h)
    hit = fly(p_rel + pb.base, v_rel, projectile, pb.aim, max_time=FLIGHT_LIMIT_S)
    return -math.inf if hit is None else float(hit.landing[2]) - pb.aim_z


def _drag_free_duration(pb: _Problem, pitch: float, a: float, h: float) -> float | None:
    """T whose release would hit without drag (None when none below the class's top speed does): the guess the
    drag solve starts from, and what fit_start places W by before any flight is flown. The release state is the
    plan's own (the discrete profile, then `pre` along the release phase), its flight the closed-form parabola:
    a secant on the height error at the target's distance, plain floats, a few microseconds."""
    cos_p, sin_p = math.cos(pitch), math.sin(pitch)
    w_along, w_z = float(pb.start @ pb.heading), float(pb.start[2]) + float(pb.base[2])
    pre, g_rel = pb.pre, -float(pb.release_accel[2])

    def err(T: float) -> float:
        dist = first_step_profile(T, h)[2] * a
        v = a * T
        along = w_along + (dist + v * pre) * cos_p
        z = w_z + (dist + v * pre) * sin_p - 0.5 * g_rel * pre * pre
        vh, vz = v * cos_p, v * sin_p - g_rel * pre
        if vh <= 0.0 or along >= pb.aim_along:
            return math.inf if along >= pb.aim_along else -math.inf
        t = (pb.aim_along - along) / vh
        return z + vz * t - 0.5 * G * t * t - pb.aim_z

    # the guess: the drag-free speed from W itself with no release phase
    rise = pb.aim_z - w_z
    dist = pb.aim_along - w_along
    den = 2.0 * cos_p * cos_p * (dist * math.tan(pitch) - rise)
    t_max = pb.g.max_tcp_speed / a
    guess = math.sqrt(G * dist * dist / den) / a if den > 0.0 and dist > 0.0 else 0.5 * t_max
    return _root_from(err, guess, 1.5, t_max, 1e-7)


def _root_from(err, T: float, grow: float, t_max: float, tol: float) -> float | None:
    """The root of the increasing err(T) in (0, t_max] to |err| ≤ tol, from a guess T: the bracket is grown by
    factors of `grow` away from it (down to 0, where err is −inf or short, or up to t_max), then closed by
    _illinois. None when even t_max falls short."""
    T = min(t_max, T)
    f = err(T)
    if abs(f) <= tol:
        return T
    if f > 0.0:                                          # too far: shrink towards 0 until short
        hi, f_hi, lo = T, f, T / grow
        while (f_lo := err(lo)) > 0.0:
            if abs(f_lo) <= tol:
                return lo
            hi, f_hi, lo = lo, f_lo, lo / grow
            if lo < 1e-6 * t_max:
                lo, f_lo = 0.0, -math.inf
                break
    else:                                                # too short: grow towards t_max until far enough
        lo, f_lo, hi = T, f, min(grow * T, t_max)
        while (f_hi := err(hi)) < 0.0:
            if hi >= t_max:
                return None
            lo, f_lo, hi = hi, f_hi, min(grow * hi, t_max)
        if abs(f_hi) <= tol:
            return hi
    return _illinois(err, lo, f_lo, hi, f_hi, tol)


def _illinois(f, lo: float, f_lo: float, hi: float, f_hi: float, tol: float, steps: int = BISECTION_STEPS) -> float:
    """The root of an increasing f inside [lo, hi] (f_lo < 0 < f_hi) to |f| ≤ tol: false position with the
    Illinois fix (the end kept twice in a row has its value halved, so neither end sticks), a bisection step
    whenever f_lo is −inf (no flight reached the target) or the chord leaves the bracket."""
    side, T = 0, 0.5 * (lo + hi)
    for _ in range(steps):
        T = hi - f_hi * (hi - lo) / (f_hi - f_lo) if math.isfinite(f_lo) else 0.5 * (lo + hi)
        if not lo < T < hi:
            T = 0.5 * (lo + hi)
        v = f(T)
        if abs(v) <= tol or hi - lo < 1e-12:
            return T
        if v < 0.0:
            lo, f_lo = T, v
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = T, v
            if side == 1:
                f_lo *= 0.5
            side = 1
    return T


def solve_duration(pb: _Problem, projectile: Projectile, pitch: float, settings: DeltaThrowSettings,
                   guess: float | None = None) -> tuple[float | None, str]:
    """The acceleration phase's duration T whose release hits at this pitch, or None and why not.

    The deck's bisection, with false-position steps (Illinois) inside the bracket: the height error is smooth
    and increasing in T (_height_error), so the bracket still shrinks every step, but to the tolerance in ~5
    flights instead of ~17 (each flight is most of the plan's time). The bracket is grown in 2 % steps from the
    drag-free T (or from `guess`, a nearby problem's T); it may not go past the time at which the TCP would reach
    the class's top speed."""
    a, h = settings.acceleration_m_s2, settings.period_s
    u = math.cos(pitch) * pb.heading + np.array([0.0, 0.0, math.sin(pitch)])
    t_max = pb.g.max_tcp_speed / a
    tol = 0.25 * settings.hit_tolerance_m

    def err(T: float) -> float:
        return _height_error(pb, projectile, u, a, T, h)

    if guess is None:
        guess = _drag_free_duration(pb, pitch, a, h)
        guess = 0.5 * t_max if guess is None else guess
    T = _root_from(err, guess, 1.02, t_max, tol)        # the guess is within ~2 % (drag costs that much)
    if T is None:
        return None, f"falls short even at the TCP's {pb.g.max_tcp_speed:g} m/s"
    return T, ""


def _throw_knots(pb: _Problem, u, a: float, T: float, settings: DeltaThrowSettings):
    """The throw after the approach, from rest at W to rest after the brake, on the grid: knot positions,
    velocities (n+1, 3), the interval accelerations (n, 3), and the phases' interval counts. Integrated
    interval by interval in closed form (constant acceleration in each), so the knots are the profile exactly
    (to rounding, ~1e-15 m)."""
    h = settings.period_s
    n_acc, share, _ = first_step_profile(T, h)
    v_brake = a * T * u + pb.release_accel * (pb.n_release * h)
    speed = float(np.linalg.norm(v_brake))
    ab = settings.brake_accel_m_s2
    n_brake = max(1, int(math.ceil(speed / (ab * h) - 1e-9)))
    last = speed / h - ab * (n_brake - 1)                       # the reduced last interval: rest exactly
    n_rb = n_acc + pb.n_release
    A = np.empty((n_rb + n_brake, 3))                           # slices, not concatenations: this runs per fit
    A[:n_acc] = a * u
    A[0] *= share
    A[n_acc:n_rb] = pb.release_accel
    A[n_rb:] = (-ab / speed) * v_brake
    A[-1] *= last / ab
    dv = A * h
    V = np.empty((len(A) + 1, 3))
    V[0] = 0.0
    np.cumsum(dv, axis=0, out=V[1:])
    X = np.empty_like(V)
    X[0] = 0.0
    np.cumsum(V[:-1] * h + 0.5 * h * dv, axis=0, out=X[1:])
    X += pb.start
    V[-1] = 0.0                                                 # at rest: the rounding's 1e-16 m/s is no motion
    return X, V, A, (n_acc, pb.n_release, n_brake)


@dataclass(frozen=True)
class _Checked:
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qdd_end: np.ndarray
    report: EnvelopeReport


def check_cartesian(g: DeltaGeometry, base: np.ndarray, ts, X, V, A, A_end, ws: Workspace,
                    velocity_limit: np.ndarray, settings: DeltaThrowSettings, names=None,
                    volume_from: int = 0) -> _Checked | str:
    """Map TCP knots (base frame: X, V (n, dof), A the accelerations from each knot on, A_end those arriving
    at knots 1…n−1) to the joints and check every one: reach and joint range (IK), cond(J), the working volume
    (from knot `volume_from` on: a move that starts outside it may leave it only on its way in), the cell's
    floor clearance and fence, TCP speed and acceleration within the class's, motor speed within
    speed_fraction of `velocity_limit`, motor acceleration within joint_accel_rad_s2. The joints and a report,
    or the first reason (one line) it may not be streamed; `names(k)` names where knot k is."""
    where = names or (lambda k: "")

    def at(k: int) -> str:
        return f"at t={ts[k]:.3f} s{where(k)}"

    Q = dk.ik_many(g, X)
    limit = g.max_cond if settings.max_cond is None else settings.max_cond
    bad = np.isnan(Q).any(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        return f"{dk.refusal(g, X[k], limit) or 'out of reach'} {at(k)}"
    closure = _closure(g, Q, X)
    cond = closure_condition(closure)
    if not (cond <= limit).all():
        k = int(np.argmax(~(cond <= limit)))
        return f"{dk.refusal(g, X[k], limit)} {at(k)}"
    inside = dk.in_working_volume(g, X)
    inside[:volume_from] = True
    if not inside.all():
        k = int(np.argmax(~inside))
        return f"{dk.refusal(g, X[k], limit)} {at(k)}"
    world = X[:, :3] + base
    height = world[:, 2] - ws.floor_z
    radius = np.hypot(world[:, 0] - ws.base_position[0], world[:, 1] - ws.base_position[1])
    if height.min() < ws.min_clearance:
        k = int(np.argmin(height))
        return f"the TCP would come within {height[k]:.2f} m of the floor {at(k)}"
    if radius.max() > ws.fence_radius:
        k = int(np.argmax(radius))
        return f"the TCP would reach {radius[k]:.2f} m from the base axis (fence {ws.fence_radius:.2f} m) {at(k)}"
    tcp_speed = np.linalg.norm(V[:, :3], axis=1)
    if tcp_speed.max() > g.max_tcp_speed * (1 + 1e-9):
        k = int(np.argmax(tcp_speed))
        return f"the TCP would move at {tcp_speed[k]:.2f} m/s, above the class's {g.max_tcp_speed:g} {at(k)}"
    tcp_acc = np.linalg.norm(A[:, :3], axis=1)
    if tcp_acc.max() > g.max_tcp_accel * (1 + 1e-9):
        k = int(np.argmax(tcp_acc))
        return f"the TCP would accelerate at {tcp_acc[k]:.1f} m/s², above the class's {g.max_tcp_accel:g} {at(k)}"
    qd, qdd, qdd_end = joint_motion(g, Q, X, V, A, np.vstack([np.zeros((1, A.shape[1])), A_end]), closure=closure)
    qdd_end = qdd_end[1:]
    vmax = velocity_limit * settings.speed_fraction
    ratio = np.abs(qd) / vmax
    if not (ratio <= 1.0 + 1e-9).all():
        k, i = np.unravel_index(np.argmax(np.where(np.isnan(ratio), np.inf, ratio)), ratio.shape)
        return (f"joint {i + 1} would turn at {abs(qd[k, i]):.1f} rad/s, above {vmax[i]:.1f} "
                f"({settings.speed_fraction:.0%} of its limit) {at(k)}")
    amax = settings.joint_accel_rad_s2
    for arr, shift in ((qdd, 0), (qdd_end, 1)):
        over = np.abs(arr[:, :3]) > amax
        if over.any() or not np.isfinite(arr).all():
            k, i = np.unravel_index(np.argmax(np.where(np.isfinite(arr[:, :3]), np.abs(arr[:, :3]), np.inf)),
                                    arr[:, :3].shape)
            return (f"joint {i + 1} would accelerate at {abs(arr[k, i]):.0f} rad/s², above {amax:.0f} "
                    f"{at(k + shift)}")
    report = EnvelopeReport(True, "", float(height.min()), float(radius.max()), float((-X[:, 2]).min()),
                            float((np.abs(qd) / velocity_limit).max()))
    return _Checked(Q, qd, qdd, qdd_end, report)


def _at_rest_pose(g: DeltaGeometry, q_now) -> np.ndarray:
    """The TCP task coordinates (base frame) of the arm at q_now, or PlanRefused."""
    q_now = np.asarray(q_now, float)
    if q_now.shape != (g.dof,):
        raise PlanRefused(f"{len(q_now)} joint positions for a {g.dof}-joint delta")
    if not np.isfinite(q_now).all():
        raise PlanRefused(f"the arm's joint positions ({', '.join(f'{x:g}' for x in q_now)}) rad are not numbers")
    try:
        x = dk.fk(g, q_now)
        back = dk.ik(g, x)
    except dk.Unreachable as e:
        raise PlanRefused(f"the arm's pose ({', '.join(f'{v:.3f}' for v in q_now)}) rad is not one the planner "
                          f"drives: {e}") from None
    # the planner's IK takes one branch (elbows out) within the joint range: an arm elsewhere would jump to it
    if np.abs(back - q_now).max() > 1e-6:
        raise PlanRefused(f"the arm's pose ({', '.join(f'{v:.3f}' for v in q_now)}) rad is not on the planner's "
                          f"IK branch (elbows out): move it by hand")
    return x


def _front_excess(g: DeltaGeometry, X: np.ndarray, heading: np.ndarray) -> float:
    """How far the knots on the target's side of the axis stick out of the working volume's rim (m; ≤ 0 when
    they do not; NaN when some knot is above or below the working height, which no horizontal shift mends)."""
    ahead = X[:, :3] @ heading > 0.0
    if not ahead.any():
        return 0.0
    Y = X[ahead]
    rim = dk.working_radius(g, -Y[:, 2])
    return float(np.max(np.hypot(Y[:, 0], Y[:, 1]) - rim))


FIT_STEPS = 4              # shifts of W back from the front rim (each a re-solve; 1–2 are usual)


def fit_start(pb: _Problem, projectile: Projectile, pitch: float, settings: DeltaThrowSettings):
    """(problem with W, T, knots, "") for this pitch, or (None, None, None, why).

    Why W is fitted. What limits the deck's throw is the working height (250 mm): the TCP rises all the way,
    accelerating up at ≥ 45°, then riding the arc for the whole release window, then braking; so W sits at the
    bottom of the volume. Where along the heading is free, and every centimetre W lies towards the target is a
    centimetre of range: W starts at the front rim (start_radius_share of the bottom's radius) and moves back by
    however far the path (which grows forward and up) sticks out of the rim, re-solved until it fits, but never
    beyond the back rim. The vertical extent does not depend on W: a throw too fast for the height fails the
    checks wherever W is."""
    a, h = settings.acceleration_m_s2, settings.period_s
    u = math.cos(pitch) * pb.heading + np.array([0.0, 0.0, math.sin(pitch)])
    back = -pb.start_limit

    def shifted(pb: _Problem, excess: float, margin: float) -> _Problem | None:
        along = float(pb.start @ pb.heading)
        if not excess > 0.0 or along <= back + 1e-9:
            return None
        # moving W back lengthens the throw, so its path: overshoot the shift by half (one re-solve, mostly)
        along = max(back, along - FIT_OVERSHOOT * excess - margin)
        return replace(pb, start=along * pb.heading + np.array([0.0, 0.0, pb.start[2]]))

    # first one shift without drag (closed form, no flight; drag only lengthens the throw, hence the larger
    # margin), then the drag solve, checked and shifted again only if the path still sticks out
    T = _drag_free_duration(pb, pitch, a, h)
    if T is not None:
        moved = shifted(pb, _front_excess(pb.g, _throw_knots(pb, u, a, T, settings)[0], pb.heading),
                        FIT_DRAG_MARGIN_M)
        if moved is not None:
            pb, T = moved, _drag_free_duration(moved, pitch, a, h) or T
    for _ in range(FIT_STEPS):
        T, why = solve_duration(pb, projectile, pitch, settings, guess=T)
        if T is None:
            return None, None, None, why
        knots = _throw_knots(pb, u, a, T, settings)
        moved = shifted(pb, _front_excess(pb.g, knots[0], pb.heading), FIT_MARGIN_M)
        if moved is None:
            break
        pb = moved
    return pb, T, knots, ""


FIT_MARGIN_M = 0.001       # W moved back this much more than FIT_OVERSHOOT times what the path sticks out
FIT_DRAG_MARGIN_M = 0.004  # … when fitted without drag (drag lengthens the throw by ~1–3 mm of path here)
FIT_OVERSHOOT = 1.5


def plan_delta_throw(g: DeltaGeometry, base_position, q_now, target: Target, release_delay_s: float,
                     tracking_lag_s: float, projectile: Projectile, ws: Workspace, velocity_limit,
                     settings: DeltaThrowSettings = DeltaThrowSettings()) -> DeltaThrowPlan:
    """The deck's throw at `target` from rest at q_now (see the module's docstring), through the first pitch
    from 45° up whose hit passes every check; PlanRefused in one line when none does (never another
    exception). `velocity_limit`: the model's joint speed limits (the settings' speed_fraction applies)."""
    base = np.asarray(base_position, float).reshape(3)
    velocity_limit = np.asarray(velocity_limit, float)
    _check_target(target, ws, g, base)
    x_now = _at_rest_pose(g, q_now)
    if not (math.isfinite(release_delay_s) and math.isfinite(tracking_lag_s)
            and release_delay_s >= 0 and tracking_lag_s >= 0):
        raise PlanRefused(f"release delay {release_delay_s} s and tracking lag {tracking_lag_s} s must be "
                          f"non-negative numbers")
    pb0 = _problem(g, base, target, projectile, release_delay_s, tracking_lag_s, q_now, settings)
    outside_first = not dk.in_working_volume(g, x_now)
    first_failure, tried = None, 0
    for pitch in settings.pitches_rad:
        tried += 1
        label = f"at {math.degrees(pitch):.0f}°"
        pb, T, knots, why = fit_start(pb0, projectile, pitch, settings)
        if pb is None:
            first_failure = first_failure or f"{label} the throw {why}"
            continue
        top = -float(knots[0][:, 2].max())
        if top < g.depth_min - 1e-9:
            first_failure = first_failure or (f"{label} the throw would rise to {top:.3f} m below the base, above "
                                              f"the working volume's top ({g.depth_min:.3f} m)")
            # a target below W needs more speed, and more of it upward, the steeper the throw: every steeper
            # pitch rises higher still (the rise grows with v² and with v·sin θ, both increasing in θ ≥ 45°)
            if pb.aim_z <= float(pb.start[2] + base[2]):
                first_failure += "; steeper pitches rise higher still"
                break
            continue
        u = math.cos(pitch) * pb.heading + np.array([0.0, 0.0, math.sin(pitch)])
        p_end, v_end, p_rel, v_rel = _release_of(pb, u, settings.acceleration_m_s2, T, settings.period_s)
        flight = fly(p_rel + base, v_rel, projectile, target.plane, max_time=FLIGHT_LIMIT_S)
        miss = math.inf if flight is None else float(np.linalg.norm(flight.landing - target.position))
        if miss > 1e-3:
            first_failure = first_failure or f"{label} the solved throw misses by {miss * 1000:.1f} mm"
            continue
        path = _stream(g, pb, x_now, knots, settings)
        checked = check_cartesian(g, base, path.ts, path.X, path.V, path.A, path.A_end, ws, velocity_limit,
                                  settings, path.namer,
                                  volume_from=_entry(g, path.X[:path.n_move + 1]) if outside_first else 0)
        if isinstance(checked, str):
            first_failure = first_failure or f"{label} {checked}"
            continue
        return _assemble(g, pb, target, projectile, settings, release_delay_s, tracking_lag_s,
                         np.asarray(q_now, float), checked, path, pitch, T, p_end, v_end, p_rel, v_rel, flight)
    raise PlanRefused(f"no pitch from {settings.pitch_min_deg:g}° to {settings.pitch_max_deg:g}° throws "
                      f"feasibly at {np.round(target.position, 2).tolist()} ({tried} tried); {first_failure}")


@dataclass(frozen=True)
class _Path:
    """Every knot the plan streams, in task coordinates (base frame): the approach, then the throw."""

    ts: np.ndarray
    X: np.ndarray
    V: np.ndarray
    A: np.ndarray          # from each knot on
    A_end: np.ndarray      # arriving at knots 1…n−1
    n_move: int
    times: tuple           # t_acceleration, t_release_phase, t_brake, t_rest

    def namer(self, k: int) -> str:
        t = self.ts[k]
        for end, what in zip(self.times, ("approach", "acceleration", "release phase", "brake")):
            if t <= end + 1e-12:
                return f" ({what})"
        return ""


def _stream(g: DeltaGeometry, pb: _Problem, x_now: np.ndarray, knots, settings: DeltaThrowSettings) -> _Path:
    """The approach to W (none when the arm is there) followed by the throw's knots, on one time axis."""
    h = settings.period_s
    Xt, Vt, At, (n_acc, n_rel, n_brake) = knots
    w = np.concatenate([pb.start, pb.yaw]) if pb.yaw else pb.start
    if np.linalg.norm(x_now[:3] - pb.start) > AT_GOAL_M or (pb.yaw and abs(x_now[3] - pb.yaw[0]) > 1e-9):
        Xm, Vm, Am = quintic_line(x_now, w, settings.move_speed_m_s, settings.move_accel_m_s2, h)
    else:
        Xm, Vm, Am = w[None], np.zeros((1, g.dof)), np.zeros((1, g.dof))
    n_move = len(Xm) - 1
    extra = g.dof - 3                               # the rotation axis: held during the throw itself
    pad = (lambda M: np.hstack([M, np.zeros((len(M), extra))])) if extra else (lambda M: M)
    X = np.vstack([Xm[:-1], pad(Xt)])
    if extra:
        X[n_move:, 3] = pb.yaw[0]
    V = np.vstack([Vm[:-1], pad(Vt)])
    A = np.vstack([Am[:-1], pad(At), np.zeros((1, g.dof))])
    A_end = np.vstack([Am[1:], pad(At)])
    t_acc = n_move * h
    t_rph = t_acc + n_acc * h
    t_brake = t_rph + n_rel * h
    t_rest = t_brake + n_brake * h
    return _Path(np.arange(len(X)) * h, X, V, A, A_end, n_move, (t_acc, t_rph, t_brake, t_rest))


def _entry(g: DeltaGeometry, X: np.ndarray) -> int:
    """The first knot of a line that starts outside the working volume from which on it is inside."""
    inside = dk.in_working_volume(g, X)
    return int(np.argmax(inside)) if inside.any() else len(X)


def _assemble(g, pb: _Problem, target, projectile, settings, delay, lag, q_now, c: _Checked, path: _Path,
              pitch, T, p_end, v_end, p_rel, v_rel, flight) -> DeltaThrowPlan:
    t_acc, t_rph, t_brake, t_rest = path.times
    base, h, n_move = pb.base, settings.period_s, path.n_move
    t_release = t_rph + pb.pre
    x_rel = np.concatenate([p_rel, pb.yaw]) if pb.yaw else p_rel
    q_rel = dk.ik(g, x_rel)
    v_task = np.concatenate([v_rel, [0.0]]) if pb.yaw else v_rel
    a_task = np.concatenate([pb.release_accel, [0.0]]) if pb.yaw else pb.release_accel
    qd_rel, qdd_rel = (m[0] for m in joint_motion(g, q_rel, x_rel, v_task, a_task))
    # landing shift per ms of release error: fly from the commanded arc 1 ms either side of the release
    shifted = []
    for dt in (-TIMING_PROBE_S, TIMING_PROBE_S):
        p = p_rel + v_rel * dt + 0.5 * pb.release_accel * dt * dt
        f = fly(p + base, v_rel + pb.release_accel * dt, projectile, target.plane, max_time=FLIGHT_LIMIT_S)
        shifted.append(None if f is None else f.landing)
    sens = (math.inf if any(x is None for x in shifted) else          # mm of landing per ms of release time
            float(np.linalg.norm(shifted[1] - shifted[0])) * 1000.0 / (2.0 * TIMING_PROBE_S * 1000.0))
    speed = float(np.linalg.norm(v_rel))
    release = ReleaseState(q=q_rel, qd=qd_rel, qdd=qdd_rel, position=p_rel + base, velocity=v_rel.copy(),
                           speed=speed, elevation_rad=math.asin(max(-1.0, min(1.0, v_rel[2] / speed))),
                           accel_match=1.0 if settings.prefer != "sensitive" else 0.0,
                           timing_sensitivity_mm_per_ms=sens)
    segments = [("approach", 0)] if n_move else []
    segments += [("accelerate", n_move), ("release", round(t_rph / h)), ("brake", round(t_brake / h))]
    traj = SampledTrajectory(h, c.q, c.qd, c.qdd, c.qdd_end, segments)
    world = path.X[:, :3] + base
    throw = DeltaThrow(pitch_rad=pitch, acceleration_m_s2=settings.acceleration_m_s2, acceleration_time_s=T,
                       start=pb.start + base, acceleration_end=p_end + base, acceleration_end_velocity=v_end,
                       release_phase_acceleration=pb.release_accel.copy(), t_acceleration=t_acc,
                       t_release_phase=t_rph, t_brake=t_brake, t_rest=t_rest, ts=path.ts, positions=world,
                       velocities=path.V[:, :3].copy(), accelerations=path.A[:, :3].copy())
    return DeltaThrowPlan(target=target, release=release, predicted_landing=flight.landing,
                          flight_time_s=flight.time_s, q_start=q_now, q_windup=c.q[n_move].copy(),
                          trajectory=traj, t_release=t_release, tracking_lag_s=lag, release_delay_s=delay,
                          envelope=c.report, robustness=ROBUST_BY_RELEASE, aim=PHYSICS_AIM,
                          throw=throw)


# ------------------------------------------------------------------------------------------ the planner
def workspace_of(rig) -> Workspace:
    """The rig's workspace, as planner.workspace_of makes it. Restated, not imported: planner.py imports this
    module to register the delta's planner, and a lazy import back would be a cycle all the same
    (tests/unit/test_layers.py); tests/unit/test_delta_throw.py holds the two equal."""
    a, w = rig.arm, rig.workspace
    return Workspace(base_position=np.array(a.base_position_m), floor_z=w.floor_z_m,
                     min_clearance=w.min_clearance_m, fence_radius=w.fence_radius_m,
                     base_keepout_radius=w.base_keepout_radius_m)


def projectile_of(rig) -> Projectile:
    """The rig's projectile, as planner.projectile_of makes it (restated for the same reason as workspace_of)."""
    p, w = rig.projectile, rig.workspace
    if p.shape == "box":
        return Projectile.box(p.mass_kg, p.size_m, p.drag_coefficient, w.air_density_kg_m3)
    return Projectile(mass_kg=p.mass_kg, radius_m=p.radius_m, drag_coefficient=p.drag_coefficient,
                      air_density_kg_m3=w.air_density_kg_m3)


class DeltaPlanner:
    """The delta's planner (the `Planner` protocol, kind "delta"): the deck's throw (plan_delta_throw), checked
    rest-to-rest moves, and the delta's envelope for setpoints planned elsewhere. It reads only the rig's
    `[arm]` (a DeltaArmConfig: its model, period, speed fraction, base) and its workspace and projectile
    (workspace_of, projectile_of)."""

    kind = "delta"

    def __init__(self, rig, timing, settings: DeltaThrowSettings | None = None):
        from drivers.delta.model import geometry_of
        a = rig.arm
        self.model = a.model()
        self.geometry = geometry_of(self.model)
        self.base = np.asarray(a.base_position_m, float)
        self.velocity_limit = np.asarray(self.model.limits.velocity, float)
        self.home_q = np.asarray(a.home_q_rad, float)
        self.timing = timing
        self.settings = settings or DeltaThrowSettings(period_s=a.period_s, speed_fraction=a.speed_fraction)
        self.workspace = workspace_of(rig)
        self.projectile = projectile_of(rig)

    def plan(self, target: Target, q_now, timing=None, *, prefer: str | None = None) -> DeltaThrowPlan:
        t = timing or self.timing
        settings = self.settings
        if prefer is not None and prefer != settings.prefer:
            if prefer not in ("robust", "sensitive"):
                raise PlanRefused(f"prefer={prefer!r}: the delta plans 'robust' or 'sensitive' throws")
            settings = replace(settings, prefer=prefer)
        return plan_delta_throw(self.geometry, self.base, q_now, target, t.release_delay_s, t.tracking_lag_s,
                                self.projectile, self.workspace, self.velocity_limit, settings)

    @property
    def dof(self) -> int:
        return self.geometry.dof

    def move(self, q_now, q_goal, what: str = "the move"):
        """A straight TCP line from rest to rest (quintic), checked like a throw; None when already there."""
        from throwctl.plan.moves import AT_GOAL_RAD, SettledMove
        g = self.geometry
        try:
            x0, x1 = _at_rest_pose(g, q_now), _at_rest_pose(g, q_goal)
        except PlanRefused as e:
            raise PlanRefused(f"{what}: {e}") from None
        if np.abs(np.asarray(q_now, float) - np.asarray(q_goal, float)).max() < AT_GOAL_RAD:
            return None
        why = dk.refusal(g, x1, self.settings.max_cond)
        if why:
            raise PlanRefused(f"{what}: the goal is no place for the TCP: {why}")
        s = self.settings
        X, V, A = quintic_line(x0, x1, s.move_speed_m_s, s.move_accel_m_s2, s.period_s)
        ts = np.arange(len(X)) * s.period_s
        entry = _entry(g, X) if not dk.in_working_volume(g, x0) else 0
        c = check_cartesian(g, self.base, ts, X, V, A, A[1:], self.workspace, self.velocity_limit, s,
                            volume_from=entry)
        if isinstance(c, str):
            raise PlanRefused(f"{what} is unsafe: {c}")
        return SettledMove(SampledTrajectory(s.period_s, c.q, c.qd, c.qdd, c.qdd_end, [("move", 0)]))

    def tcp_state(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """The TCP's position and velocity (world) at joint positions q and speeds qd."""
        q = np.asarray(q, float)
        x = dk.fk(self.geometry, q)
        return x[:3] + self.base, dk.tcp_velocity(self.geometry, q, np.asarray(qd, float), x)[:3]

    def check_samples(self, ts, q, qd, qdd) -> EnvelopeReport:
        return check_joint_samples(self.geometry, self.base, ts, q, qd, qdd, self.workspace, self.velocity_limit,
                                   self.settings)

    def turned(self, q, rotation: np.ndarray) -> np.ndarray | None:
        """None: the platform stays level (it turns only about its vertical axis, which no probe asks)."""
        return None

    def dart_throw(self, target, action):
        raise PlanRefused("DartBot's base throw is a UR5e's joint path: a delta has none")


def check_joint_samples(g: DeltaGeometry, base, ts, q, qd, qdd, ws: Workspace, velocity_limit,
                        settings: DeltaThrowSettings) -> EnvelopeReport:
    """Setpoints not planned here (a logged throw about to be replayed) against the delta's envelope: finite,
    the loops closing (FK), joint range, cond(J), the working volume, the cell's clearance and fence, joint
    speed within the model's limit (as logged: the plan's speed fraction is not asked again), the positions'
    own speed (a jump in the stream), joint and TCP acceleration, TCP speed. The first broken one names it."""
    ts, q = np.asarray(ts, float), np.atleast_2d(np.asarray(q, float))
    qd = np.atleast_2d(np.asarray(qd, float))
    qdd = None if qdd is None else np.atleast_2d(np.asarray(qdd, float))
    nan = float("nan")

    def refuse(why: str, rep=(nan, nan, nan, nan)) -> EnvelopeReport:
        return EnvelopeReport(False, why, *rep)

    for name, values in (("position", q), ("speed", qd), ("acceleration", qdd)):
        if values is not None and not np.isfinite(values).all():
            k, i = np.argwhere(~np.isfinite(values))[0]
            return refuse(f"joint {i + 1} {name} at t={ts[k]:.3f} s is {values[k, i]} (a setpoint must be a "
                          f"finite number)")
    if q.shape[1] != g.dof:
        return refuse(f"{q.shape[1]} joints in the setpoints of a {g.dof}-joint delta")
    X = dk.fk_many(g, q)
    if np.isnan(X).any():
        k = int(np.argmax(np.isnan(X).any(axis=1)))
        return refuse(f"the forearms cannot close at the setpoint at t={ts[k]:.3f} s")
    world = X[:, :3] + np.asarray(base, float)
    height = world[:, 2] - ws.floor_z
    radius = np.hypot(world[:, 0] - ws.base_position[0], world[:, 1] - ws.base_position[1])
    ratio = np.abs(qd) / velocity_limit
    rep = (float(height.min()), float(radius.max()), float((-X[:, 2]).min()), float(ratio.max()))
    lower = np.array([g.joint_lower] * 3 + [g.rotation_lower] * (g.dof - 3))
    upper = np.array([g.joint_upper] * 3 + [g.rotation_upper] * (g.dof - 3))
    out = (q < lower) | (q > upper)
    if out.any():
        k, i = np.argwhere(out)[0]
        return refuse(f"joint {i + 1} at {q[k, i]:.3f} rad is outside [{lower[i]:.3f}, {upper[i]:.3f}] at "
                      f"t={ts[k]:.3f} s", rep)
    limit = g.max_cond if settings.max_cond is None else settings.max_cond
    cond = dk.condition(g, q, X)
    inside = dk.in_working_volume(g, X)
    bad = ~(cond <= limit) | ~inside
    if bad.any():
        k = int(np.argmax(bad))
        return refuse(f"{dk.refusal(g, X[k], limit)} at t={ts[k]:.3f} s", rep)
    if height.min() < ws.min_clearance:
        return refuse(f"the TCP would come within {height.min():.2f} m of the floor", rep)
    if radius.max() > ws.fence_radius:
        return refuse(f"the TCP would reach {radius.max():.2f} m from the base axis (fence {ws.fence_radius:.2f} "
                      f"m)", rep)
    if ratio.max() > 1.0 + 1e-6:
        k, i = np.unravel_index(np.argmax(ratio), ratio.shape)
        return refuse(f"joint {i + 1} would turn at {ratio[k, i]:.0%} of its speed limit at t={ts[k]:.3f} s", rep)
    v_tcp = np.linalg.norm(dk.tcp_velocity(g, q, qd, X)[:, :3], axis=1)
    if v_tcp.max() > g.max_tcp_speed * (1 + 1e-6):
        return refuse(f"the TCP would move at {v_tcp.max():.2f} m/s, above the class's {g.max_tcp_speed:g}", rep)
    dt = np.diff(ts)
    step = dt > 0
    if step.any():
        v = np.diff(q, axis=0)[step] / dt[step][:, None]
        moved = np.abs(v) / velocity_limit
        if moved.max() > 1.0 + 1e-3:
            k, i = np.unravel_index(np.argmax(moved), moved.shape)
            return refuse(f"joint {i + 1} would jump {abs(v[k, i]) * dt[step][k]:.3f} rad between two setpoints "
                          f"({moved[k, i]:.0%} of its speed limit)", rep)
    amax = settings.joint_accel_rad_s2
    if qdd is not None and (np.abs(qdd[:, :3]) > amax * (1 + 1e-6)).any():
        k, i = np.argwhere(np.abs(qdd[:, :3]) > amax * (1 + 1e-6))[0]
        return refuse(f"joint {i + 1} would accelerate at {abs(qdd[k, i]):.0f} rad/s², above {amax:.0f} at "
                      f"t={ts[k]:.3f} s", rep)
    if step.all() and len(ts) > 2:                   # a stream: its positions' own accelerations
        mid = (0.5 * (dt[1:] + dt[:-1]))[:, None]
        a_q = np.diff(np.diff(q, axis=0) / dt[:, None], axis=0) / mid
        if (np.abs(a_q[:, :3]) > amax * (1 + 1e-3)).any():
            k, i = np.argwhere(np.abs(a_q[:, :3]) > amax * (1 + 1e-3))[0]
            return refuse(f"joint {i + 1}'s setpoints would accelerate at {abs(a_q[k, i]):.0f} rad/s², above "
                          f"{amax:.0f} at t={ts[k + 1]:.3f} s", rep)
        a_x = np.linalg.norm(np.diff(np.diff(X[:, :3], axis=0) / dt[:, None], axis=0) / mid, axis=1)
        if a_x.max() > g.max_tcp_accel * (1 + 1e-3):
            k = int(np.argmax(a_x))
            return refuse(f"the TCP's setpoints would accelerate at {a_x[k]:.0f} m/s², above the class's "
                          f"{g.max_tcp_accel:g} at t={ts[k + 1]:.3f} s", rep)
    return EnvelopeReport(True, "", *rep)
