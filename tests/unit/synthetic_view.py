"""A synthetic camera for the perception tests: its pose looking at the target, the plate as it sees it."""
from __future__ import annotations

import numpy as np


def look_at(centre, up=(1.0, 0.0, 0.0)):
    """(R camera←target, t) for a camera at `centre` (target frame) looking at the origin, image up ≈ `up`."""
    c = np.asarray(centre, float)
    f = -c / np.linalg.norm(c)
    u = np.asarray(up, float)
    d = -(u - (u @ f) * f)
    d /= np.linalg.norm(d)
    rot = np.array([np.cross(d, f), d, f])
    return rot, -rot @ c


def warp_plate(tex, intrinsics, rot, tvec, width: int, height: int, ppm: int):
    """The plate texture (`ppm` pixels per metre, centred on the target's origin, 1.2 m across) as the camera at
    (rot, tvec) sees it: drawn at 2× and area-averaged later by the caller (no aliasing)."""
    import cv2
    t = np.array([[1 / ppm, 0, -0.6 + 0.5 / ppm], [0, -1 / ppm, 0.6 - 0.5 / ppm], [0, 0, 1]])
    h_img = intrinsics.matrix @ np.c_[rot[:, 0], rot[:, 1], tvec]
    s = np.diag([2.0, 2.0, 1.0])
    s[0, 2] = s[1, 2] = 0.5
    return cv2.warpPerspective(tex, s @ h_img @ t, (2 * width, 2 * height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=(150, 150, 150))
