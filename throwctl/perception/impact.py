"""Where did the object touch down? Its track through a burst of frames round the predicted landing: followed
down onto the target plane from its centres in 3D when the frames carry depth, else fitted from its image
track alone by its flight down and its hop or roll after.

Pure: frames (or a track) and a `CameraCalibration` in, a `LandingDetection` (or an `ImpactFit`) out.

On a target that does not hold what lands on it (a floor bin without walls, the floor) the object bounces and
rolls on, so where it comes to rest is not where it landed. A few frames at the camera's rate round the
predicted touch-down see it coming down and moving on; the touch-down is where its descent reaches the plane.

**Track.** Each burst frame goes through the landing detector's difference → threshold → blobs (`LandingDetector
.observe`), watching the volume over the watched square up to `watch_height_m` (the object is above the plane
before it lands); the blob whose area is nearest the object's expected area is the object in that frame. With
depth, its centre is the median depth of the 3×3 pixels at the centroid plus the object's resting height (a
ball's radius: the surface it shows the camera), along the centroid's viewing ray.

**With depth** (`fit_descent`): the longest run of leading frames that one flight under gravity fits (weighted
least squares: each centre precise across its ray, less so along it; linear in the flight's position and
velocity) is the descent; where it comes down to the object's height over the plane is the touch. What the
object does after (on the simulated cell it sinks ~14 mm into the soft plate for ~35 ms, then hops) only ends
the run, so it needs no model. Where the depth shows no descent (holes, a fast object smeared), colour decides.

**Colour alone** (`fit_touchdown`), in the target frame (x, y in the plane, z along its normal; g the gravity
there), τ = t − tc:

    coming down (before tc):  p(τ) = P + v0 τ + ½ g τ²
    moving on   (from tc):    p_xy(τ) = P_xy + v1_xy τ + ½ g_xy τ²,   p_z(τ) = h + max(0, v1_z τ + ½ g_z τ²)

(a hop that comes back down to the plane and rolls or slides on; v1_z = 0: it rolls or slides at once). P =
(x, y, h) is the centre at the touch, h above the plane (a ball's radius, the object's resting height), tc its
time. Nine unknowns (P_xy, tc, v0, v1), two equations per frame: the track's pixel against p(t) projected
through the calibration (the lens model included). One camera sees depth along its rays only through the
model: gravity fixes the flight's scale weakly, and the plane fixes P when the object meets it at once. On a
rigid plate the descent's fast image motion meeting the slow moving-on pins tc to a fraction of a millisecond
and P to about a millimetre; on a plate that gives (the simulated cell's), the frames moving on sit below h and
P comes out 1.5–2 cm off along the view (why the depth fit is used whenever there is depth).

Each split of the track into "coming down" and "moving on" (at least two frames on each side) is fitted
(Levenberg–Marquardt, numeric Jacobian). A split counts when its tc falls between its frames (give or take
half a frame gap: a frame at the touch fits either side), its residual is within `max_rms_px`, P's standard
error (from the Jacobian, σ = max(residual, `noise_floor_px`)) within `max_sigma_m`, and, given the velocity
the throw is to arrive with (the plan's: a weak prior), the touch it found arrives within
`max_arrival_error_m_s` of it (a burst begun late sees the object's second, slow touch after its hop). Of
those the least residual wins; none: no landing, and the best split's reason.

Limits: air drag is left out (~0.3 m/s² on the cell's ball at 4 m/s: well under a millimetre over a burst);
frames are taken as global-shutter exposures at their stamps, colour and depth at the same instant (a real
Kinect's colour sensor is a rolling shutter and its depth is exposed apart from the colour and smeared by fast
motion: the burst needs a short exposure, the rows' times and the depth's own stamp); a flat box tumbling onto
the plane touches with its centre higher than its resting height, so its touch-down is read late along its
descent.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.base import Frame
from throwctl.perception.calibration import CalibrationError, CameraCalibration, calibrate
from throwctl.perception.landing import (DetectorParams, LandingDetection, LandingDetector, ObjectShape,
                                         TargetPlane, dartbot_reward, plane_axes)

GRAVITY_WORLD = (0.0, 0.0, -9.81)        # m/s², the cell's world frame (z up)
N_PARAMS = 9                             # P_xy, tc, v0, v1
HOP_STARTS_M_S = (0.0, 0.5)              # v1_z the fit starts from: rolling on, hopping
SCOUT_STEPS = 5                          # Levenberg–Marquardt steps from each start before the best goes on


@dataclass(frozen=True)
class ImpactParams:
    watch_height_m: float = 0.5          # the burst watches the volume over the watched square up to this height
    min_each_side: int = 2               # frames coming down and moving on, at least
    max_rms_px: float = 1.5              # a split whose residual is larger does not describe a touch-down
    noise_floor_px: float = 0.2          # the centroid noise assumed at least, for P's standard error
    max_sigma_m: float = 0.005           # P less certain than this: not a landing
    arrival_sd_m_s: float = 1.0          # the prior on the arrival velocity, per axis (weak: the frames decide)
    max_arrival_error_m_s: float = 1.0   # arriving farther off the throw's than this: not its first touch-down
    lateral_sd_m: float = 0.0005         # with depth: a centre's noise across its viewing ray …
    range_sd_m: float = 0.002            # … and along it
    max_arc_rms_m: float = 0.003         # with depth: frames farther off one flight than this are not all coming down
    iterations: int = 60                 # Levenberg–Marquardt steps per split, at most


@dataclass(frozen=True)
class TrackPoint:
    t: float                             # the frame's device time, s
    pixel: tuple[float, float]           # the object's centroid, full-resolution px
    position: np.ndarray | None = None   # its centre in the target frame from the depth there, m (None: no depth)
    ray: np.ndarray | None = None        # the unit viewing ray through the centroid, target frame


@dataclass(frozen=True)
class ImpactFit:
    found: bool
    reason: str | None                   # why none (None when found)
    point_plane: np.ndarray | None = None    # (x, y) of the centre at the touch, dropped onto the plane, m
    t: float | None = None               # the touch's device time, s
    velocity_in: np.ndarray | None = None    # target frame, m/s, at the touch
    velocity_out: np.ndarray | None = None
    rms_px: float | None = None
    sigma_m: float | None = None         # standard error of point_plane (both axes together)
    before: int = 0                      # frames coming down, moving on
    after: int = 0
    pixel: tuple[float, float] | None = None   # where the touch projects in the image
    rms_m: float | None = None           # with depth: the descent's residual, m
    source: str = "colour"               # "colour": the image track alone; "depth": its centres from depth

    def to_dict(self) -> dict:
        def arr(a):
            return None if a is None else [float(x) for x in np.asarray(a).ravel()]
        return {"found": self.found, "reason": self.reason, "point_plane": arr(self.point_plane), "t": self.t,
                "velocity_in": arr(self.velocity_in), "velocity_out": arr(self.velocity_out),
                "rms_px": self.rms_px, "sigma_m": self.sigma_m, "before": self.before, "after": self.after,
                "pixel": arr(self.pixel), "rms_m": self.rms_m, "source": self.source}


# --------------------------------------------------------------------------------------------- the model
def track_points(theta: np.ndarray, t: np.ndarray, before: int, height: float, gravity: np.ndarray) -> np.ndarray:
    """(n, 3) target-frame centres at times `t` (sorted) under parameters theta, the first `before` coming
    down; theta (m, 9) gives (m, n, 3)."""
    th = np.atleast_2d(theta)
    tau = t[None, :] - th[:, 2:3]                                  # (m, n)
    v = np.where(np.arange(len(t))[None, :, None] < before, th[:, None, 3:6], th[:, None, 6:9])
    out = (np.concatenate([th[:, None, 0:2], np.full((len(th), 1, 1), height)], axis=2)
           + v * tau[..., None] + 0.5 * gravity * tau[..., None] ** 2)
    ta = tau[:, before:]
    out[:, before:, 2] = height + np.maximum(0.0, th[:, 8:9] * ta + 0.5 * gravity[2] * ta ** 2)
    return out[0] if np.ndim(theta) == 1 else out


def _residuals(theta, t, uv, before, height, gravity, cal: CameraCalibration, prior) -> np.ndarray:
    r = (cal.project(track_points(theta, t, before, height, gravity)) - uv).ravel()
    if prior is None:
        return r
    v_expected, weight = prior
    return np.concatenate([r, (theta[3:6] - v_expected) * weight])


# parameter steps for the numeric Jacobian: metres, seconds, metres per second
_STEP = np.array([1e-5, 1e-5, 1e-6, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4])


def _jacobian(theta, r0, t, uv, before, height, gravity, cal: CameraCalibration, prior) -> np.ndarray:
    """Forward differences, every step projected in one call (the prior's rows are linear: exact)."""
    steps = theta + np.diag(_STEP)
    uv_steps = cal.project(track_points(steps, t, before, height, gravity).reshape(-1, 3)).reshape(len(steps), -1)
    jac = ((uv_steps - uv.ravel()) - r0[:uv.size]).T / _STEP
    if prior is None:
        return jac
    rows = np.zeros((3, N_PARAMS))
    rows[:, 3:6] = np.eye(3) * prior[1]
    return np.vstack([jac, rows])


def _levenberg_marquardt(theta, args, iterations: int):
    r = _residuals(theta, *args)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(iterations):
        jac = _jacobian(theta, r, *args)
        jtj, jtr = jac.T @ jac, jac.T @ r
        improved = done = False
        while lam < 1e10:
            step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj) + 1e-12), -jtr)
            cand = theta + step
            rc = _residuals(cand, *args)
            cc = float(rc @ rc)
            if cc < cost:
                done = cost - cc < 1e-10 * cost or bool(np.all(np.abs(step) < 1e-2 * _STEP))
                theta, r, cost, improved = cand, rc, cc, True
                lam = max(lam / 5.0, 1e-9)
                break
            lam *= 10.0
        if not improved or done:
            break
    return theta, r, _jacobian(theta, r, *args)


