"""Named sensors: a sensor the rig adds by name ([sensors.NAME]) is opened with the cell, reaches the session's
devices and is named in the recording; the landing camera is the sensor named "camera"."""
import cv2
import numpy as np
import pytest

from throwctl.record.reader import open_session
from throwctl.rig import RigError, load_rig, parse_rig
from throwctl.session import Session


def video(path, frames: int = 5):
    """A short colour video file: what `camera.uvc` opens like a device (recorded data, a test)."""
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for k in range(frames):
        out.write(np.full((240, 320, 3), 40 * k, np.uint8))
    out.release()
    return path


@pytest.mark.timeout(120)
def test_a_sensor_added_by_name_reaches_the_session_and_the_recording(tmp_path):
    clip = video(tmp_path / "probe.avi")
    data = load_rig().model_dump()
    data["sensors"] = {"probe": {"type": "camera.uvc", "device": str(clip), "width": 320, "height": 240}}
    rig = parse_rig(data)
    again = tmp_path / "rig.toml"
    again.write_text(rig.to_toml())
    assert load_rig(again) == rig                        # [sensors.probe] round-trips through the rig file
    with Session(rig, out_dir=tmp_path, verb="test") as s:
        probe = s.devices.sensors["probe"]
        assert probe.kind == "camera" and probe.name == "camera.uvc"
        assert s.devices.camera is s.devices.sensors["camera"] and s.devices.camera.name == "kinect.sim"
        frame = probe.capture()
        assert frame.color.shape == (240, 320, 3)
    log = open_session(s.path)
    assert log.metadata["backends"] == {"arm": "ur5e.sim", "gripper": "gripper.sim", "camera": "kinect.sim",
                                        "sensor.probe": "camera.uvc"}
    assert "[sensors.probe]" in log.attachments["rig.toml"].decode()


def test_a_sensor_s_section_is_checked_like_any_device_s():
    with pytest.raises(RigError, match=r"sensors.probe.type: must be one of 'none', 'kinect.sim', 'kinect.k4a', "
                                       r"'camera.uvc', 'gelsight.uvc' or 'gelsight.sim' \(got 'gelsight.mini'\)"):
        parse_rig({"sensors": {"probe": {"type": "gelsight.mini"}}})
    with pytest.raises(RigError, match=r"sensors.probe.widht: unknown key"):
        parse_rig({"sensors": {"probe": {"type": "camera.uvc", "widht": 3}}})
    with pytest.raises(RigError, match=r"a sensor's name is lower case letters"):
        parse_rig({"sensors": {"camera": {"type": "camera.uvc"}}})
    with pytest.raises(RigError, match=r"sensors.probe.type 'kinect.sim' needs a simulated arm"):
        parse_rig({"arm": {"type": "ur5e.rtde", "host": "10.0.0.2"}, "gripper": {"type": "gripper.ur_io"},
                   "sensors": {"probe": {"type": "kinect.sim"}}})
