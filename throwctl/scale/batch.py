"""A batch of simulated throws: what each one is (`ThrowSpec`), what came of it (`ThrowOutcome`), and a worker's
simulated cell that runs them (`SimCell`), in this process (`run_local`) or on each Ray worker.

A throw is a pure function of (rig, target, object, seed). Before each one the cell restarts as built
(`SimWorld.restart`: the clock at 0, the arm at rest at home holding the object, the release drawn from the
seed as its session's throw 0), so nothing of the throws before it on the same worker reaches it, and a batch
gives the same numbers on one worker or many, in any order, wherever in the batch a spec stands. Planning
uses the calibration values the batch was given (the caller's `in_force`), not a worker's own records: a
worker on a cluster has no calibration directory.

A target the planner refuses is a row with status "refused" and the planner's one-line reason; a throw that
raises is a row with status "failed" and the error; neither stops the batch. With a `record_dir` each throw is
also recorded as a session of its own, `<record_dir>/<index>-throw.mcap` on the worker's machine, with the rig
attached and the spec in its metadata, so it can be viewed and replayed like any session.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterable, Sequence

from drivers.registry import open_devices
from drivers.sim.models.dart import TABLE_III
from drivers.sim.world import SimWorld
from throwctl.execute import Executor, target_from
from throwctl.plan.planner import planner_for
from throwctl.plan.throw import PlanRefused
from throwctl.record.metadata import robot_metadata, versions
from throwctl.record.writer import Recorder
from throwctl.rig import parse_rig

# "ball", "box": the rig's projectile with that shape (its [projectile] sizes and mass); "dartN": Table III's dart N
OBJECTS = ("ball", "box", *(f"dart{n}" for n in sorted(TABLE_III)))


def projectile_section(projectile: dict, obj: str) -> dict:
    """The rig's [projectile] (as data) made into object `obj` of OBJECTS."""
    if obj.startswith("dart"):           # a dart's mass, head and drag are its own
        own = {"mass_kg", "radius_m", "drag_coefficient"}
        return {**{k: v for k, v in projectile.items() if k not in own}, "shape": "dart", "dart": int(obj[4:])}
    return {**projectile, "shape": obj}


@dataclass(frozen=True)
class ThrowSpec:
    index: int
    target: tuple[float, float, float]
    normal: tuple[float, float, float]
    object: str
    seed: int
    variation: tuple[tuple[str, object], ...] = ()     # rig keys set for this throw: ("sim.release_delay_s", 0.04)


@dataclass(frozen=True)
class ThrowOutcome:
    spec: ThrowSpec
    status: str                              # "ok", "refused" (by the planner) or "failed" (raised, or its worker died)
    landing: tuple[float, float, float] | None = None
    error_m: float | None = None
    hit: bool = False
    reason: str | None = None
    released_t: float | None = None          # simulation time of the release (the throw's run starts at 0)
    wall_s: float = 0.0                      # not part of the result: how long the worker took,
    worker: int | None = None                # which process it was (pid),
    session: str | None = None               # and the throw's MCAP, when recorded

    def to_dict(self) -> dict:
        return {**asdict(self.spec), "variation": dict(self.spec.variation), "status": self.status,
                "landing": None if self.landing is None else list(self.landing), "error_m": self.error_m,
                "hit": self.hit, "reason": self.reason, "released_t": self.released_t, "wall_s": self.wall_s,
                "worker": self.worker, "session": self.session}

    def same_result(self, other: "ThrowOutcome", tol: float = 1e-9) -> bool:
        """Whether two runs of the same spec came out the same (to `tol` m and s; wall time aside)."""
        def close(a, b) -> bool:
            if a is None or b is None:
                return a is b
            return abs(a - b) <= tol

        def near(a, b) -> bool:
            if a is None or b is None:
                return a is b
            return all(close(x, y) for x, y in zip(a, b))
        return (self.spec == other.spec and self.status == other.status and self.hit == other.hit
                and near(self.landing, other.landing) and close(self.error_m, other.error_m)
                and close(self.released_t, other.released_t))


def expand(targets: Iterable[tuple[Sequence[float], Sequence[float]]], objects: Sequence[str],
           seeds: Sequence[int], variations: Sequence[tuple[tuple[str, object], ...]] = ((),)) -> list[ThrowSpec]:
    """targets × objects × variations × seeds, indexed in that order. Targets: (position, normal) pairs;
    variations: each a tuple of (rig key, value) pairs (`vary`)."""
    bad = [o for o in objects if o not in OBJECTS]
    if bad:
        raise ValueError(f"objects: {', '.join(map(repr, bad))} not known; the objects are {', '.join(OBJECTS)}")
    out = []
    for position, normal in targets:
        for obj in objects:
            for variation in variations:
                for seed in seeds:
                    out.append(ThrowSpec(len(out), tuple(float(x) for x in position),
                                         tuple(float(x) for x in normal), obj, int(seed), tuple(variation)))
    return out


