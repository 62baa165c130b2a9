"""The GelSight Mini's rig sections (`[sensors.NAME] type = "gelsight.uvc"`, the real one, or "gelsight.sim", one
on the simulated gripper). Pydantic only: importing this costs no SDK."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from drivers.config import SensorConfig


class GelSightConfig(SensorConfig):
    type: Literal["gelsight.uvc"] = "gelsight.uvc"
    device: str = Field("auto", description='"auto": the first GelSight Mini found (USB 0c45:636d, or a video '
                        'device named "GelSight Mini"); or /dev/videoN; or a video file of its frames')
    crop: float = Field(0.15, ge=0.0, lt=0.5, description="share of each border cropped before the resize")
    width: int = Field(320, ge=32, le=3280, description="the processed frame's size, px")
    height: int = Field(240, ge=24, le=2464)


class SimGelSightConfig(SensorConfig):
    type: Literal["gelsight.sim"] = "gelsight.sim"
    grip_force_n: float = Field(5.0, ge=0.0, le=50.0, description="how hard the fingers press the pad on the object")