def _starts(t, uv, before, height, gravity, cal: CameraCalibration, arrival) -> list[np.ndarray]:
    """Starts for one split: tc at a quarter, half and three quarters of the way between its frames, each
    with v1_z rolling on and hopping (under max(0, ·) a fit started on one side rarely finds the other). v1
    along the plane from the first two frames moving on read at the height h, P where they put the object at
    tc; v0 from the last frame coming down put on its viewing ray where that passes nearest the normal through
    P (it falls steeply), or the throw's arrival velocity when known."""
    after_xy = cal.pixel_to_plane(uv[before:before + 2], height)
    v1_xy = (after_xy[1] - after_xy[0]) / (t[before + 1] - t[before])
    c = cal.camera_centre
    x0 = cal.pixel_to_plane(uv[before - 1:before], 0.0)[0]
    ray = np.array([x0[0], x0[1], 0.0]) - c
    axis = np.array([0.0, 0.0, 1.0])
    out = []
    for f in (0.25, 0.5, 0.75):
        tc = t[before - 1] + f * (t[before] - t[before - 1])
        p = np.array([*(after_xy[0] + v1_xy * (tc - t[before])), height])
        # the points c + s·ray and p + w·axis nearest each other
        a, b = ray @ ray, ray @ axis
        d = c - p
        den = a - b * b
        s = (b * (axis @ d) - (ray @ d)) / den if abs(den) > 1e-12 else 0.5
        dt_in = tc - t[before - 1]
        v0 = (p - (c + s * ray) - 0.5 * gravity * dt_in ** 2) / dt_in if arrival is None else arrival
        for hop in HOP_STARTS_M_S:
            out.append(np.array([p[0], p[1], tc, *v0, *v1_xy, hop]))
    return out


