"""`camera.uvc`: any colour camera OpenCV can open (a UVC webcam, a GigE/RTSP stream) or a video file. No depth.

`source` is a device index (0, "0", "/dev/video2") or a file/URL. Live cameras keep a queue of old frames; a
capture on demand first drains it (one `grab()` per buffer the backend keeps, 1 when it honours
CAP_PROP_BUFFERSIZE = 1), so the frame is fresh. Stamps: the backend's frame time (CAP_PROP_POS_MSEC: the
position in a file, the V4L2 buffer time on Linux) when it gives one, otherwise the host's monotonic clock at
capture (`meta["clock"]` says which).

Intrinsics are not in a UVC stream: give them (from a chessboard calibration, or the rig) or a nominal vertical
field of view (then the height correction and the calibration's reprojection error are only as good as that).
The camera is not located in the world (`pose()` is None) unless a pose is given; the target's markers
locate it relative to the target, which is all landing detection needs.
"""
from __future__ import annotations

import time

import numpy as np

from drivers.base import ConnectionLost, DeviceError
from drivers.base import Camera, CameraPose, Frame, Intrinsics

NOMINAL_FOVY_DEG = 45.0


class EndOfStream(ConnectionLost):
    """A video file has no more frames."""


def _source(source):
    if isinstance(source, int):
        return source, True
    s = str(source)
    if s.isdigit():
        return int(s), True
    if s.startswith("/dev/video") and s[len("/dev/video"):].isdigit():
        return int(s[len("/dev/video"):]), True
    return s, False


class UVCCamera(Camera):
    name = "camera.uvc"
    has_depth = False

    def __init__(self, source=0, *, width: int | None = None, height: int | None = None, fps: float | None = None,
                 intrinsics: Intrinsics | None = None, fovy_deg: float = NOMINAL_FOVY_DEG,
                 pose: CameraPose | None = None, fourcc: str | None = None, drain: int | None = None):
        self.source, self.live = _source(source)
        self._want = (width, height, fps, fourcc)
        self._given_intrinsics, self._fovy = intrinsics, fovy_deg
        self._pose = pose
        self._drain = drain          # None: as many as the backend buffers (read back after asking for 1)
        self.drain = 0
        self._cap = None
        self._count = 0
        self.intrinsics: Intrinsics | None = intrinsics

    def connect(self) -> None:
        if self._cap is not None:
            return
        import cv2
        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            raise DeviceError(f"camera.uvc: cannot open {self.source!r} (no such device or file, or no codec)")
        width, height, fps, fourcc = self._want
        if self.live:
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            buffers = int(cap.get(cv2.CAP_PROP_BUFFERSIZE) or 0)
            self.drain = self._drain if self._drain is not None else (buffers if 0 < buffers <= 16 else 4)
            if fourcc:
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
            if width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            if height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            if fps:
                cap.set(cv2.CAP_PROP_FPS, fps)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if self.live and ((width and w != width) or (height and h != height)):
            cap.release()
            raise DeviceError(f"camera.uvc: {self.source!r} gives {w}×{h}, not the {width}×{height} asked for")
        self._cap = cap
        if self._given_intrinsics is not None:
            gi = self._given_intrinsics
            if (gi.width, gi.height) != (w, h) and w and h:
                raise DeviceError(f"camera.uvc: intrinsics are for {gi.width}×{gi.height}, the stream is {w}×{h}")
            self.intrinsics = gi
        elif w and h:
            self.intrinsics = Intrinsics.from_fov(w, h, self._fovy)

    def disconnect(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def pose(self) -> CameraPose | None:
        return self._pose

    def capture(self) -> Frame:
        import cv2
        self.connect()
        cap = self._cap
        for _ in range(self.drain):
            cap.grab()
        ok, image = cap.read()
        host = time.monotonic()
        if not ok or image is None:
            if self.live:
                raise ConnectionLost(f"camera.uvc: {self.source!r} gave no frame")
            raise EndOfStream(f"camera.uvc: end of {self.source!r} after {self._count} frames")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        if self.intrinsics is None:
            self.intrinsics = Intrinsics.from_fov(image.shape[1], image.shape[0], self._fovy)
        ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        if not self.live:        # the time of the frame just read, in the file's own clock
            t, clock = ms / 1e3, "file"
        elif ms > 0:
            t, clock = ms / 1e3, "device"
        else:
            t, clock = host, "host"
        self._count += 1
        return Frame(t=float(t), color=np.ascontiguousarray(image), depth=None, index=self._count, pose=self._pose,
                     meta={"clock": clock, "host_monotonic": host, "source": str(self.source)})

    def __enter__(self) -> "UVCCamera":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()


def _intrinsics(section: dict) -> Intrinsics | None:
    """Intrinsics from the rig section: an `intrinsics` table, or flat fx_px/fy_px/cx_px/cy_px/distortion keys
    (fx_px = 0 or absent: none given, the nominal field of view is used)."""
    if section.get("intrinsics"):
        return Intrinsics.from_dict(section["intrinsics"])
    fx = float(section.get("fx_px") or 0.0)
    if fx <= 0:
        return None
    w, h = int(section.get("width") or 1280), int(section.get("height") or 720)
    return Intrinsics(fx=fx, fy=float(section.get("fy_px") or fx), cx=float(section.get("cx_px") or (w - 1) / 2),
                      cy=float(section.get("cy_px") or (h - 1) / 2), width=w, height=h,
                      distortion=tuple(float(x) for x in section.get("distortion") or (0.0,) * 5))


def open_camera(config, context) -> UVCCamera:
    """Registry factory for `camera.uvc` (drivers.camera.config.CameraConfig)."""
    return UVCCamera(config.device, width=config.width or None, height=config.height or None,
                     fps=config.fps or None, intrinsics=_intrinsics(config.model_dump()),
                     fovy_deg=float(config.fovy_deg or NOMINAL_FOVY_DEG))
