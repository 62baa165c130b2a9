"""The landing camera's rig section, for every camera backend (`kinect.sim`, `kinect.k4a`, `camera.uvc`, or
`none`). Pydantic only: importing this costs no SDK."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, StrictBool

from drivers.config import SensorConfig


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