def fit_touchdown(track: list[TrackPoint], calibration: CameraCalibration, height: float, gravity, *,
                  arrival=None, params: ImpactParams = ImpactParams()) -> ImpactFit:
    """The touch-down from the object's track (any order; one point per frame): `height` its centre above the
    plane at the touch, `gravity` in the target frame (m/s²); `arrival` the velocity the throw is to arrive
    with (target frame, the plan's), a weak prior that keeps a descent seen in few frames sane and tells the
    first touch from a later bounce's, arriving far slower."""
    pts = sorted(track, key=lambda p: p.t)
    n, m = len(pts), params.min_each_side
    if n < 2 * m or 2 * n <= N_PARAMS:
        return ImpactFit(False, f"the burst saw the object in {n} frame(s): a touch-down needs at least "
                                f"{max(2 * m, N_PARAMS // 2 + 1)} (coming down and moving on)")
    t = np.array([p.t for p in pts], float)
    uv = np.array([p.pixel for p in pts], float)
    g = np.asarray(gravity, float)
    prior = None if arrival is None else (np.asarray(arrival, float), params.noise_floor_px / params.arrival_sd_m_s)
    # a frame this near the touch sits on either side of it alike: the residuals choose
    slack = 0.5 * float(np.min(np.diff(t)))
    fits = [_fit_split(t, uv, before, float(height), g, calibration, slack, prior, params)
            for before in range(m, n - m + 1)]
    found = [f for f in fits if f.found]
    if found:
        return min(found, key=lambda f: f.rms_px)
    judged = [f for f in fits if f.rms_px is not None]
    if not judged:
        return ImpactFit(False, f"no split of the {n} frames into coming down and moving on touches down between "
                                f"them (the object did not land during the burst?)")
    return min(judged, key=lambda f: f.rms_px)


