"""Whether DartBot's tactile probe tells the five darts apart on the simulated cell (`gelsight.sim`).

Per dart: `--probes` probes (40; `--quick` 8), each `throwctl.probe.run_probe` on its own throw index, so each
has its own grasp (the rig's [sim] grasp_shift_sd_m / grasp_tilt_sd_deg) and its own sensor noise; each dart's
cell has its own seed. Reported: wall time per probe, the 20 features' mean and spread per dart, and the
leave-one-out nearest-neighbour rule on the 20 values (Euclidean) naming the dart, per probe and on the means of
5 probes (the paper trained on means of 75), with the grasp varied as in throwing and with it fixed (the sensor
noise alone).

    /work/venv/bin/python bench/tactile_probe.py [--quick] [--probes N]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_ACCURACY = 0.95


def nearest_neighbour_accuracy(x: np.ndarray, y: np.ndarray) -> float:
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return float((y[d.argmin(axis=1)] == y).mean())


def means_of(x: np.ndarray, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for label in np.unique(y):
        rows = x[y == label]
        for i in range(0, len(rows) - k + 1, k):
            xs.append(rows[i:i + k].mean(axis=0))
            ys.append(label)
    return np.array(xs), np.array(ys)


def probes(n: int, grasp: dict) -> tuple[np.ndarray, np.ndarray, list[float]]:
    from drivers.registry import open_devices
    from drivers.sim.models.dart import TABLE_III
    from throwctl.execute import Executor
    from throwctl.plan.planner import planner_for
    from throwctl.probe import run_probe
    from throwctl.rig import Rig
    x, y, wall = [], [], []
    for dart in sorted(TABLE_III):
        rig = Rig.model_validate({"camera": {"type": "none"}, "projectile": {"shape": "dart", "dart": dart},
                                  "sensors": {"gel": {"type": "gelsight.sim"}}, "sim": {"seed": 100 * dart, **grasp}})
        devices = open_devices(rig.device_set())
        try:
            executor, planner = Executor(devices, rig), planner_for(rig)
            for index in range(n):
                w0 = time.perf_counter()
                x.append(run_probe(devices, executor, planner, index, rig.arm.home_q_rad).vector())
                wall.append(time.perf_counter() - w0)
                y.append(dart)
        finally:
            devices.close()
    return np.array(x), np.array(y), wall


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--probes", type=int, help="probes per dart (default 40; --quick 8)")
    a = p.parse_args()
    C.claim_stdout()
    n = a.probes or (8 if a.quick else 40)
    out = {}
    for name, grasp in (("grasp_varied", {}), ("grasp_fixed", {"grasp_shift_sd_m": 0.0, "grasp_tilt_sd_deg": 0.0})):
        x, y, wall = probes(n, grasp)
        mx, my = means_of(x, y, 5)
        out[name] = {"probes_per_dart": n, "nn_accuracy": round(nearest_neighbour_accuracy(x, y), 3),
                     "nn_accuracy_means_of_5": round(nearest_neighbour_accuracy(mx, my), 3) if len(mx) > 1 else None,
                     "feature_mean_px": {int(d): np.round(x[y == d].mean(axis=0), 4).tolist() for d in np.unique(y)},
                     "feature_sd_px": round(float(np.mean([x[y == d].std(axis=0).mean() for d in np.unique(y)])), 4),
                     "wall_per_probe_ms": C.pct(wall, 1e3, 1)}
        C.log(f"{name}: NN {out[name]['nn_accuracy']}, means of 5 {out[name]['nn_accuracy_means_of_5']}")
    C.emit(C.result("tactile_probe", a.quick, **out, target_accuracy=TARGET_ACCURACY,
                    meets_target=out["grasp_varied"]["nn_accuracy"] >= TARGET_ACCURACY))
    return 0


if __name__ == "__main__":
    sys.exit(main())
