"""`gelsight.uvc`: the GelSight Mini, a USB UVC camera filming the gel, through OpenCV (V4L2, MJPEG), or a video
file of its frames (recorded data, tests) through the same code.

Found by `device = "auto"`: the first video node (lowest number: each Mini has two, the first captures) whose
USB device is 0c45:636d or whose name starts "GelSight Mini", as Linux lists them in /sys/class/video4linux.
Each captured frame is processed as the sensor is usually read: `crop` of each border cut (the gel's edge and
the housing), then resized to width × height (320 × 240: ~0.063 mm/px, the marker pitch ~31.5 px). Stamps:
the V4L2 buffer time (CAP_PROP_POS_MSEC) when the backend gives one, else the host's monotonic clock; in a
file, the frame's time in the file.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from drivers.base import ConnectionLost, DeviceError, Frame, MarkerLayout, Tactile

USB_ID = ("0c45", "636d")
NAME = "GelSight Mini"
SYSFS = Path("/sys/class/video4linux")
MINI_MARKERS = MarkerLayout(rows=7, cols=9, pitch_px=31.5)     # at 320 × 240


def find_device(sysfs: Path = SYSFS) -> str:
    """The first GelSight Mini's capture node, e.g. "/dev/video2"; DeviceError naming what was seen if none."""
    seen = []
    nodes = sorted(sysfs.glob("video*"), key=lambda p: int(p.name[5:]) if p.name[5:].isdigit() else 1 << 30)
    for node in nodes:
        name = _read(node / "name")
        usb = _usb_id(node)
        seen.append(f"{node.name} {name!r}" + (f" ({usb[0]}:{usb[1]})" if usb else ""))
        if usb == USB_ID or name.startswith(NAME):
            return f"/dev/{node.name}"
    listed = "; ".join(seen) if seen else f"no video devices in {sysfs}"
    raise DeviceError(f"gelsight.uvc: no GelSight Mini found (USB {':'.join(USB_ID)} or a device named "
                      f"{NAME!r}): {listed}. Plug it in, or give device = \"/dev/videoN\" or a video file")


def _read(path: Path) -> str:
    try:
        return path.read_text().strip()
    except OSError:
        return ""


def _usb_id(node: Path) -> tuple[str, str] | None:
    """The USB vendor:product of a video node's device (its interface's parent holds them)."""
    dev = (node / "device").resolve()
    for d in (dev, dev.parent):
        vendor, product = _read(d / "idVendor"), _read(d / "idProduct")
        if vendor and product:
            return vendor.lower(), product.lower()
    return None


def process(image: np.ndarray, crop: float, width: int, height: int) -> np.ndarray:
    """The processed gel image: `crop` of each border cut, resized to width × height (BGR uint8)."""
    import cv2
    h, w = image.shape[:2]
    dy, dx = int(round(h * crop)), int(round(w * crop))
    inner = image[dy:h - dy, dx:w - dx]
    if inner.shape[1] == width and inner.shape[0] == height:
        return np.ascontiguousarray(inner)
    return cv2.resize(inner, (width, height), interpolation=cv2.INTER_AREA)


class GelSightUvc(Tactile):
    name = "gelsight.uvc"

    def __init__(self, device: str = "auto", crop: float = 0.15, width: int = 320, height: int = 240):
        self.device, self.crop, self.size = device, float(crop), (int(width), int(height))
        scale = width / 320.0
        self.markers = MarkerLayout(MINI_MARKERS.rows, MINI_MARKERS.cols, MINI_MARKERS.pitch_px * scale)
        self.source: str | None = None
        self.live = True
        self._cap = None
        self._count = 0

    def connect(self) -> None:
        if self._cap is not None:
            return
        import cv2
        if self.device == "auto":
            self.source, self.live = find_device(), True
        elif self.device.startswith("/dev/video"):
            self.source, self.live = self.device, True
        else:
            if not Path(self.device).is_file():
                raise DeviceError(f"gelsight.uvc: {self.device!r} is neither /dev/videoN nor a video file")
            self.source, self.live = self.device, False
        cap = cv2.VideoCapture(self.source, cv2.CAP_V4L2) if self.live else cv2.VideoCapture(self.source)
        if not cap.isOpened():
            raise DeviceError(f"gelsight.uvc: cannot open {self.source!r}")
        if self.live:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"MJPG"))
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._cap = cap

    def disconnect(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def capture(self) -> Frame:
        import cv2
        self.connect()
        cap = self._cap
        if self.live:
            cap.grab()                              # the buffered frame is old: take the next
        ok, image = cap.read()
        host = time.monotonic()
        if not ok or image is None:
            raise ConnectionLost(f"gelsight.uvc: {self.source!r} gave no frame" if self.live else
                                 f"gelsight.uvc: end of {self.source!r} after {self._count} frames")
        ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        t, clock = (ms / 1e3, "file") if not self.live else (ms / 1e3, "device") if ms > 0 else (host, "host")
        self._count += 1
        return Frame(t=float(t), color=process(image, self.crop, *self.size), index=self._count,
                     meta={"clock": clock, "host_monotonic": host, "source": self.source})


def open_sensor(config, context) -> GelSightUvc:
    """Registry factory for `gelsight.uvc` (drivers.gelsight.config.GelSightConfig)."""
    return GelSightUvc(config.device, config.crop, config.width, config.height)
