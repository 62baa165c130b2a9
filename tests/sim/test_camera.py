"""The landing camera on the simulated cell (real MuJoCo rendering, headless EGL): intrinsics and pose, depth,
marker calibration, landing accuracy against the ground truth over floor bins and the wall board, lighting
changes, the video-file backend, the Kinect backend's install error, and one session-style throw.

Renders are the cost here (~0.1 s a 720p frame): one reference per target placement, two frames per landing."""
import json
import math
import sys
import types

import cv2
import numpy as np
import pytest

from drivers.base import BackendUnavailable
from drivers.base import Frame, Intrinsics
from drivers.camera.markers import DEFAULT_LAYOUT
from drivers.camera.uvc import EndOfStream, UVCCamera
from drivers.camera.config import CameraConfig
from drivers.registry import Context, open_devices
from drivers.sim.camera import OverlayBox, SimCamera
from throwctl.app.calibrate_camera import load_record, run_calibration
from throwctl.perception.calibration import CalibrationError, calibrate
from throwctl.perception.capture import observe_landing, waiting_on
from throwctl.perception.landing import TargetPlane, detect_landing, detect_landing_for_throw, plane_axes
from throwctl.rig import load_rig

R_BALL = load_rig().projectile.radius_m
FLOOR = (0.0, 0.0, 1.0)
BOARD = (-1.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def cell():
    rig = load_rig()
    dev = open_devices(rig.device_set())
    cam = SimCamera(dev.truth)
    yield dev.truth, cam
    cam.disconnect()
    dev.close()


def place(world, position, normal, sticky=False, radius=0.15):
    world.set_target(position, normal, radius, sticky)
    return TargetPlane(np.asarray(position, float), np.asarray(normal, float) / np.linalg.norm(normal), radius)


def launch(world, position, velocity=(0.0, 0.0, 0.0)):
    world.launch_projectile(position, velocity)
    assert not world.holding


def land(world, target: TargetPlane, xy):
    """Put the ball on the target at plane point xy: dropped 2 cm onto a floor bin, thrown at a board (sticks)."""
    rot = plane_axes(target.normal)
    p = target.position + rot[:, :2] @ np.asarray(xy, float)
    if target.normal[2] > 0.9:
        launch(world, p + target.normal * (R_BALL + 0.02))
        settle = 0.35
    else:
        launch(world, p + target.normal * 0.25 + rot[:, 0] * 0.03, -2.5 * target.normal)
        settle = 0.1
    t_end = world.time + 1.0
    while world.landing is None and world.time < t_end:
        world.step_until(world.time + 0.01)
    assert world.landing is not None, "the ball did not land"
    world.step_until(world.time + settle)
    return world.landing.point.copy()


def two_frames(world, cam, gap=0.05):
    f1 = cam.capture()
    world.step_until(world.time + gap)
    return [f1, cam.capture()]


# --------------------------------------------------------------------------------------------- camera model
def test_intrinsics_pose_and_depth_agree_with_the_scene(cell):
    world, cam = cell
    tp = place(world, (1.7, 0.0, 0.0), FLOOR)
    f = cam.capture()
    k = cam.intrinsics
    assert (k.width, k.height) == (1280, 720) and k.fx == pytest.approx(360 / math.tan(math.radians(22.5)))
    assert f.color.shape == (720, 1280, 3) and f.color.dtype == np.uint8
    assert f.depth.shape == (720, 1280) and f.depth.dtype == np.uint16
    assert f.t == pytest.approx(world.time)
    # the camera looks at the target centre: it projects onto the principal point
    pc = f.pose.to_camera(tp.position)
    uv = k.matrix @ pc
    assert np.allclose(uv[:2] / uv[2], (k.cx, k.cy), atol=1e-6) and pc[2] > 1.0
    # OpenCV axes: +y of the image is down, i.e. away from the target's +x (image up = target +x)
    down = f.pose.rotation[:, 1]
    assert down @ plane_axes(tp.normal)[:, 0] < -0.7
    # depth = z along the optical axis of the plate's top (marker skin 0.4 mm up), from the pose
    for u, v in ((500, 300), (700, 500), (900, 200)):
        ray = f.pose.rotation @ np.linalg.solve(k.matrix, [u, v, 1.0])
        c = f.pose.translation
        s = (0.0004 - c[2]) / ray[2]
        z = (f.pose.to_camera(c + s * ray))[2]
        assert abs(int(f.depth[v, u]) - z * 1000) <= 2.0, (u, v)


def test_camera_follows_the_target_and_sees_a_wall_board(cell):
    world, cam = cell
    for pos, n in (((1.2, 0.0, 0.0), FLOOR), ((1.905, -1.1, 0.0), FLOOR), ((1.7, 0.3, 0.9), BOARD)):
        place(world, pos, n)
        pose = cam.pose()
        assert abs(np.linalg.norm(pose.translation - pos) - math.hypot(1.0, 1.2)) < 1e-9
        assert pose.translation[2] > 0.2                 # above the floor, in front of the board
        assert np.allclose(pose.to_camera(pos)[:2], 0.0, atol=1e-9)


# --------------------------------------------------------------------------------------------- calibration
FAR_LEFT_BIN = (2.2 * math.cos(math.radians(30)), 2.2 * math.sin(math.radians(30)), 0.0)


@pytest.mark.parametrize("position, normal", [((1.2, 0.0, 0.0), FLOOR), (FAR_LEFT_BIN, FLOOR),
                                              ((1.7, 0.0, 0.75), BOARD)])
def test_calibration_finds_the_markers_under_a_pixel(cell, position, normal):
    world, cam = cell
    tp = place(world, position, normal)
    f = cam.capture()
    cal = calibrate(f, cam.intrinsics, DEFAULT_LAYOUT)
    assert cal.ids == (0, 1, 2, 3)
    assert cal.reprojection_rms_px < 1.0 and cal.reprojection_max_px < 1.5
    wt = cal.world_from_target
    assert np.linalg.norm(wt[:3, 3] - tp.position) < 2e-3              # the board is where the world put it
    assert wt[:3, 2] @ tp.normal > 0.99999
    print(f"\ncalibration at {position}: RMS {cal.reprojection_rms_px:.3f} px, max {cal.reprojection_max_px:.3f} px, "
          f"target origin off by {1000 * np.linalg.norm(wt[:3, 3] - tp.position):.2f} mm")


def test_calibration_fails_clearly_when_markers_are_covered_or_out_of_view(cell):
    world, cam = cell
    tp = place(world, (1.7, 0.0, 0.0), FLOOR)
    rot = plane_axes(tp.normal)
    boxes = []
    for i in (0, 1):           # a box over each of two markers
        c = DEFAULT_LAYOUT.marker(i).centre
        boxes.append(OverlayBox(position=tuple(tp.position + rot @ np.array([c[0], c[1], 0.03])),
                                half_size=(0.12, 0.12, 0.03), rotation=tuple(rot.ravel())))
    cam.overlays[:] = boxes
    try:
        f = cam.capture()
    finally:
        cam.overlays.clear()
    with pytest.raises(CalibrationError) as e:
        calibrate(f, cam.intrinsics, DEFAULT_LAYOUT)
    assert "ids seen [2, 3]" in str(e.value) and "missing [0, 1]" in str(e.value)
    # the camera turned away from the target: nothing in view
    m = world.model
    cid = cam.camera_id
    saved = m.cam_quat[cid].copy()
    try:
        m.cam_quat[cid] = (0.0, 1.0, 0.0, 0.0)          # half a turn: looking away from the plate
        f = cam.capture()
    finally:
        m.cam_quat[cid] = saved
    with pytest.raises(CalibrationError, match=r"sees 0: ids seen \[\], missing \[0, 1, 2, 3\]"):
        calibrate(f, cam.intrinsics, DEFAULT_LAYOUT)
    # and the throw-level call turns it into a not-found landing with that reason
    det, cal = detect_landing_for_throw(cam, f, [f, f], None, tp, R_BALL)
    assert not det.found and "calibration failed" in det.reason and cal is None


def test_run_calibration_writes_a_hashed_record(cell, tmp_path):
    world, cam = cell
    place(world, (1.7, 0.0, 0.75), BOARD)
    out = run_calibration(cam, frames=1, records_dir=tmp_path / "records", rig="sim-ur5e")
    json.dumps(out)                                       # JSON-ready
    assert out["ok"] and out["ids"] == [0, 1, 2, 3] and out["reprojection_rms_px"] < 1.0
    rec = load_record(out["record"])
    assert out["sha256"][:12] in out["record"]
    assert np.allclose(rec.camera_centre, out["camera_centre_target_m"], atol=1e-4)


# --------------------------------------------------------------------------------------------- accuracy
PLACEMENTS = [
    ((1.2, 0.0, 0.0), FLOOR, False, 5),
    ((1.7, 0.5, 0.0), FLOOR, False, 5),
    ((2.2 * math.cos(math.radians(-30)), 2.2 * math.sin(math.radians(-30)), 0.0), FLOOR, False, 4),
    ((1.7, 0.0, 0.75), BOARD, True, 5),
    ((1.7, -0.3, 0.9), BOARD, True, 5),
]


def test_camera_landing_matches_truth_over_floor_bins_and_the_board(cell):
    """24 landings (14 on floor bins, 10 on the board, inside and outside the 15 cm disc): mean ≤ 5 mm, max ≤ 15 mm,
    no missed detection, hit/miss as the truth says."""
    world, cam = cell
    rng = np.random.default_rng(7)
    errors, misses, wrong_hit, rows = [], 0, 0, []
    for position, normal, sticky, n in PLACEMENTS:
        tp = place(world, position, normal, sticky)
        world.attach_projectile()                        # the ball in the gripper, out of view
        ref = cam.capture()
        cal = calibrate(ref, cam.intrinsics, DEFAULT_LAYOUT)
        for _ in range(n):
            r, a = 0.3 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            truth = land(world, tp, (r * math.cos(a), r * math.sin(a)))
            det = detect_landing(ref, two_frames(world, cam), cal, object_radius=R_BALL, target=tp)
            if not det.found:
                misses += 1
                rows.append((position, None, det.reason))
                continue
            err = float(np.linalg.norm(det.point_world - truth))
            errors.append(err)
            d_truth = float(np.linalg.norm((truth - tp.position) - ((truth - tp.position) @ tp.normal) * tp.normal))
            if abs(d_truth - tp.radius) > 0.005 and det.hit != (d_truth <= tp.radius):
                wrong_hit += 1
            rows.append((position, err, det.confidence))
    e = np.array(errors)
    print(f"\ncamera vs truth over {len(rows)} landings: mean {1000 * e.mean():.2f} mm, max {1000 * e.max():.2f} mm, "
          f"missed {misses}, wrong hit/miss {wrong_hit}")
    assert len(rows) >= 20
    assert misses == 0, [r for r in rows if r[1] is None]
    assert e.mean() <= 0.005 and e.max() <= 0.015
    assert wrong_hit == 0


def test_lighting_change_is_not_a_landing_and_does_not_move_one(cell):
    world, cam = cell
    tp = place(world, (1.45, 0.2, 0.0), FLOOR)
    world.attach_projectile()
    ref = cam.capture()
    cal = calibrate(ref, cam.intrinsics, DEFAULT_LAYOUT)
    m = world.model
    saved = (m.light_diffuse.copy(), m.vis.headlight.diffuse.copy(), m.vis.headlight.ambient.copy())
    try:
        m.light_diffuse[:] = saved[0] * np.array([0.55, 0.5, 0.45])      # dimmer and warmer
        m.vis.headlight.diffuse[:] = saved[1] * 0.7
        m.vis.headlight.ambient[:] = saved[2] * 1.5
        det = detect_landing(ref, two_frames(world, cam), cal, object_radius=R_BALL, target=tp)
        assert not det.found and "no new object" in det.reason
        truth = land(world, tp, (0.05, -0.1))
        det = detect_landing(ref, two_frames(world, cam), cal, object_radius=R_BALL, target=tp)
        assert det.found and np.linalg.norm(det.point_world - truth) < 0.005
    finally:
        m.light_diffuse[:], m.vis.headlight.diffuse[:], m.vis.headlight.ambient[:] = saved


def test_nothing_landed_and_a_ball_beside_the_board(cell):
    world, cam = cell
    tp = place(world, (1.7, 0.0, 0.75), BOARD, sticky=True)
    world.attach_projectile()
    ref = cam.capture()
    cal = calibrate(ref, cam.intrinsics, DEFAULT_LAYOUT)
    det = detect_landing(ref, two_frames(world, cam), cal, object_radius=R_BALL, target=tp)
    assert not det.found and "no new object" in det.reason and det.reward == -10
    truth = land(world, tp, (0.22, -0.18))               # on the plate, outside the 15 cm disc
    det = detect_landing(ref, two_frames(world, cam), cal, object_radius=R_BALL, target=tp)
    assert det.found and not det.hit and det.reward == -10
    assert np.linalg.norm(det.point_world - truth) < 0.005


# --------------------------------------------------------------------------------------------- other backends
def test_uvc_reads_a_video_file_and_gives_the_same_detection(cell, tmp_path):
    world, cam = cell
    tp = place(world, (1.7, -0.3, 0.9), BOARD, sticky=True)
    world.attach_projectile()
    ref = cam.capture()
    land(world, tp, (0.04, 0.07))
    after = two_frames(world, cam) + [cam.capture()]
    direct, _ = detect_landing_for_throw(cam, ref, after, None, tp, R_BALL)
    path = tmp_path / "landing.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (1280, 720))
    assert w.isOpened()
    for f in [ref] + after:
        w.write(f.color)
    w.release()
    with UVCCamera(str(path), intrinsics=cam.intrinsics) as uvc:
        assert not uvc.has_depth and uvc.pose() is None
        frames = [uvc.capture() for _ in range(4)]
        with pytest.raises(EndOfStream):
            uvc.capture()
    assert [f.t for f in frames] == pytest.approx([0.0, 0.05, 0.1, 0.15])
    assert all(f.depth is None and f.color.shape == (720, 1280, 3) for f in frames)
    from_file, cal = detect_landing_for_throw(uvc, frames[0], frames[1:], None, tp, R_BALL)
    assert direct.found and from_file.found and from_file.hit == direct.hit
    assert np.linalg.norm(from_file.point_world - direct.point_world) < 1e-3
    assert cal.reprojection_rms_px < 1.0


def test_kinect_backend_says_how_to_install_it(monkeypatch):
    from drivers.camera import k4a
    monkeypatch.setitem(sys.modules, "pyk4a", None)      # import pyk4a → ImportError, installed or not
    with pytest.raises(BackendUnavailable) as e:
        k4a.K4ACamera()
    assert "pip install pyk4a" in str(e.value) and "libk4a" in str(e.value)


def test_kinect_backend_with_a_stand_in_pyk4a(monkeypatch):
    """The k4a code path against a stand-in module with pyk4a's API (no device here): BGRA → BGR, depth in the
    colour camera, device timestamps, factory intrinsics."""
    from drivers.camera import k4a
    enum = types.SimpleNamespace
    fake = types.ModuleType("pyk4a")
    fake.ColorResolution = enum(RES_720P="720p")
    fake.DepthMode = enum(NFOV_UNBINNED="nfov", OFF="off")
    fake.FPS = enum(FPS_30=30)
    fake.ImageFormat = enum(COLOR_BGRA32="bgra")
    fake.CalibrationType = enum(COLOR="color")
    calls = []

    class Cal:
        def get_camera_matrix(self, kind):
            return np.array([[605.0, 0, 638.0], [0, 604.0, 366.0], [0, 0, 1]])

        def get_distortion_coefficients(self, kind):
            return np.array([0.1, -0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0])

    class Capture:
        def __init__(self, n):
            self.color = np.zeros((720, 1280, 4), np.uint8)
            self.color[..., 0], self.color[..., 2], self.color[..., 3] = 10, 200, 255
            self.transformed_depth = np.full((720, 1280), 1500 + n, np.uint16)
            self.color_timestamp_usec = 1_000_000 + 33_333 * n

    class PyK4A:
        def __init__(self, config, device_id):
            calls.append(("init", config, device_id))
            self.calibration, self.queue, self.n = Cal(), [], 0

        def start(self):
            calls.append("start")

        def stop(self):
            calls.append("stop")

        def get_capture(self, timeout=-1):
            if timeout == 0:
                if not self.queue:
                    raise TimeoutError
                return self.queue.pop(0)
            self.n += 1
            return Capture(self.n)

    fake.Config = lambda **kw: kw
    fake.PyK4A = PyK4A
    monkeypatch.setitem(sys.modules, "pyk4a", fake)
    cam = k4a.open_camera(CameraConfig(type="kinect.k4a"), Context())
    f = cam.capture()
    assert calls[0][1]["color_resolution"] == "720p" and calls[0][1]["synchronized_images_only"]
    assert f.color.shape == (720, 1280, 3) and tuple(f.color[0, 0]) == (10, 0, 200)
    assert f.depth.dtype == np.uint16 and f.depth[0, 0] == 1501 and f.t == pytest.approx(1.033333)
    assert cam.intrinsics.fx == 605.0 and cam.intrinsics.distortion[0] == 0.1 and cam.has_depth
    cam._dev.queue = [Capture(7), Capture(8)]            # queued captures: the newest one is returned
    assert cam.capture().depth[0, 0] == 1508
    cam.disconnect()
    assert calls[-1] == "stop"


def test_registry_factory_shares_the_rigs_world():
    from drivers.sim import camera as simcam
    from drivers.sim.factories import world_of
    context = Context(load_rig().cell())
    world = world_of(context)
    cam = simcam.open_camera(CameraConfig(type="kinect.sim", depth=False), context)
    assert cam.world is world and not cam.has_depth and cam.name == "kinect.sim"
    assert isinstance(cam.intrinsics, Intrinsics)


# --------------------------------------------------------------------------------------------- a real throw
def test_session_throw_at_the_board_scored_by_the_camera(tmp_path):
    """What the session will do: reference frame before the throw (target placed, object in the gripper), throw,
    frames after the landing, detection. On the sticky board the camera agrees with the truth to a millimetre."""
    from throwctl.execute import plane_error, target_from
    from throwctl.session import Session
    rig = load_rig()
    rig = rig.model_copy(update={"target": rig.target.model_copy(update={"sticky": True})})
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        cam = SimCamera(s.devices.truth, depth=False)
        try:
            target = target_from(rig, (1.7, 0.1, 0.8), BOARD)
            s.devices.truth.set_target(target.position, target.normal, target.radius, True)
            ref = cam.capture()
            r = s.throw(target)
            det, cal, frames = observe_landing(cam, waiting_on(s.devices.clock), ref, target, rig.projectile.radius_m)
        finally:
            cam.disconnect()
    assert det.found, det.reason
    assert np.linalg.norm(det.point_world - r.landing_truth) < 0.001      # the camera against the simulation
    assert det.hit == (plane_error(r.landing_truth, target) <= target.radius)
    assert len(frames) == 3 and frames[-1].t - frames[0].t == pytest.approx(0.1, abs=0.003)
    assert isinstance(ref, Frame) and cal.reprojection_rms_px < 1.0