def _fit_split(t, uv, before: int, height: float, g, cal: CameraCalibration, slack: float, prior,
               params: ImpactParams) -> ImpactFit:
    """One split's fit: found, or why not (rms_px None: its touch is not between the split's frames)."""
    n = len(t)
    args = (t, uv, before, height, g, cal, prior)
    # every start a few steps, the best of them to the end
    runs = [_levenberg_marquardt(start, args, SCOUT_STEPS)
            for start in _starts(t, uv, before, height, g, cal, None if prior is None else prior[0])]
    theta, r, jac = _levenberg_marquardt(min(runs, key=lambda run: float(run[1] @ run[1]))[0], args,
                                         params.iterations)
    if not t[before - 1] - slack <= theta[2] <= t[before] + slack:
        return ImpactFit(False, "its touch is not between its frames", before=before, after=n - before)
    k = uv.size
    rms = float(np.sqrt(np.mean(r[:k] ** 2)))
    sigma_px = max(rms * math.sqrt(k / max(k - N_PARAMS, 1)), params.noise_floor_px)
    # pinv: a hop of zero height leaves v1_z unseen (its column is zero), which says nothing about P
    cov = np.linalg.pinv(jac.T @ jac) * sigma_px ** 2
    sigma = float(math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
    p = np.array([theta[0], theta[1], height])
    fit = ImpactFit(True, None, point_plane=theta[:2].copy(), t=float(theta[2]), velocity_in=theta[3:6].copy(),
                    velocity_out=theta[6:9].copy(), rms_px=round(rms, 4), sigma_m=sigma, before=before,
                    after=n - before, pixel=tuple(float(x) for x in cal.project(p)[0]))
    off = None if prior is None else float(np.linalg.norm(theta[3:6] - prior[0]))
    if rms > params.max_rms_px:
        why = f"the track does not fit a touch-down on the plane: residual {rms:.2f} px > {params.max_rms_px} px"
    elif not sigma <= params.max_sigma_m:
        why = (f"the touch-down is uncertain: ±{1e3 * sigma:.1f} mm > {1e3 * params.max_sigma_m:g} mm from {before} "
               f"frame(s) coming down and {n - before} moving on")
    elif off is not None and off > params.max_arrival_error_m_s:
        why = (f"the touch seen arrives at {np.linalg.norm(theta[3:6]):.2f} m/s, {off:.2f} m/s off the throw's "
               f"{np.linalg.norm(prior[0]):.2f} m/s: not its first touch-down (a later bounce's: the burst begun "
               f"late?)")
    else:
        return fit
    return dataclasses.replace(fit, found=False, reason=why, point_plane=None)


def fit_descent(track: list[TrackPoint], height: float, gravity, *, calibration: CameraCalibration | None = None,
                params: ImpactParams = ImpactParams()) -> ImpactFit:
    """The touch-down from a track whose centres are known in 3D (from depth): the longest run of leading frames
    that one flight under gravity fits (weighted least squares, each centre precise across its viewing ray and
    less so along it: linear in the flight's position and velocity), followed down to where the centre is
    `height` above the plane. The frames after the touch (it sinks into a soft plate, hops, rolls) need no
    model: they only end the run. Refused when fewer than two frames lead, or the touch is not between the
    run's last frame and the next (or within a frame gap after the last)."""
    pts = sorted((p for p in track if p.position is not None), key=lambda p: p.t)
    n = len(pts)
    if n < 2:
        return ImpactFit(False, f"the burst saw the object's centre in {n} frame(s): a descent needs two",
                         source="depth")
    t = np.array([p.t for p in pts])
    x = np.array([p.position for p in pts])
    d = np.array([p.ray for p in pts])
    g = np.asarray(gravity, float)
    gap = float(np.median(np.diff(t)))
    best = None
    for k in range(2, n + 1):
        theta, cov, rms = _flight_fit(t[:k], x[:k], d[:k], g, params)
        if rms > params.max_arc_rms_m:
            break
        best = (k, theta, cov, rms)
    if best is None:
        return ImpactFit(False, "the first frames of the burst are not one flight", source="depth")
    k, theta, cov, rms = best
    t0 = t[k - 1]
    tau = _time_at_height(theta, g, height)
    t_next = t[k] if k < n else t0 + gap
    if tau is None or not -0.5 * gap <= tau <= t_next - t0:
        return ImpactFit(False, f"the descent seen in {k} frame(s) does not reach the plane before the next frame "
                                f"(the object did not land during the burst?)", before=k, after=n - k,
                         rms_m=rms, source="depth")
    p = theta[:3] + theta[3:] * tau + 0.5 * g * tau ** 2
    # the touch point's standard error: the flight's covariance through the crossing, by differences
    jac = np.empty((2, 6))
    for i in range(6):
        th = theta.copy()
        th[i] += 1e-6
        ti = _time_at_height(th, g, height)
        jac[:, i] = ((th[:3] + th[3:] * ti + 0.5 * g * ti ** 2)[:2] - p[:2]) / 1e-6
    sigma = float(math.sqrt(max(np.trace(jac @ cov @ jac.T), 0.0)))
    fit = ImpactFit(True, None, point_plane=p[:2].copy(), t=float(t0 + tau),
                    velocity_in=theta[3:] + g * tau, rms_m=round(rms, 6), sigma_m=sigma, before=k, after=n - k,
                    pixel=None if calibration is None else tuple(float(v) for v in
                                                                 calibration.project([[p[0], p[1], height]])[0]),
                    source="depth")
    if not sigma <= params.max_sigma_m:
        return dataclasses.replace(fit, found=False, point_plane=None, reason=(
            f"the touch-down is uncertain: ±{1e3 * sigma:.1f} mm > {1e3 * params.max_sigma_m:g} mm from {k} "
            f"frame(s) coming down"))
    return fit


def _flight_fit(t, x, rays, g, params: ImpactParams):
    """(p0, v0) at the last time of `t` of the flight x(τ) = p0 + v0 τ + ½ g τ² nearest the centres `x`, each
    weighted across and along its ray; their covariance (scaled up by the fit's own scatter) and the rms."""
    t0 = t[-1]
    a = np.zeros((6, 6))
    b = np.zeros(6)
    for tk, xk, dk in zip(t, x, rays):
        tau = tk - t0
        m = np.hstack([np.eye(3), tau * np.eye(3)])
        along = np.outer(dk, dk)
        w = (np.eye(3) - along) / params.lateral_sd_m ** 2 + along / params.range_sd_m ** 2
        a += m.T @ w @ m
        b += m.T @ w @ (xk - 0.5 * g * tau ** 2)
    theta = np.linalg.lstsq(a, b, rcond=None)[0]
    tau = (t - t0)[:, None]
    res = x - (theta[:3] + theta[3:] * tau + 0.5 * g * tau ** 2)
    rms = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))
    chi2 = float(sum(r @ ((np.eye(3) - np.outer(dk, dk)) / params.lateral_sd_m ** 2
                          + np.outer(dk, dk) / params.range_sd_m ** 2) @ r for r, dk in zip(res, rays)))
    dof = max(3 * len(t) - 6, 1)
    return theta, np.linalg.pinv(a) * max(1.0, chi2 / dof), rms


