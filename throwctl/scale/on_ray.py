"""A batch of simulated throws on Ray: one actor per worker, each holding its own simulated cell
(`batch.SimCell`, recording each throw into `record_dir` on its own machine when given), on this machine
(`ray.init()` starts a local Ray) or on a cluster (`address`, or `RAY_ADDRESS`).

A call gives an actor CHUNK throws, and each actor has at most IN_FLIGHT calls queued, so the next throws are
there when it finishes some, a call's round trip is shared by several throws, and a dead actor takes few with
it (at most CHUNK · IN_FLIGHT). A throw whose actor died (killed, out of memory, its node gone) is tried once
more on a fresh actor, then reported as failed; the other outcomes stand, and every outcome reaches
`progress` as it arrives, so a caller that writes them as they come loses nothing of what is done.
Results come back in spec order and are the same on any number of workers (see `batch`).
"""
from __future__ import annotations

from collections import deque
from typing import Sequence

from throwctl.scale.batch import Progress, SimCell, ThrowOutcome, ThrowSpec

CHUNK = 4          # throws per call: a call's round trip costs ~10 ms against a ~100 ms throw
IN_FLIGHT = 2      # calls queued per actor
RETRIES = 1


class RayMissing(RuntimeError):
    pass


def _ray():
    try:
        import ray
    except ImportError:
        raise RayMissing("Ray is not installed: pip install 'throwctl[scale]' (or run the batch in this process "
                         "with --workers 0)") from None
    return ray


class _Worker:
    """One Ray actor: a simulated cell and the throws it is given."""

    def __init__(self, rig_data: dict, calibration: dict, record_dir: str | None):
        self.cell = SimCell(rig_data, calibration, record_dir)

    def run(self, specs: list[ThrowSpec]) -> list[ThrowOutcome]:
        return [self.cell.run(spec) for spec in specs]


def connect(address: str | None = None) -> None:
    """Ray for this process, once: the cluster at `address` (or RAY_ADDRESS), else a local one."""
    ray = _ray()
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, logging_level="ERROR", log_to_driver=False)


def cpus(address: str | None = None) -> int:
    """The CPUs of the Ray cluster (connecting first): how many workers it can run at once."""
    connect(address)
    return int(_ray().cluster_resources().get("CPU", 0))


def run_on_ray(specs: Sequence[ThrowSpec], rig_data: dict, calibration: dict, workers: int,
               progress: Progress | None = None, address: str | None = None,
               record_dir: str | None = None) -> list[ThrowOutcome]:
    """The batch on `workers` Ray actors (Ray connected with `connect` first, or here with its defaults). More
    workers than the cluster has CPUs are refused: an actor holds its CPU for its life, and the ones that find
    none would wait forever with their throws."""
    have = cpus(address)
    if not 1 <= workers <= have:
        raise ValueError(f"workers: {workers} asked, the Ray cluster has {have} CPUs (1 to {have})")
    ray = _ray()
    actor = ray.remote(num_cpus=1, max_restarts=0)(_Worker)
    pool = [actor.remote(rig_data, calibration, record_dir) for _ in range(min(workers, max(1, len(specs))))]
    pending = deque(specs)
    tries: dict[int, int] = {}
    flying: dict = {}                       # ObjectRef → (slot, the actor handle it went to, spec)
    done: dict[int, ThrowOutcome] = {}

    def feed(slot: int) -> None:
        while pending and sum(1 for s, _, _ in flying.values() if s == slot) < IN_FLIGHT:
            chunk = [pending.popleft() for _ in range(min(CHUNK, len(pending)))]
            flying[pool[slot].run.remote(chunk)] = (slot, pool[slot], chunk)

    def finish(outcome: ThrowOutcome) -> None:
        done[outcome.spec.index] = outcome
        if progress is not None:
            progress(outcome)

    try:
        for slot in range(len(pool)):
            feed(slot)
        while flying:
            (ref,), _ = ray.wait(list(flying), num_returns=1)
            slot, handle, chunk = flying.pop(ref)
            try:
                for outcome in ray.get(ref):
                    finish(outcome)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError) as e:
                if pool[slot] is handle:                   # the first of its calls to report the death
                    ray.kill(handle, no_restart=True)
                    pool[slot] = actor.remote(rig_data, calibration, record_dir)
                for spec in reversed(chunk):
                    tries[spec.index] = tries.get(spec.index, 0) + 1
                    if tries[spec.index] > RETRIES:
                        finish(ThrowOutcome(spec, "failed", reason=f"its worker died {tries[spec.index]} times "
                                                                  f"({type(e).__name__})"))
                    else:
                        pending.appendleft(spec)
            feed(slot)
    finally:
        for handle in pool:
            ray.kill(handle, no_restart=True)
    return [done[s.index] for s in specs]

