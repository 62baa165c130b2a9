"""Cameras: the `Camera` interface (drivers.camera.base) and the real backends.

Backends by rig type name: `kinect.sim` (drivers.sim.camera, MuJoCo offscreen), `kinect.k4a` (drivers.camera.k4a,
Azure Kinect through pyk4a, optional), `camera.uvc` (drivers.camera.uvc, any colour camera or a video file through
OpenCV). The target's ArUco marker layout is drivers.camera.markers.
"""
from drivers.camera.base import Camera, CameraPose, Frame, Intrinsics

__all__ = ["Camera", "CameraPose", "Frame", "Intrinsics"]
