"""`kinect.k4a`: an Azure Kinect (or an Orbbec Femto through its K4A wrapper) via pyk4a — an optional extra.

pyk4a is imported only when a `K4ACamera` is built; without it (or without Microsoft's libk4a under it) the
constructor raises `BackendUnavailable` saying how to install. Colour comes as BGRA and is returned as BGR;
depth is the depth image transformed into the colour camera (`capture.transformed_depth`, uint16 mm, 0 = no
data), so colour and depth pixels line up. Stamps are the device's (`color_timestamp_usec`, µs since the device
started): the Kinect clock drifts against the host's, so never compare them with host time.

The device streams at its frame rate and queues captures; `capture()` drains the queue and returns the newest
one, so a frame is never older than one frame period. A recording (`.mkv` from k4arecorder) plays back through
the same class with `playback=path`.
"""
from __future__ import annotations

import time

import numpy as np

from drivers.base import BackendUnavailable, ConnectionLost, DeviceError
from drivers.base import Camera, CameraPose, Frame, Intrinsics

INSTALL = ("kinect.k4a needs the pyk4a package on top of Microsoft's Azure Kinect Sensor SDK: install libk4a1.4 "
           "and libk4a1.4-dev from packages.microsoft.com (Ubuntu 18.04/20.04 packages; the depth engine is "
           "closed-source), then `pip install pyk4a` (it fails to build without libk4a). Production of the Azure "
           "Kinect ended in 2023; Orbbec Femto cameras ship a K4A-compatible wrapper. Landing detection needs "
           "only colour: `[camera] type = \"camera.uvc\"` works with any webcam.")

RESOLUTIONS = {"720P": (1280, 720), "1080P": (1920, 1080), "1440P": (2560, 1440), "1536P": (2048, 1536),
               "2160P": (3840, 2160), "3072P": (4096, 3072)}


def _pyk4a():
    try:
        import pyk4a
    except ImportError as e:
        raise BackendUnavailable(f"{INSTALL} ({e})") from e
    except OSError as e:            # pyk4a present, libk4a.so missing
        raise BackendUnavailable(f"{INSTALL} (libk4a could not be loaded: {e})") from e
    return pyk4a


class K4ACamera(Camera):
    name = "kinect.k4a"

    def __init__(self, device_id: int = 0, *, color_resolution: str = "720P", depth_mode: str = "NFOV_UNBINNED",
                 fps: int = 30, playback: str | None = None, pose: CameraPose | None = None,
                 timeout_ms: int = 1000):
        self._k4a = _pyk4a()
        if color_resolution not in RESOLUTIONS:
            raise DeviceError(f"kinect.k4a: color_resolution {color_resolution!r} is not one of {sorted(RESOLUTIONS)}")
        self.device_id, self.color_resolution, self.depth_mode, self.fps = device_id, color_resolution, depth_mode, fps
        self.playback, self._pose, self.timeout_ms = playback, pose, timeout_ms
        self.has_depth = depth_mode.upper() != "OFF"
        w, h = RESOLUTIONS[color_resolution]
        self.intrinsics = Intrinsics.from_fov(w, h, 59.0)   # replaced by the device's factory calibration on open
        self._dev = None
        self._count = 0

    def connect(self) -> None:
        if self._dev is not None:
            return
        k = self._k4a
        try:
            if self.playback:
                dev = k.PyK4APlayback(self.playback)
                dev.open()
            else:
                cfg = k.Config(color_resolution=getattr(k.ColorResolution, f"RES_{self.color_resolution}"),
                               color_format=k.ImageFormat.COLOR_BGRA32,
                               depth_mode=getattr(k.DepthMode, self.depth_mode.upper()),
                               camera_fps=getattr(k.FPS, f"FPS_{int(self.fps)}"),
                               synchronized_images_only=self.has_depth)
                dev = k.PyK4A(config=cfg, device_id=self.device_id)
                dev.start()
        except AttributeError as e:
            raise DeviceError(f"kinect.k4a: unsupported setting ({e})") from e
        except Exception as e:            # pyk4a raises K4AException (no device, in use, bad mode)
            raise ConnectionLost(f"kinect.k4a: cannot start device {self.device_id}"
                                 f"{' playback ' + self.playback if self.playback else ''}: {e}") from e
        self._dev = dev
        cal = dev.calibration
        kmat = np.asarray(cal.get_camera_matrix(k.CalibrationType.COLOR), float)
        dist = np.asarray(cal.get_distortion_coefficients(k.CalibrationType.COLOR), float).ravel()
        w, h = self.intrinsics.width, self.intrinsics.height
        self.intrinsics = Intrinsics(fx=float(kmat[0, 0]), fy=float(kmat[1, 1]), cx=float(kmat[0, 2]),
                                     cy=float(kmat[1, 2]), width=w, height=h, distortion=tuple(dist.tolist()))

    def disconnect(self) -> None:
        if self._dev is not None:
            try:
                (self._dev.close if self.playback else self._dev.stop)()
            finally:
                self._dev = None

    def pose(self) -> CameraPose | None:
        return self._pose

    def _next(self):
        dev = self._dev
        if self.playback:
            try:
                return dev.get_next_capture()
            except EOFError as e:
                raise ConnectionLost(f"kinect.k4a: end of recording {self.playback}") from e
        newest = None
        while True:                       # drain what is queued; keep the newest
            try:
                newest = dev.get_capture(timeout=0)
            except Exception:
                break
        if newest is not None:
            return newest
        try:
            return dev.get_capture(timeout=self.timeout_ms)
        except Exception as e:
            raise ConnectionLost(f"kinect.k4a: no capture within {self.timeout_ms} ms: {e}") from e

    def capture(self) -> Frame:
        import cv2
        self.connect()
        cap = self._next()
        host = time.monotonic()
        color = cap.color
        if color is None:
            raise ConnectionLost("kinect.k4a: capture without a colour image")
        if color.ndim == 3 and color.shape[2] == 4:
            color = cv2.cvtColor(color, cv2.COLOR_BGRA2BGR)
        elif color.ndim == 1 or color.ndim == 2 and color.shape[0] == 1:     # MJPG playback
            color = cv2.imdecode(np.asarray(color).ravel(), cv2.IMREAD_COLOR)
        depth = None
        if self.has_depth:
            d = cap.transformed_depth
            depth = None if d is None else np.ascontiguousarray(d, dtype=np.uint16)
        self._count += 1
        return Frame(t=float(cap.color_timestamp_usec) * 1e-6, color=np.ascontiguousarray(color), depth=depth,
                     index=self._count, pose=self._pose, meta={"clock": "device", "host_monotonic": host})

    def __enter__(self) -> "K4ACamera":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()


def open_camera(config, context) -> K4ACamera:
    """Registry factory for `kinect.k4a` (drivers.camera.config.CameraConfig)."""
    return K4ACamera(int(config.device or 0), depth_mode="NFOV_UNBINNED" if config.depth else "OFF",
                     fps=int(config.fps or 30))
