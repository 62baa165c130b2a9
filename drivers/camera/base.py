"""The camera interface: colour and depth frames stamped with the device clock, intrinsics, and the camera pose.

Conventions (the same for every backend, simulated or real):

* colour is BGR uint8 (H, W, 3), OpenCV's order; depth is uint16 millimetres along the optical axis
  (H, W), 0 where there is no measurement, registered to the colour image (same pixels);
* `Frame.t` is seconds on the *device* clock (the camera's own stamp; the simulation time for `kinect.sim`);
* the camera frame is OpenCV's: x right, y down, z forward (out of the lens). A pose is *world ← camera*:
  p_world = rotation @ p_camera + translation.

`Intrinsics`, `CameraPose`, `Frame` and `Camera` belong in drivers/base.py next to the other device interfaces;
they live here until the lead moves them (import them from `drivers.camera`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from drivers.base import BackendUnavailable, ConnectionLost, DeviceError  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention: the centre of the top-left pixel is (0, 0))."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)   # OpenCV order k1 k2 p1 p2 [k3 k4 k5 k6 …]

    @property
    def matrix(self) -> np.ndarray:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, float)

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the image centre, vertical field of view `fovy_deg`."""
        fy = (height / 2.0) / np.tan(np.radians(fovy_deg) / 2.0)
        return cls(fx=float(fy), fy=float(fy), cx=(width - 1) / 2.0, cy=(height - 1) / 2.0,
                   width=int(width), height=int(height))

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height, "distortion": list(self.distortion)}

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
                   width=int(d["width"]), height=int(d["height"]),
                   distortion=tuple(float(x) for x in d.get("distortion", (0.0,) * 5)))


@dataclass(frozen=True)
class CameraPose:
    """World ← camera (OpenCV camera axes): p_world = rotation @ p_camera + translation."""

    rotation: np.ndarray      # 3×3, orthonormal
    translation: np.ndarray   # 3, the camera centre in the world, m

    @property
    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def to_world(self, p_camera) -> np.ndarray:
        return np.asarray(p_camera, float) @ self.rotation.T + self.translation

    def to_camera(self, p_world) -> np.ndarray:
        return (np.asarray(p_world, float) - self.translation) @ self.rotation

    def to_dict(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation": self.translation.tolist()}


@dataclass(frozen=True)
class Frame:
    """One capture. `t` is the device clock (s); `pose` is world ← camera at that instant, None if unknown."""

    t: float
    color: np.ndarray                         # (H, W, 3) uint8, BGR
    depth: np.ndarray | None = None           # (H, W) uint16, mm, 0 = no data; None for colour-only cameras
    index: int = 0                            # capture counter of the camera that took it
    pose: CameraPose | None = None
    meta: dict = field(default_factory=dict)  # backend extras (e.g. host time, exposure)

    @property
    def shape(self) -> tuple[int, int]:
        return self.color.shape[:2]


@runtime_checkable
class Camera(Protocol):
    """A camera that captures only when asked (no free-running stream the caller has to drain)."""

    name: str                  # backend type name, e.g. "kinect.sim"
    intrinsics: Intrinsics
    has_depth: bool

    def open(self) -> None:
        """Start the device (idempotent). `capture()` opens it on first use."""

    def close(self) -> None:
        """Stop the device and free its resources (idempotent)."""

    def capture(self) -> Frame:
        """One fresh frame: colour, depth when the camera has it, device timestamp, pose when known."""

    def pose(self) -> CameraPose | None:
        """World ← camera now (OpenCV axes), or None when the camera is not located in the world."""
