"""Landing detection and marker calibration on synthetic images: a pinhole camera looking at the target plate
(the real marker texture warped by the exact homography), objects drawn where the test puts them."""
import math

import cv2
import numpy as np
import pytest

from synthetic_view import look_at, warp_plate
from drivers.base import Frame, Intrinsics
from drivers.camera.markers import DEFAULT_LAYOUT, plate_texture
from throwctl.app.calibrate_camera import load_record, write_record
from throwctl.perception.calibration import CalibrationError, calibrate, detect_markers
from throwctl.perception.landing import (DetectorParams, LandingDetector, TargetPlane, dartbot_reward,
                                         detect_landing, plane_axes)

W, H = 1280, 720
K = Intrinsics.from_fov(W, H, 45.0)
PPM = 1000                                          # texture pixels per metre for the synthetic plate
BALL_R = 0.033
BALL_BGR = (30, 215, 205)                            # yellow
TARGET = TargetPlane(position=np.array([1.7, 0.0, 0.0]), normal=np.array([0.0, 0.0, 1.0]), radius=0.15)


CAM_C = np.array([0.1, -0.95, 1.25])
ROT, TVEC = look_at(CAM_C)


def project(p):
    pc = ROT @ np.asarray(p, float) + TVEC
    uv = K.matrix @ pc
    return uv[:2] / uv[2], pc[2]


