"""A robustness map: release windows (throwctl.plan.release_window) solved ahead of time on a grid of targets,
for the planner to start its fit from.

Fitting a window from the planner's own release takes tens of iterations (~0.5 s); from a neighbouring target's
window it takes a few. The seed deck's Method II is this: solve on a grid 10 cm apart, re-seed each point from
its neighbours' solutions, interpolate between grid points. The grid is in the vertical plane at heading 0 (a
target's distance from the base axis and its height), on two surfaces: the floor (facing up) and a board facing
the robot; a target at another heading takes the window turned with joint 1 (the arm's base is upright, so a
throw turned about the base axis is the same throw), which makes the grid a line of distances on the floor and
a sheet of (distance, height) on boards rather than a field around the robot.

Pure, but for `read` and `write` (JSON with its sha256, never half-written), the planner's one file.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from throwctl.plan.release_window import ReleaseWindow, WindowScore, WindowState

FORMAT = 2         # 2: windows of constant jerk
SURFACES = ("floor", "board")


class MapError(ValueError):
    """A robustness map that cannot be used; the message says why (and what to run)."""


def surface_of(normal) -> str | None:
    """"floor" for a target facing up, "board" for one on a vertical plane, None otherwise."""
    nz = float(np.asarray(normal, float)[2])
    return "floor" if nz > 0.9 else "board" if abs(nz) < 0.1 else None


def grid_target(surface: str, distance: float, height: float, base) -> tuple[np.ndarray, np.ndarray]:
    """A grid point's target (position, normal) at heading 0 from `base`."""
    base = np.asarray(base, float)
    position = base + np.array([distance, 0.0, 0.0])
    position[2] = height
    return position, (np.array([0.0, 0.0, 1.0]) if surface == "floor" else np.array([-1.0, 0.0, 0.0]))


@dataclass(frozen=True)
class Entry:
    """One grid point: its window at heading 0 and what that gives, or why there is none."""

    surface: str
    distance_m: float
    height_m: float
    state: WindowState | None
    score: WindowScore | None
    why: str = ""                 # the reason there is no window here

    def to_dict(self) -> dict:
        return {"surface": self.surface, "distance_m": self.distance_m, "height_m": self.height_m,
                "state": None if self.state is None else self.state.to_dict(),
                "score": None if self.score is None else self.score.to_dict(), "why": self.why}

    @classmethod
    def from_dict(cls, d: dict) -> "Entry":
        s = d["score"]
        score = None if s is None else WindowScore(s["on_time_m"], s["worst_m"], s["sensitivity_mm_per_ms"],
                                                    np.array(s["landing"], float))
        return cls(d["surface"], float(d["distance_m"]), float(d["height_m"]),
                   None if d["state"] is None else WindowState.from_dict(d["state"]), score, d.get("why", ""))


@dataclass(frozen=True)
class RobustMap:
    identity: dict                # what the windows were solved for (the planner's `map_identity`)
    grid_m: float
    window: ReleaseWindow
    entries: tuple[Entry, ...]
    source: str = ""              # the file it was read from

    def solved(self, surface: str) -> list[Entry]:
        return [e for e in self.entries if e.surface == surface and e.state is not None]

    def seed(self, position, normal, base) -> tuple[WindowState, str] | tuple[None, str]:
        """The window to start a fit at (position, normal) from: the neighbouring grid points' windows
        interpolated in distance (and height, on a board) and turned to the target's heading, with a word on
        where it came from; (None, why) when the map has nothing near."""
        surface = surface_of(normal)
        if surface is None:
            return None, "the map holds floor and board targets, this target faces neither up nor sideways"
        p, b = np.asarray(position, float), np.asarray(base, float)
        dist, yaw = math.hypot(*(p[:2] - b[:2])), math.atan2(p[1] - b[1], p[0] - b[0])
        entries = self.solved(surface)
        if not entries:
            return None, f"the map has no {surface} windows"
        near = sorted(entries, key=lambda e: math.hypot(e.distance_m - dist, e.height_m - p[2]))
        if math.hypot(near[0].distance_m - dist, near[0].height_m - p[2]) > 1.5 * self.grid_m:
            return None, (f"the target ({dist:.2f} m out, {p[2]:.2f} m up) is more than {1.5 * self.grid_m:.2f} m "
                          f"from the map's nearest {surface} window")
        # inverse-distance weights over the (up to) four nearest within a grid step and a half: bilinear on a
        # full grid cell, the nearest alone where it sits on a grid point
        close = [e for e in near[:4] if math.hypot(e.distance_m - dist, e.height_m - p[2]) <= 1.5 * self.grid_m]
        d = np.array([math.hypot(e.distance_m - dist, e.height_m - p[2]) for e in close])
        if d[0] < 1e-9:
            x = close[0].state.vector()
        else:
            w = 1.0 / d
            x = sum(wi * e.state.vector() for wi, e in zip(w, close)) / w.sum()
        return WindowState.of(x).turned(yaw), f"{surface} windows near {dist:.2f} m out, {p[2]:.2f} m up"

    # ------------------------------------------------------------------ file
    def to_dict(self) -> dict:
        w = self.window
        return {"format": FORMAT, "identity": self.identity, "grid_m": self.grid_m,
                "window_ms": [-w.early_s * 1e3, w.late_s * 1e3], "entries": [e.to_dict() for e in self.entries]}

    @classmethod
    def from_dict(cls, d: dict, source: str = "") -> "RobustMap":
        early, late = d["window_ms"]
        return cls(d["identity"], float(d["grid_m"]), ReleaseWindow(-early / 1e3, late / 1e3),
                   tuple(Entry.from_dict(e) for e in d["entries"]), source)

    def write(self, path: Path | str) -> str:
        """Write the map to `path` (a new file beside it, then renamed over: never half-written); its sha256."""
        body = json.dumps(self.to_dict(), sort_keys=True)
        digest = hashlib.sha256(body.encode()).hexdigest()
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        tmp.write_text(json.dumps({"sha256": digest, "map": json.loads(body)}, indent=1, sort_keys=True))
        os.replace(tmp, path)
        return digest

    @classmethod
    def read(cls, path: Path | str) -> "RobustMap":
        """The map in `path`; MapError (one line) when it is missing, not a map, or altered since written."""
        path = Path(path)
        try:
            doc = json.loads(path.read_text())
            body = json.dumps(doc["map"], sort_keys=True)
            if hashlib.sha256(body.encode()).hexdigest() != doc["sha256"]:
                raise MapError(f"robust map {path}: its content no longer matches its sha256 (edited or "
                               f"damaged): run throwctl robust-map again")
            if doc["map"].get("format") != FORMAT:
                raise MapError(f"robust map {path}: format {doc['map'].get('format')!r}, this throwctl reads "
                               f"{FORMAT}")
            return cls.from_dict(doc["map"], str(path))
        except OSError as e:
            raise MapError(f"robust map {path}: {e.strerror or e}") from None
        except (ValueError, KeyError, TypeError) as e:
            if isinstance(e, MapError):
                raise
            raise MapError(f"robust map {path}: not a robust map ({type(e).__name__}: {e})") from None

    def mismatch(self, identity: dict) -> str | None:
        """Which setting the map was solved for differs from `identity` (the planner's), or None."""
        for key in sorted(set(identity) | set(self.identity)):
            if self.identity.get(key) != identity.get(key):
                return f"{key} {self.identity.get(key)!r}, this rig has {identity.get(key)!r}"
        return None


