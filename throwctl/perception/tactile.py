"""Markers on a GelSight frame: detection, tracking against the unloaded reference, and the features a tactile
policy reads (pure: arrays in, arrays out; the same code for a real frame and a simulated one).

Detection, as the sensor is usually read: the brightest channel per pixel (max over B, G, R: a marker is dark
in all three, the gel's tint is not), taken from a wide Gaussian blur of it (the lighting, which falls off
towards the corners), so what is left is how much darker than its surroundings each pixel is; a threshold on
that, a small closing, connected components of 20–500 px. A blob's own centre is only a start: its edge pixels
come and go with the noise as they cross the threshold. The centre is taken again from a fixed window round it,
every pixel's darkness weighted by a Gaussian about the current estimate (three times): nothing enters or leaves
at a threshold, so the noise is about half a darkness-weighted blob mean's (0.016 px a coordinate against
0.030, 0.06 px worst on simulated frames with noise), and the Gaussian keeps the window's edge from pulling the
centre.

Tracking matches each reference marker to the nearest detection within half the marker pitch (a marker moves
less than that between frames of a probe; one that cannot be matched is NaN, not guessed), so the field keeps
the reference's order: row by row, 7 × 9 on the Mini.

Features (DartBot): the ten largest displacement magnitudes, ascending. Beside them: the contact centroid (the
reference positions weighted by displacement magnitude: within a third of a pitch of a press's centre, pulled
towards the grid's middle near its edge, where the markers beyond the press are off the gel), the net shear (the mean displacement) and the twist
(the least-squares rotation of the field about its centroid, rad, + counter-clockwise in image coordinates
turned to y up).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

BLUR_SIGMA_PX = 8.0             # wider than a marker (~5 px), narrower than the lighting's fall-off
DARKER_BY = 18.0                # grey levels darker than the surroundings: a marker pixel
AREA_PX = (20, 500)
WINDOW_PX = 5                   # the refinement's window reaches this far from the centre (a marker's σ ≈ 2.2 px)
WEIGHT_SIGMA_PX = 3.0
REFINE_STEPS = 3


def detect(frame: np.ndarray) -> np.ndarray:
    """Marker centres (n, 2) as (x, y) px on a BGR (or grey) uint8 frame, in no particular order."""
    bright = cv2.max(cv2.max(frame[:, :, 0], frame[:, :, 1]), frame[:, :, 2]) if frame.ndim == 3 else frame
    bright = bright.astype(np.float32)
    darker = _surroundings(bright) - bright
    mask = (darker > DARKER_BY).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    _, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = 1 + np.flatnonzero((area >= AREA_PX[0]) & (area <= AREA_PX[1]))
    return _refined(darker, centroids[keep].astype(float))


_OFFSETS = np.arange(-WINDOW_PX, WINDOW_PX + 1)


def _refined(darker: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Each centre moved to the Gaussian-weighted darkness centroid of the window round it, REFINE_STEPS times
    (the window stays where the blob put it: the centre moves well under a pixel; centres whose window would
    leave the frame are kept as they are)."""
    h, w = darker.shape
    out = centres.copy()
    inside = ((centres[:, 0] >= WINDOW_PX) & (centres[:, 0] < w - WINDOW_PX - 1)
              & (centres[:, 1] >= WINDOW_PX) & (centres[:, 1] < h - WINDOW_PX - 1))
    p = centres[inside]
    o = _OFFSETS
    c = np.rint(p).astype(int)
    patch = np.clip(darker[c[:, 1, None, None] + o[None, :, None], c[:, 0, None, None] + o[None, None, :]], 0.0, None)
    x, y = c[:, 0, None] + o, c[:, 1, None] + o                    # the window's columns and rows, px
    for _ in range(REFINE_STEPS):
        # the Gaussian about the estimate is separable: one factor along x, one along y
        gx = np.exp(-(x - p[:, 0, None]) ** 2 / (2 * WEIGHT_SIGMA_PX ** 2))
        gy = np.exp(-(y - p[:, 1, None]) ** 2 / (2 * WEIGHT_SIGMA_PX ** 2))
        cols = (patch * gy[:, :, None]).sum(axis=1) * gx               # weight per column
        rows = (patch * gx[:, None, :]).sum(axis=2) * gy               # weight per row
        total = cols.sum(axis=1)
        p = np.stack([(cols * x).sum(axis=1), (rows * y).sum(axis=1)], axis=1) / total[:, None]
    out[inside] = p
    return out


def _surroundings(img: np.ndarray) -> np.ndarray:
    """The image blurred by BLUR_SIGMA_PX, computed at a quarter of its size (the lighting is smooth at that
    scale, and it is ~7× cheaper than the full-size blur)."""
    h, w = img.shape
    small = cv2.resize(img, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), BLUR_SIGMA_PX / 4)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def grid_order(points: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """The unloaded frame's detections as the reference grid, row by row (top to bottom, left to right); a
    ValueError unless there are exactly rows × cols of them."""
    if len(points) != rows * cols:
        raise ValueError(f"the reference frame shows {len(points)} markers, the gel has {rows} × {cols} = "
                         f"{rows * cols}: an unloaded, evenly lit frame is needed")
    by_y = points[np.argsort(points[:, 1], kind="stable")]
    out = [row[np.argsort(row[:, 0], kind="stable")] for row in by_y.reshape(rows, cols, 2)]
    return np.concatenate(out)


def track(reference: np.ndarray, points: np.ndarray, max_move: float) -> np.ndarray:
    """Each reference marker's position now (reference order): its nearest detection within `max_move` px,
    each detection used once (closest pairs first); NaN where none is."""
    out = np.full_like(reference, np.nan, dtype=float)
    if len(points) == 0:
        return out
    d = np.linalg.norm(reference[:, None, :] - points[None, :, :], axis=2)
    pairs = np.argwhere(d <= max_move)
    used_r, used_p = set(), set()
    for i, j in pairs[np.argsort(d[pairs[:, 0], pairs[:, 1]], kind="stable")]:
        if i not in used_r and j not in used_p:
            used_r.add(i)
            used_p.add(j)
            out[i] = points[j]
    return out


@dataclass(frozen=True)
class TactileFeatures:
    top: np.ndarray                 # the `n` largest displacement magnitudes, ascending (px)
    centroid: np.ndarray            # (x, y) px: where the gel is pressed
    shear: np.ndarray               # (dx, dy) px: the mean displacement
    twist_rad: float                # the field's rotation about its centroid

    def vector(self) -> np.ndarray:
        """The DartBot observation part: `top` alone."""
        return self.top


def features(reference: np.ndarray, displacement: np.ndarray, n: int = 10) -> TactileFeatures:
    """The features of a displacement field (reference order; NaN rows, markers not found, count as not
    moved for `top` and are left out of the rest)."""
    ok = np.isfinite(displacement).all(axis=1)
    mag = np.where(ok, np.linalg.norm(np.nan_to_num(displacement), axis=1), 0.0)
    top = np.sort(mag)[-n:]
    r, d, m = reference[ok], displacement[ok], mag[ok]
    if len(r) == 0:
        return TactileFeatures(top, np.full(2, np.nan), np.full(2, np.nan), float("nan"))
    centroid = (r * m[:, None]).sum(axis=0) / m.sum() if m.sum() > 0 else r.mean(axis=0)
    shear = d.mean(axis=0)
    # the rotation that best maps the centred reference onto the centred moved markers (2-D Procrustes)
    a = r - r.mean(axis=0)
    b = (r + d) - (r + d).mean(axis=0)
    twist = float(np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum()))
    return TactileFeatures(top, centroid, shear, -twist)      # image y points down: turned to y up
