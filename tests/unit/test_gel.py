"""drivers.gelsight.gel, the simulated gel's marker model, and what the tactile pipeline reads back from frames
drawn with it (render → detect → track → features)."""
import numpy as np
import pytest

from drivers.gelsight.gel import Contact, displacement
from drivers.gelsight.render import PITCH_PX, marker_grid, render
from throwctl.perception.tactile import detect, features, grid_order, track

MARKERS = marker_grid()
REF = grid_order(detect(render(MARKERS, seed=0)), 7, 9)


def seen(contacts, seed=4):
    now = track(REF, detect(render(MARKERS + displacement(MARKERS, contacts), seed=seed)), PITCH_PX / 2)
    return features(REF, now - REF)


def test_the_parts_add_and_scale_linearly():
    a = Contact((150.0, 110.0), 1.0, (0.2, -0.1), 0.004)
    b = Contact((200.0, 140.0), 0.5)
    both = displacement(MARKERS, [a, b])
    assert both == pytest.approx(displacement(MARKERS, [a]) + displacement(MARKERS, [b]), abs=1e-12)
    doubled = Contact(a.centre, 2.0, (0.4, -0.2), 0.008)
    assert displacement(MARKERS, [doubled]) == pytest.approx(2 * displacement(MARKERS, [a]), abs=1e-12)
    with pytest.raises(ValueError, match="pulls nothing"):
        displacement(MARKERS, [Contact((0.0, 0.0), -1.0)])


@pytest.mark.parametrize("at", [(160.0, 120.0), (110.0, 90.0), (215.0, 150.0)])
def test_a_press_dilates_about_its_centre_and_the_centroid_finds_it(at):
    d = displacement(MARKERS, [Contact(at, 2.0)])
    k = MARKERS - at
    assert np.all(np.einsum("ij,ij->i", d, k) >= -1e-12)            # outwards everywhere
    f = seen([Contact(at, 2.0)])
    assert np.linalg.norm(f.centroid - at) < 10.0, f.centroid     # a third of a pitch (pulled in near the edge)
    assert abs(f.twist_rad) < 1e-3


def test_a_shear_is_read_as_shear_and_grows_the_features():
    f = seen([Contact((160.0, 120.0), 0.5, (0.3, -0.2))])
    assert f.shear[0] > 0 > f.shear[1] and abs(f.shear[0] / f.shear[1] + 1.5) < 0.2   # its direction
    tops = [seen([Contact((160.0, 120.0), 0.5, (s, 0.0))]).top for s in (0.1, 0.2, 0.4, 0.8)]
    assert all(np.all(b > a) for a, b in zip(tops, tops[1:]))


def test_a_positive_torque_turns_the_markers_clockwise_on_the_frame():
    f = seen([Contact((160.0, 120.0), 0.2, torque_nm=0.02)])
    assert f.twist_rad < -5e-4 and np.linalg.norm(f.shear) < 0.05