# --------------------------------------------------------------------------------------------- Method II
@dataclass(frozen=True)
class GridSpec:
    """The targets a map is solved on (heading 0): floor points at the floor's height, board points facing the
    robot, `step_m` apart."""

    distances_m: tuple[float, float] = (1.2, 2.2)
    board_heights_m: tuple[float, float] | None = (0.5, 1.0)     # None: floor only
    step_m: float = 0.1
    floor: bool = True

    def points(self, floor_z: float) -> list[tuple[str, float, float]]:
        def span(lo, hi):
            n = int(math.floor((hi - lo) / self.step_m + 1e-9))
            return [round(lo + i * self.step_m, 6) for i in range(n + 1)]
        out = [("floor", d, floor_z) for d in span(*self.distances_m)] if self.floor else []
        if self.board_heights_m is not None:
            out += [("board", d, h) for d in span(*self.distances_m) for h in span(*self.board_heights_m)]
        return out


COLD_STEPS = 40        # fit steps from one of the planner's own releases
WARM_STEPS = 12        # from a neighbour's window
COLD_SEEDS = 4         # how many of the planner's releases a point with no solved neighbour starts from


def build(spec: GridSpec, base, floor_z: float, plan_window, release_states, window: ReleaseWindow,
          identity: dict, progress=None) -> RobustMap:
    """Method II on `spec`'s grid: each point fitted from its solved neighbours' windows (the nearest first), or,
    with none, from the planner's own releases; then each point re-seeded once from its neighbours, keeping
    the better window. `plan_window(position, normal, state, steps)` returns a checked ThrowPlan or raises
    (PlanRefused); `release_states(position, normal)` the planner's releases. `progress(i, n, entry)` is told
    after each point of the first pass."""
    points = spec.points(floor_z)
    solved: dict[tuple, Entry] = {}

    def attempt(surface, dist, height, seeds) -> Entry:
        position, normal = grid_target(surface, dist, height, base)
        best, why = None, "no seed"
        for state, steps in seeds:
            try:
                plan = plan_window(position, normal, state, steps)
            except ValueError as e:          # PlanRefused: try the next seed
                why = str(e)
                continue
            got = plan.robustness.score
            if best is None or got.worst_m < best.score.worst_m:
                best = Entry(surface, dist, height, plan.robustness.state, got)
            if got.worst_m <= 1e-3:
                break
        return best or Entry(surface, dist, height, None, None, why)

    def neighbours(surface, dist, height) -> list[Entry]:
        near = [e for (s, d, h), e in solved.items() if s == surface and e.state is not None
                and math.hypot(d - dist, h - height) <= 1.5 * spec.step_m + 1e-9]
        return sorted(near, key=lambda e: math.hypot(e.distance_m - dist, e.height_m - height))

    for i, (surface, dist, height) in enumerate(points):
        near = neighbours(surface, dist, height)
        seeds = [(e.state, WARM_STEPS) for e in near[:2]]
        if not seeds:
            position, normal = grid_target(surface, dist, height, base)
            seeds = [(s, COLD_STEPS) for s in release_states(position, normal)[:COLD_SEEDS]]
        solved[surface, dist, height] = attempt(surface, dist, height, seeds)
        if progress:
            progress(i + 1, len(points), solved[surface, dist, height])
    for key in points:                                  # the re-seeding pass
        entry = solved[key]
        if entry.score is not None and entry.score.worst_m <= 1e-3:
            continue
        seeds = [(e.state, WARM_STEPS) for e in neighbours(*key) if e is not entry]
        again = attempt(*key, seeds)
        if again.state is not None and (entry.state is None or again.score.worst_m < entry.score.worst_m):
            solved[key] = again
    return RobustMap(identity, spec.step_m, window, tuple(solved[k] for k in points))
