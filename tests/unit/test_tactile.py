"""throwctl.perception.tactile on GelSight frames drawn by drivers.gelsight.render (the simulated sensor's
frame; noise and 8-bit rounding included): detection, tracking and the features, against the true markers."""
import numpy as np
import pytest

from drivers.gelsight.render import PITCH_PX, marker_grid, render
from throwctl.perception.tactile import detect, features, grid_order, track

TRUE = marker_grid()
CENTRE = np.array([160.0, 120.0])


def reference(seed=0):
    return grid_order(detect(render(TRUE, seed=seed)), 7, 9)


def field(shear=(0.0, 0.0), twist=0.0, press=0.0, at=(180.0, 110.0), spread=30.0):
    """Marker positions under a shear (px), a twist about the frame centre (rad, image coordinates) and a press
    at `at` that pushes markers outwards by up to `press` px."""
    c, s = np.cos(twist), np.sin(twist)
    moved = CENTRE + (TRUE - CENTRE) @ np.array([[c, -s], [s, c]]).T + np.asarray(shear)
    k = TRUE - np.asarray(at)
    r = np.linalg.norm(k, axis=1, keepdims=True)
    return moved + press * k / np.maximum(r, 1e-9) * (r / spread) * np.exp(0.5 - 0.5 * (r / spread) ** 2)


def test_every_marker_is_found_at_sub_pixel_precision_on_unloaded_frames():
    errors = []
    for seed in range(5):
        points = detect(render(TRUE, seed=seed))
        assert len(points) == 63
        errors.append(np.linalg.norm(grid_order(points, 7, 9) - TRUE, axis=1))
    e = np.concatenate(errors)
    assert e.mean() <= 0.1 and e.max() <= 0.5, (e.mean(), e.max())


def test_a_centre_is_steady_to_two_hundredths_of_a_pixel_wherever_the_marker_sits_on_its_pixel():
    """Over 30 noisy frames of markers at random sub-pixel positions (and at the frame's edge), each coordinate's
    error: the refinement's window takes no pixel in or out at a threshold, so the noise stays ≲ 0.016 px (the
    blob's own weighted mean alone: ~0.03 px) and unbiased."""
    rng = np.random.default_rng(3)
    errors = []
    for seed in range(30):
        truth = TRUE + rng.uniform(-0.5, 0.5, TRUE.shape)
        errors.append(track(truth, detect(render(truth, seed=seed)), PITCH_PX / 2) - truth)
    e = np.concatenate(errors)
    assert np.isfinite(e).all()
    assert e.std() <= 0.02 and np.abs(e.mean(axis=0)).max() <= 0.003, (e.std(), e.mean(axis=0))
    edge = np.array([[3.0, 60.0], [316.5, 120.2], [150.0, 2.5], [40.0, 237.0]])    # windows that would leave
    found = detect(render(edge, seed=1))
    assert len(found) == 4 and np.isfinite(found).all()


def test_a_sheared_twisted_pressed_gel_is_tracked_and_its_features_follow():
    ref = reference()
    truth = field(shear=(1.5, -0.8), twist=0.02, press=3.0)
    now = track(ref, detect(render(truth, seed=7)), PITCH_PX / 2)
    e = np.linalg.norm(now - truth, axis=1)
    assert np.isfinite(now).all() and e.mean() <= 0.1 and e.max() <= 0.5, (e.mean(), e.max())
    f = features(ref, now - ref)
    true_mag = np.sort(np.linalg.norm(truth - TRUE, axis=1))[-10:]
    assert np.all(np.diff(f.top) >= 0) and f.top == pytest.approx(true_mag, abs=0.2)
    assert f.shear == pytest.approx((truth - TRUE).mean(axis=0), abs=0.05)
    assert f.twist_rad == pytest.approx(-0.02, abs=2e-3)      # image y down: clockwise on screen, so negative


def test_the_contact_centroid_is_where_the_gel_is_pressed():
    ref = reference()
    for at in ((180.0, 110.0), (110.0, 150.0)):
        now = track(ref, detect(render(field(press=3.0, at=at), seed=3)), PITCH_PX / 2)
        f = features(ref, now - ref)
        assert np.linalg.norm(f.centroid - at) < 8.0, (f.centroid, at)
        assert abs(f.twist_rad) < 2e-3 and np.linalg.norm(f.shear) < 0.2


def test_the_features_grow_with_the_shear():
    ref = reference()
    tops = [features(ref, track(ref, detect(render(field(shear=(s, 0.0)), seed=1)), PITCH_PX / 2) - ref).top
            for s in (0.5, 1.0, 2.0, 4.0)]
    assert all(np.all(b > a) for a, b in zip(tops, tops[1:]))


def test_a_marker_pushed_off_the_gel_is_missing_not_guessed():
    ref = reference()
    truth = TRUE.copy()
    truth[0] = (np.nan, np.nan)                                # gone from the frame
    now = track(ref, detect(render(truth, seed=2)), PITCH_PX / 2)
    assert np.isnan(now[0]).all() and np.isfinite(now[1:]).all()
    f = features(ref, now - ref)
    assert np.isfinite(f.top).all() and f.top.max() < 0.5


def test_a_reference_frame_without_every_marker_is_refused():
    truth = TRUE.copy()
    truth[5] = (np.nan, np.nan)
    with pytest.raises(ValueError, match="62 markers, the gel has 7 × 9 = 63"):
        grid_order(detect(render(truth)), 7, 9)
