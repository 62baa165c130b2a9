"""`throwctl robust-map`: release windows solved on a grid of targets (the seed deck's Method II), written as the
map a rig names in `[throw] robust_map`, with what each window gives as a heat map (PNG) and in Rerun (.rrd)."""
from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from throwctl.plan.planner import planner_for
from throwctl.plan.robust_map import GridSpec, RobustMap
from throwctl.rig import Rig, parse_rig
from throwctl.scale.batch import OBJECTS, projectile_section


class RobustMapError(ValueError):
    """A robust-map request that cannot be met; the message names the option."""


def parse_pair(flag: str, text: str, low: float, high: float) -> tuple[float, float]:
    """"A,B" as two numbers within [low, high], A ≤ B; RobustMapError naming `flag` otherwise."""
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise RobustMapError(f"{flag} {text!r}: two numbers, comma-separated (e.g. {low:g},{high:g})") from None
    if not (math.isfinite(a) and math.isfinite(b) and low <= a <= b <= high):
        raise RobustMapError(f"{flag} {text!r}: need {low:g} ≤ first ≤ second ≤ {high:g}")
    return a, b


def map_rig(rig: Rig, window_ms: tuple[float, float] | None, obj: str | None) -> Rig:
    """`rig` with the window and object the map is solved for (a rig using the map must have the same), and no
    map of its own in force."""
    data = rig.model_dump()
    data["throw"]["robust_map"] = None
    if window_ms is not None:
        data["throw"]["release_window_ms"] = list(window_ms)
    if obj is not None:
        if obj not in OBJECTS or obj.startswith("dart"):
            raise RobustMapError(f"--object {obj}: choose ball or box (the flight model's objects; darts fly "
                                 f"DartBot's base throw)")
        data["projectile"] = projectile_section(data["projectile"], obj)
    return parse_rig(data, "robust-map options")


def solve(rig: Rig, spec: GridSpec, progress=None) -> RobustMap:
    return planner_for(rig).build_robust_map(spec, rig.arm.home_q_rad, progress)


def summary(m: RobustMap) -> dict:
    """Per surface: points, windows found, median and worst sensitivity and worst landing error over them."""
    out = {}
    for surface in sorted({e.surface for e in m.entries}):
        entries = [e for e in m.entries if e.surface == surface]
        ok = [e for e in entries if e.state is not None]
        sens = [e.score.sensitivity_mm_per_ms for e in ok]
        worst = [e.score.worst_m for e in ok]
        out[surface] = {"points": len(entries), "windows": len(ok),
                        "median_sensitivity_mm_per_ms": float(np.median(sens)) if ok else None,
                        "max_sensitivity_mm_per_ms": max(sens) if ok else None,
                        "median_worst_m": float(np.median(worst)) if ok else None,
                        "worst_m": max(worst) if ok else None,
                        "without": [{"distance_m": e.distance_m, "height_m": e.height_m, "why": e.why}
                                    for e in entries if e.state is None]}
    return out


CELL_PX = 56


def _colour(entry) -> tuple[int, int, int]:
    """RGB: green at ≤ 2 mm worst landing error over the window … red at ≥ 2 cm (log scale); grey: no window."""
    if entry.state is None:
        return (170, 170, 170)
    s = min(1.0, max(0.0, math.log10(max(entry.score.worst_m * 1e3, 1e-3) / 2.0)))
    return (int(220 * s) + 30, int(200 * (1 - s)) + 40, 60)


def heat_map(m: RobustMap) -> np.ndarray:
    """A BGR image: per surface a grid of cells (distance across, height up), each coloured by the worst landing
    error over the window (green ≤ 2 mm … red ≥ 2 cm, log scale; grey: no window) and labelled in mm."""
    panels = []
    for surface in ("floor", "board"):
        entries = [e for e in m.entries if e.surface == surface]
        if not entries:
            continue
        ds, hs = sorted({e.distance_m for e in entries}), sorted({e.height_m for e in entries}, reverse=True)
        img = np.full(((len(hs) + 1) * CELL_PX + 30, (len(ds) + 1) * CELL_PX, 3), 255, np.uint8)
        cv2.putText(img, f"{surface}: worst landing error over the window (mm)", (6, 20), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for e in entries:
            x, y = (ds.index(e.distance_m) + 1) * CELL_PX, hs.index(e.height_m) * CELL_PX + 30
            label = "-" if e.state is None else f"{e.score.worst_m * 1e3:.1f}"
            cv2.rectangle(img, (x + 1, y + 1), (x + CELL_PX - 2, y + CELL_PX - 2), _colour(e)[::-1], -1)   # BGR
            cv2.putText(img, label, (x + 6, y + CELL_PX // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                        cv2.LINE_AA)
        for i, d in enumerate(ds):
            cv2.putText(img, f"{d:.1f}", ((i + 1) * CELL_PX + 12, len(hs) * CELL_PX + 52), cv2.FONT_HERSHEY_SIMPLEX,
                        0.42, (0, 0, 0), 1, cv2.LINE_AA)
        for j, h in enumerate(hs):
            cv2.putText(img, f"{h:.1f}", (8, j * CELL_PX + 30 + CELL_PX // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                        (0, 0, 0), 1, cv2.LINE_AA)
        panels.append(img)
    width = max(p.shape[1] for p in panels)
    return np.vstack([np.pad(p, ((0, 10), (0, width - p.shape[1]), (0, 0)), constant_values=255) for p in panels])


def write_heat_map(m: RobustMap, path: Path) -> None:
    if not cv2.imwrite(str(path), heat_map(m)):
        raise RobustMapError(f"cannot write the heat map {path}")


def write_rerun(m: RobustMap, base, path: Path) -> None:
    """The grid's targets in 3D (heading 0 from `base`), coloured as in the heat map and labelled with the worst
    landing error and sensitivity, as a Rerun recording: written to a temporary file, renamed when complete."""
    import rerun as rr

    from throwctl.plan.robust_map import grid_target
    tmp = path.with_name(path.name + ".part")
    rec = rr.RecordingStream("throwctl", recording_id=f"robust-map-{path.stem}")
    rec.save(tmp)
    for surface in ("floor", "board"):
        entries = [e for e in m.entries if e.surface == surface]
        if not entries:
            continue
        points = [grid_target(surface, e.distance_m, e.height_m, base)[0] for e in entries]
        labels = ["no window: " + e.why if e.state is None else
                  f"{e.score.worst_m * 1e3:.1f} mm, {e.score.sensitivity_mm_per_ms:.3f} mm/ms" for e in entries]
        rec.log(f"robust_map/{surface}", rr.Points3D(points, colors=[_colour(e) for e in entries], radii=0.02,
                                                   labels=labels), static=True)
    rec.flush()
    rec.disconnect()
    os.replace(tmp, path)
