"""The touch-down from a burst round the landing (throwctl.perception.impact), on synthetic data: a pinhole camera
placed as the cell's landing camera (1.0 m to the target's −y, 1.2 m up), a ball coming down at ~4 m/s (with
air drag, which the model leaves out), hopping or rolling on; its track projected exactly (plus centroid noise),
or drawn into frames over the real marker texture for the whole image path."""
import math

import cv2
import numpy as np
import pytest

from synthetic_view import look_at, warp_plate
from drivers.base import Frame, Intrinsics
from drivers.camera.markers import DEFAULT_LAYOUT, plate_texture
from throwctl.perception.calibration import calibrate
from throwctl.perception.impact import (TrackPoint, detect_impact, fit_descent, fit_touchdown, track_points,
                                        watch_volume_px)
from throwctl.perception.landing import TargetPlane

W, H = 1280, 720
K = Intrinsics.from_fov(W, H, 45.0)
PPM = 1000
R = 0.033
G = np.array([0.0, 0.0, -9.81])
DRAG = 0.018                                        # 1/m: the cell's ball, ½ρ C_d A / m
CAM_C = np.array([0.0, -1.0, 1.2])
FPS = 30.0
TARGET = TargetPlane(position=np.array([1.7, 0.0, 0.0]), normal=np.array([0.0, 0.0, 1.0]), radius=0.15)


ROT, TVEC = look_at(CAM_C)


def project(p):
    pc = ROT @ np.asarray(p, float) + TVEC
    uv = K.matrix @ pc
    return uv[:2] / uv[2]


def flight(p_touch, v_in, v_out, t):
    """The truth at time t (0 = the touch): coming down under gravity and drag (integrated back from the touch),
    then a hop (v_out's normal part) and rolling on at v_out's in-plane part."""
    p_touch = np.array([*p_touch, R])
    if t < 0:
        p, v, n = p_touch.copy(), np.array(v_in, float), 200
        dt = t / n
        for _ in range(n):                          # backwards in time: a = g − k|v|v
            a = G - DRAG * np.linalg.norm(v) * v
            p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
        return p
    z = R + max(0.0, v_out[2] * t + 0.5 * G[2] * t * t)
    return np.array([p_touch[0] + v_out[0] * t, p_touch[1] + v_out[1] * t, z])


