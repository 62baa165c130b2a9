"""A synthetic camera's pose for the perception tests: looking at the target's origin from a point above it."""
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
