"""The ArUco markers on the target: one data table used both to paint the simulated plate and to calibrate.

The target frame is the one the cell and the planner use: origin at the target centre on the target plane,
+z the plane normal (towards the thrower and the camera), x and y in the plane (for a floor bin x, y are the
world's; for a board the rotation that turns +z onto the normal by the shortest way, `cell.quat_z_to`, also
turns x and y). A real board must carry the same markers at the same places: print `marker_sheet()`.

Marker corners are listed in ArUco's order (top-left, top-right, bottom-right, bottom-left of the marker image)
with the marker image drawn looking down the normal at the plane, +x to the right and +y up.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Marker:
    id: int
    centre: tuple[float, float]   # in the target plane, m
    side: float                   # outer black square, m


@dataclass(frozen=True)
class MarkerLayout:
    dictionary: str                      # a cv2.aruco predefined dictionary name
    markers: tuple[Marker, ...]
    plate_half_size: float = 0.6         # the square the texture covers (the target plate), m
    watch_half_size: float = 0.56        # the square the landing detector watches, m

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.id for m in self.markers)

    def marker(self, marker_id: int) -> Marker:
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(f"marker id {marker_id} is not in the layout (ids {list(self.ids)})")

    def corners(self, marker_id: int) -> np.ndarray:
        """(4, 3) corners of one marker in the target frame (z = 0), ArUco order TL, TR, BR, BL."""
        m = self.marker(marker_id)
        (x, y), h = m.centre, m.side / 2
        return np.array([[x - h, y + h, 0.0], [x + h, y + h, 0.0], [x + h, y - h, 0.0], [x - h, y - h, 0.0]])

    def to_dict(self) -> dict:
        return {"dictionary": self.dictionary, "plate_half_size": self.plate_half_size,
                "watch_half_size": self.watch_half_size,
                "markers": [{"id": m.id, "centre": list(m.centre), "side": m.side} for m in self.markers]}

    @classmethod
    def from_dict(cls, d: dict) -> "MarkerLayout":
        return cls(dictionary=d["dictionary"], plate_half_size=float(d.get("plate_half_size", 0.6)),
                   watch_half_size=float(d.get("watch_half_size", 0.56)),
                   markers=tuple(Marker(int(m["id"]), (float(m["centre"][0]), float(m["centre"][1])),
                                        float(m["side"])) for m in d["markers"]))


# Four 4×4 markers round the 15 cm disc, one per corner of a 0.72 m square (counter-clockwise from +x +y).
# 0.18 m sides: 6 cells of 30 mm (~17 px a cell on the simulated 720p camera); a disc of radius < 0.38 m stays
# clear of them.
DEFAULT_LAYOUT = MarkerLayout(
    dictionary="DICT_4X4_50",
    markers=(Marker(0, (0.36, 0.36), 0.18), Marker(1, (-0.36, 0.36), 0.18),
             Marker(2, (-0.36, -0.36), 0.18), Marker(3, (0.36, -0.36), 0.18)),
)

PLATE_BGR = (235, 242, 242)        # the plate's colour (rgba 0.95 0.95 0.92), as BGR uint8
TEXTURE_PX_PER_M = 500             # 2 mm a texel: marker cells are whole texels, edges land on texel borders


def aruco_dictionary(name: str):
    import cv2
    try:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    except AttributeError:
        raise ValueError(f"unknown ArUco dictionary {name!r} (e.g. DICT_4X4_50)") from None


def plate_texture(layout: MarkerLayout = DEFAULT_LAYOUT, px_per_m: int = TEXTURE_PX_PER_M,
                  background=PLATE_BGR) -> np.ndarray:
    """The plate's top face as a BGR image: column → +x, row 0 at +y (the image as seen from above).

    Every marker is placed on whole pixels and its side is a whole number of pixels per cell, so the printed
    (or rendered) corners are exactly where `layout.corners` says."""
    import cv2
    half = layout.plate_half_size
    n = int(round(2 * half * px_per_m))
    img = np.empty((n, n, 3), np.uint8)
    img[:] = background
    d = aruco_dictionary(layout.dictionary)
    cells = d.markerSize + 2
    for m in layout.markers:
        side = m.side * px_per_m
        if abs(side - round(side)) > 1e-6 or round(side) % cells:
            raise ValueError(f"marker {m.id}: side {m.side} m is not a whole number of {cells}-cell pixels at "
                             f"{px_per_m} px/m")
        side = int(round(side))
        col = (m.centre[0] - m.side / 2 + half) * px_per_m
        row = (half - (m.centre[1] + m.side / 2)) * px_per_m
        if abs(col - round(col)) > 1e-6 or abs(row - round(row)) > 1e-6:
            raise ValueError(f"marker {m.id}: corner not on a texel border at {px_per_m} px/m")
        col, row = int(round(col)), int(round(row))
        if col < 0 or row < 0 or col + side > n or row + side > n:
            raise ValueError(f"marker {m.id} does not fit on the plate")
        img[row:row + side, col:col + side] = cv2.aruco.generateImageMarker(d, m.id, side)[..., None]
    return img


def marker_sheet(layout: MarkerLayout = DEFAULT_LAYOUT, px_per_m: int = 2000) -> np.ndarray:
    """A print of the whole plate (white background) at `px_per_m`, to make a real board match the layout."""
    return plate_texture(layout, px_per_m, background=(255, 255, 255))


def _cache_dir() -> Path:
    for base in (os.environ.get("THROWCTL_CACHE"), os.environ.get("XDG_CACHE_HOME") and
                 os.path.join(os.environ["XDG_CACHE_HOME"], "throwctl"), os.path.expanduser("~/.cache/throwctl")):
        if base:
            p = Path(base)
            try:
                p.mkdir(parents=True, exist_ok=True)
                if os.access(p, os.W_OK):
                    return p
            except OSError:
                continue
    p = Path(tempfile.gettempdir()) / "throwctl-cache"
    p.mkdir(parents=True, exist_ok=True)
    return p


def plate_texture_png(layout: MarkerLayout = DEFAULT_LAYOUT, px_per_m: int = TEXTURE_PX_PER_M) -> Path:
    """The plate texture written once to a content-named PNG in the cache (MuJoCo loads textures from files)."""
    import cv2
    key = hashlib.sha256(repr((layout.to_dict(), px_per_m, PLATE_BGR, "v1")).encode()).hexdigest()[:16]
    path = _cache_dir() / f"target-markers-{key}.png"
    if not path.exists():
        ok, buf = cv2.imencode(".png", plate_texture(layout, px_per_m))
        if not ok:
            raise RuntimeError("could not encode the marker texture")
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".png.tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(buf.tobytes())
            os.replace(tmp, path)          # atomic: parallel test runs never see half a file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path
