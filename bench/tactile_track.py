"""GelSight marker detection + tracking per 320 × 240 frame (throwctl.perception.tactile), on simulated frames.

Frames: drivers.gelsight.render of the 7 × 9 marker grid under 50 different fields (shear up to ±2 px, twist up
to ±0.03 rad, a press of up to 3 px at a random spot; noise and 8-bit rounding as rendered), rendered before the
timing. Timed per frame: `detect` then `track` against the reference grid (found on an unloaded frame first).
Also reported: markers found and the tracking error against the true positions.

    /work/venv/bin/python bench/tactile_track.py [--quick]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_P99_MS = 3.0


def main() -> int:
    a = C.parser(__doc__.splitlines()[0]).parse_args()
    C.claim_stdout()
    from drivers.gelsight.render import PITCH_PX, marker_grid, render
    from throwctl.perception.tactile import detect, grid_order, track

    rng = np.random.default_rng(20261223)
    true = marker_grid()
    centre = np.array([160.0, 120.0])
    ref = grid_order(detect(render(true, seed=0)), 7, 9)
    fields = []
    for i in range(10 if a.quick else 50):
        tw = rng.uniform(-0.03, 0.03)
        c, s = np.cos(tw), np.sin(tw)
        moved = centre + (true - centre) @ np.array([[c, -s], [s, c]]).T + rng.uniform(-2, 2, 2)
        at = rng.uniform([60, 40], [260, 200])
        k = true - at
        r = np.linalg.norm(k, axis=1, keepdims=True)
        moved += rng.uniform(0, 3) * k / np.maximum(r, 1e-9) * (r / 30) * np.exp(0.5 - 0.5 * (r / 30) ** 2)
        fields.append((moved, render(moved, seed=i + 1)))
    reps = 4 if a.quick else 20
    times, errors, found = [], [], []
    for _ in range(reps):
        for moved, frame in fields:
            t0 = time.perf_counter()
            now = track(ref, detect(frame), PITCH_PX / 2)
            times.append(time.perf_counter() - t0)
            ok = np.isfinite(now).all(axis=1)
            found.append(int(ok.sum()))
            errors.append(np.linalg.norm(now[ok] - moved[ok], axis=1))
    e = np.concatenate(errors)
    p99 = float(np.percentile(times, 99) * 1e3)
    C.emit(C.result("tactile_track", a.quick, frames=len(times), per_frame_ms=C.pct(times, 1e3, 3),
                    markers_found_min=min(found), tracking_error_px={"mean": round(float(e.mean()), 4),
                                                                     "max": round(float(e.max()), 4)},
                    target_p99_ms=TARGET_P99_MS, meets_target=p99 <= TARGET_P99_MS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