def scene(*, objects=(), shadows=(), gain=(1.0, 1.0, 1.0), gamma=1.0, noise=0.0, seed=0, cover=()):
    """One synthetic frame. objects: (x, y, radius, height, bgr) discs seen at (x, y, height); shadows: (x, y, r,
    factor) uniform dimming of the plate; cover: marker ids painted over; gain/gamma: global lighting."""
    tex = plate_texture(DEFAULT_LAYOUT, PPM).copy()
    n = tex.shape[0]
    cv2.circle(tex, (n // 2, n // 2), int(0.15 * PPM), (40, 40, 215), -1, cv2.LINE_AA)       # the red disc
    for x, y, r, f in shadows:
        m = np.zeros(tex.shape[:2], np.uint8)
        cv2.ellipse(m, (int((x + 0.6) * PPM), int((0.6 - y) * PPM)), (int(r * PPM), int(1.6 * r * PPM)), 30, 0, 360,
                    255, -1)
        tex[m > 0] = (tex[m > 0] * f).astype(np.uint8)
    for i in cover:
        c = DEFAULT_LAYOUT.corners(i)
        x0, y1 = c[:, 0].min() - 0.02, c[:, 1].max() + 0.02
        x1, y0 = c[:, 0].max() + 0.02, c[:, 1].min() - 0.02
        cv2.rectangle(tex, (int((x0 + 0.6) * PPM), int((0.6 - y1) * PPM)),
                      (int((x1 + 0.6) * PPM), int((0.6 - y0) * PPM)), (90, 110, 120), -1)
    # texture pixel → plane → image, rendered at 2× and area-averaged (no aliasing)
    img2 = warp_plate(tex, K, ROT, TVEC, W, H, PPM)
    for x, y, r, z, bgr in objects:
        uv, depth = project([x, y, z])
        rad = K.fx * r / np.linalg.norm(np.array([x, y, z]) - CAM_C)
        cv2.circle(img2, tuple(int(round(v * 16)) for v in (2 * uv + 0.5)), int(round(2 * rad * 16)), bgr, -1,
                   cv2.LINE_AA, shift=4)
    img = cv2.resize(img2, (W, H), interpolation=cv2.INTER_AREA).astype(np.float32)
    img = 255.0 * (img / 255.0) ** gamma * np.asarray(gain, np.float32)
    if noise:
        img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def cal():
    return calibrate(scene(), K, DEFAULT_LAYOUT)


def ball(x, y):
    return (x, y, BALL_R, BALL_R, BALL_BGR)


def detect(cal, ref, after, **kw):
    return detect_landing(ref, after, cal, object_radius=BALL_R, target=TARGET, **kw)


# --------------------------------------------------------------------------------------------- calibration
def test_calibration_recovers_the_synthetic_camera(cal):
    assert cal.ids == (0, 1, 2, 3)
    assert cal.reprojection_rms_px < 0.5 and cal.reprojection_max_px < 1.0
    assert np.allclose(cal.camera_centre, CAM_C, atol=3e-3)
    # the homography puts the plane where it is
    for p in ([0.0, 0.0], [0.3, -0.2], [-0.4, 0.45]):
        uv, _ = project([*p, 0.0])
        assert np.allclose(cal.pixel_to_plane([uv])[0], p, atol=1e-3)


def test_height_correction_moves_the_point_along_the_viewing_ray(cal):
    p = np.array([0.1, 0.2, 0.05])
    uv, _ = project(p)
    assert np.linalg.norm(cal.pixel_to_plane([uv], 0.05)[0] - p[:2]) < 1.5e-3
    assert np.linalg.norm(cal.pixel_to_plane([uv], 0.0)[0] - p[:2]) > 0.02       # uncorrected: cm off


def test_covered_markers_fail_with_the_ids_that_were_seen():
    with pytest.raises(CalibrationError) as e:
        calibrate(scene(cover=(0, 1)), K, DEFAULT_LAYOUT)
    msg = str(e.value)
    assert "ids seen [2, 3]" in msg and "missing [0, 1]" in msg and "covered" in msg
    assert e.value.seen_ids == (2, 3)
    with pytest.raises(CalibrationError, match=r"sees 0: ids seen \[\]"):
        calibrate(np.full((H, W, 3), 128, np.uint8), K, DEFAULT_LAYOUT)
    # one marker covered still calibrates (three are enough)
    assert calibrate(scene(cover=(2,)), K, DEFAULT_LAYOUT).ids == (0, 1, 3)


def test_marker_texture_matches_the_layout_table():
    tex = plate_texture(DEFAULT_LAYOUT, 500)
    found, foreign = detect_markers(cv2.copyMakeBorder(tex, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=(255,) * 3))
    assert sorted(found) == [0, 1, 2, 3] and not foreign
    for i, c in found.items():
        expect = DEFAULT_LAYOUT.corners(i)[:, :2]
        xy = np.c_[(c[:, 0] - 20 + 0.5) / 500 - 0.6, 0.6 - (c[:, 1] - 20 + 0.5) / 500]
        assert np.allclose(xy, expect, atol=2.5e-3), i        # within about a texel


def test_calibration_record_round_trip_and_tamper_check(cal, tmp_path):
    path, digest = write_record(cal, camera="test", rig="unit", records_dir=tmp_path)
    assert digest[:12] in path.name
    back = load_record(path)
    assert np.allclose(back.image_to_plane, cal.image_to_plane) and back.ids == cal.ids
    path.write_text(path.read_text().replace('"rig": "unit"', '"rig": "other"'))
    with pytest.raises(CalibrationError, match="sha256"):
        load_record(path)


# --------------------------------------------------------------------------------------------- landing
def test_no_object_gives_no_landing_with_a_reason(cal):
    ref = scene(noise=2.0, seed=1)
    res = detect(cal, ref, [scene(noise=2.0, seed=2), scene(noise=2.0, seed=3)])
    assert not res.found and "no new object" in res.reason and res.reward == -10 and not res.hit


def test_ball_on_the_board_is_found_where_it_is(cal):
    ref = scene(noise=1.5, seed=1)
    after = [scene(objects=[ball(0.05, -0.08)], noise=1.5, seed=s) for s in (2, 3, 4)]
    res = detect(cal, ref, after)
    assert res.found and res.reason is None
    assert np.linalg.norm(res.point_plane - (0.05, -0.08)) < 2e-3
    assert np.linalg.norm(res.point_world - (TARGET.position + (0.05, -0.08, 0))) < 2e-3
    assert res.hit and res.distance_m == pytest.approx(math.hypot(0.05, 0.08), abs=2e-3)
    assert res.reward == pytest.approx(150 * (1 - res.distance_m / 0.15))
    assert res.confidence > 0.5
    assert np.linalg.norm(res.uncorrected_plane - (0.05, -0.08)) > 0.01      # the height correction mattered


def test_object_outside_the_board_is_a_miss(cal):
    ref = scene()
    res = detect(cal, ref, [scene(objects=[ball(-0.25, 0.2)])] * 2)
    assert res.found and not res.hit and res.reward == -10
    assert res.distance_m == pytest.approx(math.hypot(0.25, 0.2), abs=3e-3)


def test_global_lighting_change_is_not_a_landing(cal):
    ref = scene(noise=1.5, seed=1)
    dim = [scene(gain=(0.62, 0.66, 0.7), gamma=1.15, noise=1.5, seed=s) for s in (2, 3)]
    res = detect(cal, ref, dim)
    assert not res.found and "no new object" in res.reason
    bright = [scene(gain=(1.2, 1.25, 1.3), noise=1.5, seed=s) for s in (4, 5)]
    assert not detect(cal, ref, bright).found
    # and a ball under the changed light is still found, at the right place
    lit = [scene(objects=[ball(0.1, 0.02)], gain=(0.62, 0.66, 0.7), gamma=1.15, noise=1.5, seed=s) for s in (6, 7)]
    res = detect(cal, ref, lit)
    assert res.found and np.linalg.norm(res.point_plane - (0.1, 0.02)) < 2.5e-3


def test_a_shadow_alone_is_not_a_landing(cal):
    ref = scene()
    res = detect(cal, ref, [scene(shadows=[(0.05, 0.0, 0.06, 0.55)])] * 2)
    assert not res.found and "no new object" in res.reason
    # a ball with its shadow next to it: the centre is the ball's, not the blob of ball + shadow
    res = detect(cal, ref, [scene(objects=[ball(0.0, 0.05)], shadows=[(0.0, 0.01, 0.04, 0.6)])] * 2)
    assert res.found and np.linalg.norm(res.point_plane - (0.0, 0.05)) < 2e-3


def test_moving_object_is_not_a_landing_yet(cal):
    ref = scene()
    res = detect(cal, ref, [scene(objects=[ball(0.0, 0.0)]), scene(objects=[ball(0.04, 0.0)])])
    assert not res.found and "still moving" in res.reason
    res = detect(cal, ref, [scene(), scene(objects=[ball(0.04, 0.0)])])            # only in the last frame
    assert not res.found and "still moving" in res.reason
    res = detect(cal, ref, [scene(objects=[ball(0.04, 0.0)]), scene()])            # gone again
    assert not res.found and "gone" in res.reason
    # it stops: the last two frames agree
    res = detect(cal, ref, [scene(objects=[ball(0.0, 0.0)])] + [scene(objects=[ball(0.04, 0.0)])] * 2)
    assert res.found and np.linalg.norm(res.point_plane - (0.04, 0.0)) < 2e-3


def test_one_frame_is_not_enough(cal):
    res = detect(cal, scene(), [scene(objects=[ball(0.0, 0.0)])])
    assert not res.found and "need 2 frames" in res.reason


def test_flat_object_uses_its_own_height(cal):
    """A flat 'bag' (10 cm across, 12 mm thick) on the board, seen through its top face."""
    ref = scene()
    bag = (0.08, 0.06, 0.05, 0.012, (160, 60, 40))                # bluish, top face 12 mm up
    res = detect_landing(ref, [scene(objects=[bag])] * 2, cal, object_radius=0.05, object_height=0.012,
                         target=TARGET)
    assert res.found and np.linalg.norm(res.point_plane - (0.08, 0.06)) < 2e-3


def test_small_unrelated_changes_are_ignored(cal):
    """Speckle (a few pixels) and a big change (a person's arm across the plate) are not the object."""
    ref = scene()
    cur = scene()
    cur[400:403, 600:603] = (0, 255, 0)
    cur[100:500, 500:760] = (40, 120, 200)
    res = detect(cal, ref, [cur, cur])
    assert not res.found


def test_detector_is_fast_enough_on_720p(cal):
    """The budget is 5 ms a frame (p99) on the benchmark; here a loose bound so a busy machine does not fail."""
    import time
    ref = scene()
    frames = [scene(objects=[ball(0.02, 0.03)])] * 5
    det = LandingDetector(ref, cal, object_radius=BALL_R)
    t0 = time.perf_counter()
    for f in frames:
        det.observe(f)
    per_frame = (time.perf_counter() - t0) / len(frames)
    assert det.decide(TARGET).found
    assert per_frame < 0.03


def test_frame_objects_and_params_are_accepted(cal):
    ref = Frame(t=0.0, color=scene())
    after = [Frame(t=0.1 * k, color=scene(objects=[ball(0.0, -0.1)])) for k in (1, 2)]
    res = detect_landing(ref, after, cal, object_radius=BALL_R, target=TARGET, params=DetectorParams(scale=1))
    assert res.found and res.t == pytest.approx(0.2) and res.frames == 2
    d = res.to_dict()
    assert d["found"] and len(d["point_world"]) == 3


# --------------------------------------------------------------------------------------------- scoring, frames
def test_dartbot_reward():
    assert dartbot_reward(0.0) == 150
    assert dartbot_reward(0.075) == pytest.approx(75)
    assert dartbot_reward(0.15) == pytest.approx(0)
    assert dartbot_reward(0.1501) == -10 and dartbot_reward(None) == -10
    assert dartbot_reward(0.1, radius_m=0.2) == pytest.approx(75)


@pytest.mark.parametrize("normal", [(0, 0, 1), (-1, 0, 0), (0, 1, 0), (0.3, -0.2, 0.9), (0, 0, -1)])
def test_plane_axes_are_the_cells_target_axes(normal):
    from drivers.sim.models.cell import quat_z_to
    w, x, y, z = quat_z_to(normal)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(plane_axes(normal), r, atol=1e-12)
    n = np.asarray(normal, float)
    assert np.allclose(plane_axes(normal)[:, 2], n / np.linalg.norm(n))


def test_image_messages_round_trip_as_foxglove_compressed_images(cal):
    import json

    from throwctl.perception import messages as M
    frame = Frame(t=12.345678, color=scene(objects=[ball(0.0, 0.0)]), index=7)
    msg = M.image_message(frame, throw=3, role="after")
    assert msg["format"] == "jpeg" and msg["data"][:2] == b"\xff\xd8"      # a JPEG stream
    assert msg["t"] == frame.t and msg["throw"] == 3 and msg["index"] == 7
    img = M.decode_image(msg)
    assert img.shape == frame.color.shape and np.abs(img.astype(int) - frame.color).mean() < 3
    from throwctl.record.topics import TOPICS
    assert {M.IMAGE_TOPIC, M.CALIBRATION_TOPIC, M.DETECTION_TOPIC} <= set(TOPICS)
    assert TOPICS[M.IMAGE_TOPIC][0] == "foxglove.CompressedImage"
    assert set(TOPICS[M.IMAGE_TOPIC][1]["required"]) <= set(msg)
    res = detect_landing(Frame(t=0.0, color=scene()), [frame, frame], cal, object_radius=BALL_R, target=TARGET)
    json.dumps({"t": 0.2, "throw": 3, "detection": res.to_dict()})


def test_an_object_that_left_is_not_a_landing(cal):
    """The reference still shows the last throw's ball; it has been picked up since: its difference blob is a
    removal, not a landing. A new ball elsewhere at the same time is still found."""
    ref = scene(objects=[ball(-0.1, 0.1)])
    res = detect(cal, ref, [scene()] * 2)
    assert not res.found and "has gone" in res.reason
    res = detect(cal, ref, [scene(objects=[ball(0.1, -0.05)])] * 2)
    assert res.found and np.linalg.norm(res.point_plane - (0.1, -0.05)) < 2e-3 and res.candidates == 1