def varied(rig_data: dict, variation: tuple[tuple[str, object], ...]) -> dict:
    """The rig (as data) with each "section.key" of `variation` set."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in rig_data.items()}
    for key, value in variation:
        section, _, name = key.partition(".")
        out[section] = {**(out.get(section) or {}), name: value}
    return out


class SimCell:
    """A worker's simulated cells, one per object, each built on first use from the rig (as `model_dump()`) and
    the calibration values the batch plans with. No landing camera: the simulation's truth scores each landing
    (a camera would add four 720p renders a throw and nothing a batch needs)."""

    def __init__(self, rig_data: dict, calibration: dict, record_dir: str | None = None):
        self._rig_data, self._calibration = rig_data, dict(calibration)
        self._record_dir = None if record_dir is None else Path(record_dir)
        self._cells: dict[tuple[str, tuple], tuple] = {}

    def _cell(self, obj: str, variation: tuple = ()) -> tuple:
        if (obj, variation) not in self._cells:
            data = varied({**self._rig_data, "projectile": projectile_section(self._rig_data["projectile"], obj),
                           "camera": {"type": "none"}}, variation)
            rig = parse_rig(data, "sweep")
            devices = open_devices(rig.device_set())
            if not isinstance(devices.truth, SimWorld):
                devices.close()
                raise ValueError(f"a sweep runs on the simulated cell; this rig's arm is {rig.arm.type!r}")
            # a varied [calibration] key is what the throw plans with (the rest: what the cell is)
            calibration = {**self._calibration, **{k.partition(".")[2]: v for k, v in variation
                                                   if k.startswith("calibration.")}}
            self._cells[obj, variation] = (rig, devices, Executor(devices, rig), planner_for(rig, calibration))
        return self._cells[obj, variation]

    def run(self, spec: ThrowSpec) -> ThrowOutcome:
        w0 = time.perf_counter()
        try:
            rig, devices, executor, planner = self._cell(spec.object, spec.variation)
            devices.truth.restart(rig.arm.home_q_rad, spec.seed)
            target = target_from(rig, spec.target, spec.normal)
            try:
                plan = planner.plan(target, devices.arm.state().q)
            except PlanRefused as e:
                return ThrowOutcome(spec, "refused", reason=str(e), wall_s=time.perf_counter() - w0,
                                    worker=os.getpid())
            if self._record_dir is None:
                r, session = executor.throw(0, target, plan), None   # throw 0 of its seed (the index is the batch's)
            else:
                r, session = self._recorded(spec, rig, devices, target, plan)
        except Exception as e:                 # one throw's failure is its row, not the batch's end
            return ThrowOutcome(spec, "failed", reason=f"{type(e).__name__}: {e}", wall_s=time.perf_counter() - w0,
                                worker=os.getpid())
        return ThrowOutcome(spec, "ok", landing=None if r.landing is None else tuple(float(x) for x in r.landing),
                            error_m=r.error_m, hit=bool(r.hit), reason=r.unseen_reason(), released_t=r.actual_t,
                            wall_s=time.perf_counter() - w0, worker=os.getpid(), session=session)

    def _recorded(self, spec: ThrowSpec, rig, devices, target, plan):
        """The throw through an executor that records it, into a file of its own."""
        path = self._record_dir / f"{spec.index:05d}-throw.mcap"
        meta = {"session": {"verb": "sweep", "rig": rig.name, "started": datetime.now().isoformat(timespec="seconds"),
                            "clock": "sim", "seed": str(spec.seed)},
                "versions": versions(), "backends": dict(devices.backends),
                "robot": robot_metadata(devices.arm.model),
                "calibration": {k: json.dumps(v) for k, v in self._calibration.items()},
                "sweep": {k: json.dumps(v) for k, v in asdict(spec).items()}}
        recorder = Recorder(path, meta, attachments={"rig.toml": rig.to_toml().encode()}, robot=devices.arm.model)
        try:
            r = Executor(devices, rig, record=recorder.write).throw(0, target, plan)
        finally:
            recorder.close()
        return r, str(path)

    def close(self) -> None:
        for _, devices, _, _ in self._cells.values():
            devices.close()
        self._cells.clear()


Progress = Callable[[ThrowOutcome], None]


def run_local(specs: Sequence[ThrowSpec], rig_data: dict, calibration: dict,
              progress: Progress | None = None, record_dir: str | None = None) -> list[ThrowOutcome]:
    """The batch in this process, one throw after another."""
    cell = SimCell(rig_data, calibration, record_dir)
    out = []
    try:
        for spec in specs:
            out.append(cell.run(spec))
            if progress is not None:
                progress(out[-1])
    finally:
        cell.close()
    return out