@pytest.fixture(scope="module")
def plate():
    tex = plate_texture(DEFAULT_LAYOUT, PPM).copy()
    n = tex.shape[0]
    cv2.circle(tex, (n // 2, n // 2), int(0.15 * PPM), (40, 40, 215), -1, cv2.LINE_AA)
    return tex


def render(tex, balls=()):
    """The plate as the camera sees it (drawn at 2× and area-averaged), with yellow balls at centres `balls`."""
    img2 = warp_plate(tex, K, ROT, TVEC, W, H, PPM)
    for p in balls:
        uv = project(p)
        rad = K.fx * R / np.linalg.norm(p - CAM_C)
        cv2.circle(img2, tuple(int(round(v * 16)) for v in (2 * uv + 0.5)), int(round(2 * rad * 16)),
                   (30, 215, 205), -1, cv2.LINE_AA, shift=4)
    return cv2.resize(img2, (W, H), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def cal(plate):
    return calibrate(render(plate), K, DEFAULT_LAYOUT)


V_IN = (1.6, 0.3, -4.0)         # a throw from the robot's side, steeply down
HOP = (1.1, 0.2, 0.65)          # the cell's floor gives back ~16 % of the normal speed
ROLL = (1.3, 0.25, 0.0)


def burst(phase_s, n=6):
    return [(k - (n - 1) / 2) / FPS + phase_s for k in range(n)]


def track(p_touch, v_out, times, t_touch=2.0, noise=0.15, seed=0):
    rng = np.random.default_rng(seed)
    return [TrackPoint(t_touch + t, tuple(project(flight(p_touch, V_IN, v_out, t)) + rng.normal(0, noise, 2)))
            for t in times]


# --------------------------------------------------------------------------------------------- the fit
@pytest.mark.parametrize("v_out", [HOP, ROLL], ids=["hop", "roll"])
def test_touch_down_found_at_any_phase_of_the_burst(cal, v_out):
    """12 phases of the default burst (7 frames at 30 fps) against the touch, centroid noise 0.15 px: the touch
    within 2 mm (1 mm mean) and 1 ms; the frame nearest the touch, read as if the ball lay there, is
    centimetres off."""
    p_touch = np.array([0.05, -0.08])
    errors, nearest = [], []
    for i, phase in enumerate(np.linspace(-0.5 / FPS, 0.5 / FPS, 12)):
        times = burst(phase, n=7)
        fit = fit_touchdown(track(p_touch, v_out, times, seed=i), cal, R, G, arrival=V_IN)
        assert fit.found, fit.reason
        errors.append(np.linalg.norm(fit.point_plane - p_touch))
        assert abs(fit.t - 2.0) < 1e-3 and fit.sigma_m < 0.003
        if min(abs(t) for t in times) > 0.002:             # a frame at the touch fits either side
            assert fit.before == sum(t < 0 for t in times)
        k = int(np.argmin(np.abs(times)))
        uv = project(flight(p_touch, V_IN, v_out, times[k]))
        nearest.append(np.linalg.norm(cal.pixel_to_plane([uv], R)[0] - p_touch))
    e = np.array(errors)
    print(f"\n{len(e)} phases: touch-down error mean {1e3 * e.mean():.2f} mm, max {1e3 * e.max():.2f} mm; "
          f"nearest frame {1e3 * np.mean(nearest):.1f} mm mean")
    assert e.mean() < 0.001 and e.max() < 0.002
    assert max(nearest) > 0.02


def test_the_model_is_the_flight_it_describes():
    """track_points: P at the touch from both sides, gravity's curve before, the hop back on the plane after."""
    theta = np.array([0.1, 0.2, 1.0, *V_IN, *HOP])
    t = np.array([0.9, 0.95, 1.0, 1.0, 1.05, 1.5])
    p = track_points(theta, t, 3, R, G)
    assert np.allclose(p[2], p[3]) and np.allclose(p[2], [0.1, 0.2, R])
    assert np.allclose(p[0], [0.1 - 0.16, 0.2 - 0.03, R + 0.4 - 0.5 * 9.81 * 0.01])
    assert p[4, 2] > R and p[5, 2] == R                        # up on the hop, back down after it


def test_a_burst_that_ends_before_the_touch_is_refused(cal):
    """The ball still coming down in every frame (it lands after the burst): no touch-down, and why."""
    fit = fit_touchdown(track(np.array([0.0, 0.0]), HOP, [t - 0.15 for t in burst(0.0)]), cal, R, G)
    assert not fit.found and fit.point_plane is None
    assert "touches down" in fit.reason or "residual" in fit.reason or "uncertain" in fit.reason


@pytest.mark.parametrize("late_s", [0.1, 0.15, 0.2])
def test_a_burst_begun_after_the_touch_is_not_taken_for_it(cal, late_s):
    """Begun late, the burst sees the hop and its second, slow touch: given the throw's arrival velocity that
    is no landing (without it, it can pass for one)."""
    times = [t + late_s for t in burst(0.0, n=7)]
    fit = fit_touchdown(track(np.array([0.0, 0.0]), HOP, times), cal, R, G, arrival=V_IN)
    assert not fit.found and "not its first touch-down" in fit.reason
    on_time = fit_touchdown(track(np.array([0.0, 0.0]), HOP, burst(0.0, n=7)), cal, R, G, arrival=V_IN)
    assert on_time.found and np.linalg.norm(on_time.point_plane) < 0.002


def test_too_few_frames_are_refused(cal):
    fit = fit_touchdown(track(np.array([0.0, 0.0]), HOP, burst(0.0, n=4)), cal, R, G)
    assert not fit.found and "in 4 frame(s)" in fit.reason and "at least 5" in fit.reason


def test_one_side_only_is_refused(cal):
    """Five frames, only one of them after the touch: each side needs two."""
    times = [-0.13, -0.1, -0.067, -0.033, 0.01]
    fit = fit_touchdown(track(np.array([0.0, 0.0]), HOP, times), cal, R, G)
    assert not fit.found


# --------------------------------------------------------------------------------------------- with depth
def sunk(p_touch, v_out, t):
    """After the touch the ball sinks into a soft plate (12 mm for 30 ms, as the simulated cell's does), then
    hops: what the colour-only model does not describe, and the depth fit does not need to."""
    p = flight(p_touch, V_IN, v_out, t)
    if 0 <= t < 0.03:
        p[2] = R - 0.012 * math.sin(math.pi * t / 0.03)
    return p


def ranged(p_touch, times, seed=0, range_sd=0.0015):
    rng = np.random.default_rng(seed)
    out = []
    for t in times:
        p = sunk(p_touch, HOP, t)
        ray = (p - CAM_C) / np.linalg.norm(p - CAM_C)
        q = p + ray * rng.normal(0, range_sd) + rng.normal(0, 0.0002, 3)
        out.append(TrackPoint(2.0 + t, tuple(project(p)), q, ray))
    return out


def test_depth_gives_the_descent_and_the_frames_after_only_end_it():
    """Centres from depth (1.5 mm noise along the ray): the longest run of frames on one flight, followed down
    to the plane, within 1.5 mm on average and 3 mm at worst over the phases, however the ball sinks or hops
    after; nothing after the touch needed, and a burst that ends long before the touch refused."""
    p_touch = np.array([0.05, -0.08])
    errors = []
    for i, phase in enumerate(np.linspace(-0.5 / FPS, 0.5 / FPS, 8)):
        times = burst(phase, n=7)
        fit = fit_descent(ranged(p_touch, times, seed=i), R, G)
        assert fit.found, fit.reason
        # a frame just after the touch has barely left the flight: it may still count as coming down
        assert fit.source == "depth" and fit.before - sum(t < 0 for t in times) in (0, 1) and abs(fit.t - 2.0) < 2e-3
        errors.append(np.linalg.norm(fit.point_plane - p_touch))
    assert np.mean(errors) < 0.0015 and max(errors) < 0.003
    only_down = fit_descent(ranged(p_touch, [t - 0.2 for t in burst(0.0, n=7)]), R, G)
    assert not only_down.found and "does not reach the plane" in only_down.reason
    assert not fit_descent(ranged(p_touch, [0.0])[:1], R, G).found


# --------------------------------------------------------------------------------------------- from images
def test_detect_impact_on_drawn_frames(plate, cal):
    """The whole image path: reference, six drawn frames round the touch (the first ~0.35 m up, beyond the
    watched square's own image), the track, the fit, the world point, the detection's fields."""
    p_touch = np.array([-0.1, 0.08])
    ref = render(plate)
    times = burst(0.007)
    frames = [Frame(t=2.0 + t, color=render(plate, [flight(p_touch, V_IN, HOP, t)]), index=i)
              for i, t in enumerate(times)]
    poly = watch_volume_px(cal, DEFAULT_LAYOUT.watch_half_size, 0.5)
    assert cv2.pointPolygonTest(poly.astype(np.float32), tuple(project(flight(p_touch, V_IN, HOP, times[0]))),
                                False) > 0
    det = detect_impact(ref, frames, cal, object_radius=R, target=TARGET)
    assert det.found, det.reason
    assert det.method == "impact" and len(det.impact["track"]) == 6
    err = np.linalg.norm(det.point_plane - p_touch)
    assert err < 0.002, err
    assert np.allclose(det.point_world, TARGET.position + [*p_touch, 0.0], atol=0.002)
    assert det.hit and abs(det.t - 2.0) < 1e-3 and 0 < det.confidence <= 1
    d = det.to_dict()
    assert d["method"] == "impact" and d["impact"]["before"] == 3 and d["impact"]["source"] == "colour"
    # a depth stream with nothing in it where the ball is: the colour fit all the same
    holes = [Frame(t=f.t, color=f.color, depth=np.zeros((H, W), np.uint16), index=f.index) for f in frames]
    again = detect_impact(ref, holes, cal, object_radius=R, target=TARGET)
    assert again.found and again.impact["source"] == "colour"
    assert np.allclose(again.point_plane, det.point_plane, atol=1e-9)
    # nothing in the frames: no touch-down, said so
    none = detect_impact(ref, [Frame(t=2.0 + t, color=ref, index=i) for i, t in enumerate(times)], cal,
                         object_radius=R, target=TARGET)
    assert not none.found and "no touch-down seen" in none.reason and "in 0 frame(s)" in none.reason


# --------------------------------------------------------------------------------------------- the rig's burst
def test_burst_settings_are_checked_with_clear_errors():
    from pydantic import ValidationError
    from drivers.camera.config import CameraConfig
    from throwctl.perception.capture import burst_times
    c = CameraConfig()
    assert c.burst_frames == 7 and c.burst_rate == 30.0 and CameraConfig(fps=15).burst_rate == 15.0
    assert CameraConfig(burst_frames=0).burst_frames == 0                   # no burst: the resting place
    for kw, why in [({"burst_frames": 4}, "too few for a touch-down"),
                    ({"burst_fps": 60}, "5, 15 or 30 fps, not 60"),
                    ({"fps": 15, "burst_fps": 30}, "faster than the camera runs")]:
        with pytest.raises(ValidationError, match=why):
            CameraConfig(**kw)
    assert CameraConfig(type="camera.uvc", burst_fps=120).burst_rate == 120.0
    times = burst_times(2.0, 7, 30.0)
    assert times[3] == pytest.approx(2.0) and np.allclose(np.diff(times), 1 / 30)
    assert burst_times(2.0, 6, 30.0)[:3] == pytest.approx([2.0 - 2.5 / 30, 2.0 - 1.5 / 30, 2.0 - 0.5 / 30])


def test_capture_burst_waits_for_each_frame_and_skips_those_already_past():
    from throwctl.perception.capture import capture_burst

    class Clock:
        t = 1.00

    class Camera:
        def capture(self):
            return Frame(t=Clock.t, color=np.zeros((2, 2, 3), np.uint8))

    waited = []

    def wait(s):
        waited.append(s)
        Clock.t += s

    frames = capture_burst(Camera(), wait, lambda: Clock.t, [0.95, 1.0, 1.05, 1.10])
    assert [f.t for f in frames] == pytest.approx([1.0, 1.05, 1.10]) and waited == pytest.approx([0.05, 0.05])
