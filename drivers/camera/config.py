"""The landing camera's rig section, for every camera backend (`kinect.sim`, `kinect.k4a`, `camera.uvc`, or
`none`). Pydantic only: importing this costs no SDK."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, StrictBool, model_validator

from drivers.config import SensorConfig

MIN_BURST_FRAMES = 5              # a touch-down fit's least: two frames either side of the touch and one to spare
KINECT_FPS = (5.0, 15.0, 30.0)    # the Azure Kinect's colour frame rates
DEFAULT_BURST_FPS = 30.0


class CameraConfig(SensorConfig):
    """A colour (and depth) camera; the target carries the ArUco layout of drivers.camera.markers."""

    type: Literal["none", "kinect.sim", "kinect.k4a", "camera.uvc"] = "kinect.sim"
    device: str = Field("0", description="camera.uvc: index, /dev/videoN, video file or URL; kinect.k4a: index")
    width: int = Field(1280, ge=64, le=4096)
    height: int = Field(720, ge=48, le=3072)
    fps: float = Field(0.0, ge=0.0, le=240.0, description="0 = the device's default")
    depth: StrictBool = Field(True, description="capture depth too (kinect.*)")
    fovy_deg: float = Field(45.0, gt=1.0, lt=179.0, description="camera.uvc without fx_px: nominal field of view")
    fx_px: float = Field(0.0, ge=0.0, description="camera.uvc intrinsics, px (0 = nominal from fovy_deg)")
    fy_px: float = Field(0.0, ge=0.0)
    cx_px: float = Field(0.0, ge=0.0)
    cy_px: float = Field(0.0, ge=0.0)
    distortion: tuple[float, ...] = Field((0.0, 0.0, 0.0, 0.0, 0.0), description="OpenCV k1 k2 p1 p2 k3")
    frames_after: int = Field(3, ge=2, le=10, description="frames captured after landing")
    frame_gap_s: float = Field(0.05, gt=0.0, le=1.0)
    settle_s: float = Field(0.1, ge=0.0, le=3.0, description="after touch-down (sim) / predicted landing")
    jpeg_quality: int = Field(90, ge=10, le=100)
    burst_frames: int = Field(7, ge=0, le=30, description="on a target that does not hold what lands on it: frames "
                              "round the predicted touch-down, for where it touched (0: none, where it came to rest)")
    burst_fps: float = Field(0.0, ge=0.0, le=240.0, description="the burst's frame rate (0: the camera's own, fps, "
                             "or 30 when that is 0; kinect.*: 5, 15 or 30)")

    @model_validator(mode="after")
    def _burst_the_camera_can_take(self):
        if 0 < self.burst_frames < MIN_BURST_FRAMES:
            raise ValueError(f"burst_frames: {self.burst_frames} is too few for a touch-down (two frames coming "
                             f"down, two moving on and one more: at least {MIN_BURST_FRAMES}), or 0 for none")
        if self.type.startswith("kinect.") and self.burst_fps and self.burst_fps not in KINECT_FPS:
            raise ValueError(f"burst_fps: an Azure Kinect's colour camera runs at 5, 15 or 30 fps, not "
                             f"{self.burst_fps:g}")
        if self.fps and self.burst_fps > self.fps:
            raise ValueError(f"burst_fps: {self.burst_fps:g} is faster than the camera runs (fps = {self.fps:g})")
        return self

    @property
    def burst_rate(self) -> float:
        """The burst's frames per second."""
        return self.burst_fps or self.fps or DEFAULT_BURST_FPS
