"""The GelSight Mini's processed frame drawn from marker positions: what the simulated sensor shows, so the same
OpenCV pipeline (throwctl.perception.tactile) runs on it as on a real frame.

The processed frame is 320 × 240 (the camera's image with ~15 % of each border cropped, resized), BGR uint8.
The gel is lit from its edges: a bright, slightly coloured field that falls off towards the corners. Each marker
is a dark dot (a Gaussian of `MARKER_SIGMA_PX`, ~5 px across at half depth, as printed markers look there),
drawn at its sub-pixel position, so a moved marker moves its dot by exactly that much. Sensor noise is Gaussian
per pixel, drawn from the frame's own seed, and the frame is rounded to 8 bits as a camera's is.
"""
from __future__ import annotations

import numpy as np

WIDTH, HEIGHT = 320, 240
ROWS, COLS = 7, 9
PITCH_PX = 31.5                 # ~2 mm at ~0.063 mm/px
MARKER_SIGMA_PX = 2.2
MARKER_DEPTH = 0.75             # a marker's centre keeps a quarter of the light
NOISE = 2.0                     # grey levels, one standard deviation


def marker_grid(rows: int = ROWS, cols: int = COLS, pitch: float = PITCH_PX) -> np.ndarray:
    """The unloaded markers' centres (rows·cols, 2) as (x, y) px, row by row, centred on the frame."""
    x0 = (WIDTH - (cols - 1) * pitch) / 2
    y0 = (HEIGHT - (rows - 1) * pitch) / 2
    ys, xs = np.mgrid[0:rows, 0:cols]
    return np.stack([x0 + xs.ravel() * pitch, y0 + ys.ravel() * pitch], axis=1).astype(float)


def render(markers: np.ndarray, seed: int = 0, noise: float = NOISE) -> np.ndarray:
    """The frame with a dark dot at each (x, y) of `markers` (NaN rows are markers off the gel: not drawn)."""
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH].astype(float)
    r2 = ((xx - WIDTH / 2) / WIDTH) ** 2 + ((yy - HEIGHT / 2) / HEIGHT) ** 2
    light = 1.0 - 0.9 * r2                                     # brightest in the middle
    shade = np.ones_like(light)
    reach = int(np.ceil(4 * MARKER_SIGMA_PX))
    for x, y in markers:
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        i0, i1 = max(int(y) - reach, 0), min(int(y) + reach + 2, HEIGHT)
        j0, j1 = max(int(x) - reach, 0), min(int(x) + reach + 2, WIDTH)
        if i0 >= i1 or j0 >= j1:
            continue
        d2 = (xx[i0:i1, j0:j1] - x) ** 2 + (yy[i0:i1, j0:j1] - y) ** 2
        shade[i0:i1, j0:j1] *= 1.0 - MARKER_DEPTH * np.exp(-d2 / (2 * MARKER_SIGMA_PX ** 2))
    base = np.stack([170.0 * light, 200.0 * light, 215.0 * light], axis=2)     # B, G, R: the gel's tint
    img = base * shade[:, :, None]
    if noise > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