def _time_at_height(theta, g, height: float) -> float | None:
    """τ at which the flight (p0, v0 at τ = 0) comes down through `height` over the plane (z), or None."""
    a, b, c = 0.5 * g[2], theta[5], theta[2] - height
    if abs(a) < 1e-12:
        return None if abs(b) < 1e-12 else -c / b
    disc = b * b - 4 * a * c
    if disc < 0:
        return None
    return float((-b - math.sqrt(disc)) / (2 * a)) if a < 0 else float((-b + math.sqrt(disc)) / (2 * a))


def arrival_velocity(release_velocity, flight_time_s: float, gravity_world=GRAVITY_WORLD) -> np.ndarray:
    """The world velocity a throw arrives with, drag left out (v_release + g T: a little faster than it is)."""
    return np.asarray(release_velocity, float) + np.asarray(gravity_world, float) * float(flight_time_s)


# --------------------------------------------------------------------------------------------- from frames
def watch_volume_px(calibration: CameraCalibration, half_size: float, height: float) -> np.ndarray:
    """The image of the box |x|, |y| ≤ half_size, 0 ≤ z ≤ height over the plane: a convex polygon, px."""
    s = half_size
    corners = [[x, y, z] for z in (0.0, height) for x in (s, -s) for y in (s, -s)]
    hull = cv2.convexHull(calibration.project(corners).astype(np.float32))
    return hull.reshape(-1, 2).astype(np.float64)


