"""`throwctl sweep`: a batch of simulated throws (targets × objects × rig variations × seeds) in this process or
on Ray, its outcomes written as JSON lines as they arrive, and a summary.

Targets come from a file (one a line, `x y z [nx ny nz]`, `#` comments; the normal defaults to +z, a floor bin)
or a floor grid `X0:X1:DX,Y0:Y1:DY[,Z]` (both ends included; Z the height of the bins, default 0). Seeds
`--seeds N` are the rig's [sim] seed + 0 … N−1. The batch plans with the calibration in force for the rig, as
a session would (calibration.in_force), computed once here and given to every worker. `--vary
sim.release_delay_s=0.02,0.04` throws the batch once per value (several --vary: every combination); a varied
[calibration] key is what those throws plan with, any other key what the cell is.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Callable

import numpy as np

from calibration.in_force import in_force
from throwctl.paths import make_folder
from throwctl.rig import RigError, parse_rig
from throwctl.scale.batch import OBJECTS, ThrowOutcome, expand, run_local, varied
from throwctl.scale.on_ray import cpus, run_on_ray

MAX_GRID = 10_000


class SweepError(ValueError):
    pass


def parse_targets(text: str) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """(position, normal) pairs from a targets file or a floor grid (see the module doc)."""
    path = Path(text)
    if path.is_file():
        return _targets_file(path)
    if ":" in text:
        return _grid(text)
    raise SweepError(f"--targets {text!r}: no such file, and not a grid X0:X1:DX,Y0:Y1:DY[,Z]")


def _targets_file(path: Path) -> list:
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        try:
            v = [float(w) for w in words]
        except ValueError:
            raise SweepError(f"{path}:{n}: a target is 3 or 6 numbers (x y z [nx ny nz]), got {line.strip()!r}") \
                from None
        if len(v) not in (3, 6) or not all(math.isfinite(x) for x in v):
            raise SweepError(f"{path}:{n}: a target is 3 or 6 finite numbers (x y z [nx ny nz]), got "
                             f"{line.strip()!r}")
        out.append((tuple(v[:3]), tuple(v[3:]) if len(v) == 6 else (0.0, 0.0, 1.0)))
    if not out:
        raise SweepError(f"{path}: no targets in it")
    return out


def _grid(text: str) -> list:
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise SweepError(f"--targets {text!r}: a grid is X0:X1:DX,Y0:Y1:DY[,Z]")
    try:
        axes = [_span(p) for p in parts[:2]]
        z = float(parts[2]) if len(parts) == 3 else 0.0
    except ValueError as e:
        raise SweepError(f"--targets {text!r}: {e}") from None
    n = len(axes[0]) * len(axes[1])
    if n > MAX_GRID:
        raise SweepError(f"--targets {text!r}: {n} targets, more than {MAX_GRID}")
    return [((x, y, z), (0.0, 0.0, 1.0)) for x in axes[0] for y in axes[1]]


def _span(text: str) -> list[float]:
    try:
        a, b, step = (float(x) for x in text.split(":"))
    except ValueError:
        raise ValueError(f"{text!r} is not START:STOP:STEP") from None
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(step) and step > 0 and b >= a):
        raise ValueError(f"{text!r}: need START ≤ STOP and a positive STEP")
    k = int(math.floor((b - a) / step + 1e-9))
    return [round(a + i * step, 12) for i in range(k + 1)]


def parse_objects(text: str) -> list[str]:
    objects = [o.strip() for o in text.split(",") if o.strip()]
    bad = [o for o in objects if o not in OBJECTS]
    if not objects or bad:
        raise SweepError(f"--objects {text!r}: choose from {', '.join(OBJECTS)} (comma-separated)")
    return objects


@dataclass(frozen=True)
class Sweep:
    outcomes: list[ThrowOutcome]
    results: Path                 # the JSON lines file
    wall_s: float
    workers: int                  # 0: in this process

    def summary(self) -> dict:
        ok = [o for o in self.outcomes if o.status == "ok"]
        errs = [o.error_m for o in ok if o.error_m is not None]
        return {"throws": len(self.outcomes), "ok": len(ok),
                "refused": sum(o.status == "refused" for o in self.outcomes),
                "failed": sum(o.status == "failed" for o in self.outcomes), "hits": sum(o.hit for o in ok),
                "mean_error_m": float(np.mean(errs)) if errs else None,
                "worst_error_m": float(np.max(errs)) if errs else None,
                "throws_per_s": len(self.outcomes) / self.wall_s if self.wall_s > 0 else None,
                "wall_s": self.wall_s, "workers": self.workers, "results": str(self.results)}


def parse_variations(texts: list[str] | None, rig) -> list[tuple[tuple[str, object], ...]]:
    """`--vary KEY=V1,V2,…` (repeatable; KEY a rig key as section.key, e.g. sim.release_delay_s) → every
    combination of the values, each checked by building the rig it makes (a bad key or value is this error,
    before any throw)."""
    axes = []
    for text in texts or []:
        key, eq, values = text.partition("=")
        key = key.strip()
        if not eq or "." not in key or not values.strip():
            raise SweepError(f"--vary {text!r}: give KEY=V1,V2,… with KEY a rig key as section.key "
                             "(e.g. sim.release_delay_s=0.02,0.04)")
        axes.append([(key, _value(v)) for v in values.split(",")])
    combos = [tuple(c) for c in itertools.product(*axes)]
    data = rig.model_dump()
    for combo in combos:
        try:
            parse_rig(varied(data, combo), "--vary")
        except RigError as e:
            raise SweepError(str(e)) from None
    return combos


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text.strip()


def resolve_workers(workers: int | None, address: str | None = None) -> int:
    """How many Ray workers a sweep runs on: 0 (in this process) as given; None: one per CPU of the Ray cluster
    (connecting to it, or starting a local one); more than it has CPUs is refused."""
    if workers == 0:
        return 0
    have = cpus(address)
    if workers is None:
        return have
    if workers > have:
        raise SweepError(f"--workers {workers}: the Ray cluster has {have} CPUs (one worker each)")
    return workers


def run_sweep(rig, targets, objects, seeds: int, workers: int, out_dir: Path, address: str | None = None,
              progress: Callable[[int, int], None] | None = None, mcap: bool = False,
              variations: list[tuple[tuple[str, object], ...]] = ((),)) -> Sweep:
    """Run the batch (workers 0: in this process; else on that many Ray actors, `resolve_workers`), each
    outcome appended to `out_dir/<time>-sweep.jsonl` the moment it arrives; with `mcap` each throw recorded
    as `out_dir/<time>-sweep/<index>-throw.mcap` (on the worker's machine)."""
    if not rig.simulated or rig.sim is None:
        raise SweepError("a sweep runs on the simulated cell; this rig's arm is "
                         f"{rig.arm.type!r} (drop --rig, or use a rig with a .sim arm)")
    base = rig.sim.seed
    specs = expand(targets, objects, [base + i for i in range(seeds)], variations or [()])
    calibration = in_force(rig).values
    why = make_folder(out_dir)
    if why:
        raise SweepError(f"--out {out_dir}: cannot make the folder: {why}")
    stem, k = f"{datetime.now():%Y%m%d-%H%M%S}-sweep", 1
    while True:                           # never over another sweep's results
        path = out_dir / (f"{stem}.jsonl" if k == 1 else f"{stem}-{k}.jsonl")
        try:
            f = open(path, "x")
            break
        except FileExistsError:
            k += 1
        except OSError as e:
            raise SweepError(f"cannot write the results file {path}: {e.strerror or e}") from None
    record_dir = None
    if mcap:
        record_dir = path.with_suffix("")
        record_dir.mkdir()
    n = 0
    with f:
        def arrived(o: ThrowOutcome) -> None:
            nonlocal n
            f.write(json.dumps(o.to_dict()) + "\n")
            f.flush()
            n += 1
            if progress is not None:
                progress(n, len(specs))
        t0 = time.perf_counter()
        if workers == 0:
            outcomes = run_local(specs, rig.model_dump(), calibration, arrived, _str(record_dir))
        else:
            outcomes = run_on_ray(specs, rig.model_dump(), calibration, workers, arrived, address, _str(record_dir))
        wall = time.perf_counter() - t0
    return Sweep(outcomes, path, wall, workers)


def _str(path: Path | None) -> str | None:
    return None if path is None else str(path.resolve())
