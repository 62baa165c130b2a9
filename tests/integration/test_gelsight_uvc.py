"""`gelsight.uvc` through OpenCV: finding the Mini among the video devices (on a sysfs-like tree built here: the
USB device itself cannot exist on this machine), and a recorded video of simulated sensor frames read through
the driver giving the features the frames themselves give, within the JPEG noise."""
import os

import cv2
import numpy as np
import pytest

from drivers.base import DeviceError, Tactile
from drivers.gelsight.render import PITCH_PX, marker_grid, render
from drivers.gelsight.uvc import GelSightUvc, find_device
from drivers.registry import open_devices
from throwctl.perception.tactile import detect, features, grid_order, track
from throwctl.rig import Rig

TRUE = marker_grid()


def _node(sysfs, index, name, usb):
    """/sys/class/video4linux/videoN as Linux lays it out: name, and device → the USB interface under its
    device, which holds idVendor / idProduct."""
    dev = sysfs / "devices" / f"usb-{index}" / "1-1"
    (dev / "1-1:1.0").mkdir(parents=True)
    (dev / "idVendor").write_text(usb[0] + "\n")
    (dev / "idProduct").write_text(usb[1] + "\n")
    node = sysfs / "class" / f"video{index}"
    node.mkdir(parents=True)
    (node / "name").write_text(name + "\n")
    os.symlink(dev / "1-1:1.0", node / "device")


def test_the_mini_is_found_by_usb_id_first_node_first(tmp_path):
    _node(tmp_path, 0, "Integrated Camera: Integrated C", ("04f2", "b6dd"))
    _node(tmp_path, 3, "GelSight Mini R0B 2BNN-VFRV: Ge", ("0c45", "636d"))
    _node(tmp_path, 2, "GelSight Mini R0B 2BNN-VFRV: Ge", ("0c45", "636d"))
    assert find_device(tmp_path / "class") == "/dev/video2"


def test_no_mini_is_one_line_naming_what_was_looked_for_and_seen(tmp_path):
    _node(tmp_path, 0, "Integrated Camera", ("04f2", "b6dd"))
    with pytest.raises(DeviceError) as e:
        find_device(tmp_path / "class")
    msg = str(e.value)
    assert "\n" not in msg and "0c45:636d" in msg and "video0 'Integrated Camera' (04f2:b6dd)" in msg
    with pytest.raises(DeviceError, match="neither /dev/videoN nor a video file"):
        GelSightUvc("nowhere.avi").connect()


def _fields(n=8, seed=0):
    rng = np.random.default_rng(seed)
    out = [TRUE]                                        # first the unloaded gel: the reference
    for _ in range(n):
        tw = rng.uniform(-0.03, 0.03)
        c, s = np.cos(tw), np.sin(tw)
        out.append(np.array([160.0, 120.0]) + (TRUE - [160.0, 120.0]) @ np.array([[c, -s], [s, c]]).T
                   + rng.uniform(-2, 2, 2))
    return out


def _raw(processed):
    """A camera frame whose inner 70 % (15 % of each border cut) is the processed frame, scaled up as the
    camera's pixels are finer; the border is the housing, dark."""
    raw = np.full((480, 640, 3), 30, np.uint8)
    raw[72:408, 96:544] = cv2.resize(processed, (448, 336), interpolation=cv2.INTER_CUBIC)
    return raw


def test_a_video_of_simulated_frames_read_through_the_driver_gives_their_features(tmp_path):
    frames = [render(f, seed=i) for i, f in enumerate(_fields())]
    path = tmp_path / "gelsight.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (640, 480))
    for f in frames:
        writer.write(_raw(f))
    writer.release()

    rig = Rig.model_validate({"camera": {"type": "none"},
                              "sensors": {"gel": {"type": "gelsight.uvc", "device": str(path)}}})
    devices = open_devices(rig.device_set())
    try:
        gel = devices.sensors["gel"]
        assert isinstance(gel, Tactile) and gel.kind == "tactile"
        assert devices.backends["sensor.gel"] == "gelsight.uvc"
        read = [gel.reference()] + [gel.capture() for _ in frames[1:]]
    finally:
        devices.close()
    assert [f.color.shape for f in read] == [(240, 320, 3)] * len(frames)
    assert [f.t for f in read] == pytest.approx([i / 25.0 for i in range(len(frames))])

    def tops(images):
        ref = grid_order(detect(images[0]), 7, 9)
        return np.array([features(ref, track(ref, detect(im), PITCH_PX / 2) - ref).top for im in images[1:]])

    direct, through = tops(frames), tops([f.color for f in read])
    diff = np.abs(direct - through)
    print(f"\nten largest displacements, the frames vs the video through gelsight.uvc: |difference| mean "
          f"{diff.mean():.3f} px, max {diff.max():.3f} px (displacements up to {direct.max():.2f} px)")
    assert diff.mean() < 0.08 and diff.max() < 0.25