def object_track(reference: np.ndarray, frames: list[Frame], calibration: CameraCalibration, shape: ObjectShape, *,
                 params: DetectorParams = DetectorParams(),
                 impact: ImpactParams = ImpactParams()) -> tuple[list[TrackPoint], LandingDetector]:
    """The object's centroid in each burst frame that shows it (the blob nearest its expected area)."""
    watch = watch_volume_px(calibration, calibration.layout.watch_half_size, impact.watch_height_m)
    det = LandingDetector(reference, calibration, object_radius=shape, params=params, watch_px=watch)
    track = []
    for f in frames:
        blobs = det.observe(f)
        if blobs:
            b = min(blobs, key=lambda b: abs(math.log(b.area_px / b.expected_area_px)))
            centre = None if f.depth is None else centre_from_depth(calibration, b.pixel, f.depth, shape.height)
            track.append(TrackPoint(float(f.t), b.pixel, *(centre or (None, None))))
    return track, det


def centre_from_depth(calibration: CameraCalibration, pixel, depth: np.ndarray, offset: float):
    """(centre, unit ray), target frame, of the object seen at `pixel` whose surface facing the camera lies
    `offset` nearer than its centre (a ball's radius): the median depth (mm, 0 = none) of the 3×3 pixels there;
    None without depth there."""
    u, v = int(round(pixel[0])), int(round(pixel[1]))
    win = depth[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
    win = win[win > 0]
    if not win.size:
        return None
    und = calibration.undistort([pixel])[0]
    ray = np.linalg.solve(calibration.intrinsics.matrix, [und[0], und[1], 1.0])
    z = float(np.median(win)) / 1000.0                  # along the optical axis
    rng = z * float(np.linalg.norm(ray)) + offset
    unit = ray / np.linalg.norm(ray)
    rot = calibration.rotation
    return rot.T @ (rng * unit - calibration.tvec), rot.T @ unit


def detect_impact(reference: Frame | np.ndarray, frames: list[Frame], calibration: CameraCalibration, *,
                  object_radius: "float | ObjectShape", target: TargetPlane, arrival=None,
                  gravity_world=GRAVITY_WORLD, params: DetectorParams = DetectorParams(),
                  impact: ImpactParams = ImpactParams()) -> LandingDetection:
    """A burst round the touch-down (and the reference before the throw) → the landing where it touched;
    `arrival`: the velocity the throw is to arrive with, in the world (see `fit_touchdown`)."""
    t0 = time.perf_counter()
    ref = reference.color if isinstance(reference, Frame) else reference
    shape = ObjectShape.of(object_radius)
    track, det = object_track(ref, frames, calibration, shape, params=params, impact=impact)
    t1 = time.perf_counter()
    axes = plane_axes(target.normal)
    gravity = axes.T @ np.asarray(gravity_world, float)
    # depth where the frames have it; colour alone where they do not, or where the depth does not show a descent
    # (holes, a smeared fast object)
    ranged = (fit_descent(track, shape.height, gravity, calibration=calibration, params=impact)
              if sum(p.position is not None for p in track) >= 2 else None)
    fit = ranged if ranged is not None and ranged.found else fit_touchdown(
        track, calibration, shape.height, gravity,
        arrival=None if arrival is None else axes.T @ np.asarray(arrival, float), params=impact)
    timing = {"per_frame_ms": [round(x, 3) for x in det.timing_ms], "track_ms": round((t1 - t0) * 1e3, 3),
              "fit_ms": round((time.perf_counter() - t1) * 1e3, 3)}
    depth_reason = None if ranged is None or ranged is fit else ranged.reason
    info = {**fit.to_dict(), "track": [[p.t, *p.pixel] for p in track], "depth_reason": depth_reason}
    if not fit.found:
        why = fit.reason if depth_reason is None else f"with depth, {depth_reason}; colour alone, {fit.reason}"
        return LandingDetection(False, f"no touch-down seen: {why}", frames=len(frames), timing_ms=timing,
                                method="impact", impact=info, calibration_rms_px=calibration.reprojection_rms_px)
    xy = fit.point_plane
    dist = float(np.linalg.norm(xy))
    residual = fit.rms_px if fit.rms_m is None else fit.rms_m / impact.max_arc_rms_m
    conf = math.exp(-residual) * math.exp(-fit.sigma_m / impact.max_sigma_m)
    return LandingDetection(
        True, None, point_plane=xy, point_world=np.asarray(target.position, float) + axes[:, :2] @ xy,
        pixel=fit.pixel, distance_m=dist, hit=dist <= float(target.radius),
        reward=dartbot_reward(dist, float(target.radius)), confidence=round(conf, 4), t=fit.t,
        candidates=len(track), frames=len(frames),
        uncorrected_plane=calibration.pixel_to_plane([fit.pixel], 0.0)[0],
        calibration_rms_px=calibration.reprojection_rms_px, timing_ms=timing, method="impact", impact=info)


def detect_impact_for_throw(camera, reference_frame: Frame, burst: list[Frame],
                            calibration: CameraCalibration | None, target, object_radius: "float | ObjectShape", *,
                            arrival=None, layout=None, params: DetectorParams = DetectorParams(),
                            impact: ImpactParams = ImpactParams()) -> tuple[LandingDetection,
                                                                            CameraCalibration | None]:
    """As `landing.detect_landing_for_throw`, for a burst: calibrate on the reference when no calibration is
    given, then find the touch-down; a scene problem is a not-found detection with its reason."""
    if calibration is None:
        from drivers.camera.markers import DEFAULT_LAYOUT
        try:
            calibration = calibrate(reference_frame, camera.intrinsics, layout or DEFAULT_LAYOUT)
        except CalibrationError as e:
            return LandingDetection(False, f"camera calibration failed: {e}", method="impact"), None
    tp = TargetPlane(position=np.asarray(target.position, float), normal=np.asarray(target.normal, float),
                     radius=float(target.radius))
    try:
        det = detect_impact(reference_frame, burst, calibration, object_radius=object_radius, target=tp,
                            arrival=arrival, params=params, impact=impact)
    except CalibrationError as e:
        return LandingDetection(False, f"camera calibration unusable: {e}", method="impact"), calibration
    return det, calibration
