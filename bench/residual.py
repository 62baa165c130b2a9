"""Residual physics (issue 20): mean landing error on held-out targets from physics alone, and with a residual
learned from 5, 10, 20 and 30 observed throws, side by side, for objects whose drag the rig does not know.

Objects (the rig's [projectile] says drag-free; `[sim] drag_coefficient` is the air's truth): a ping-pong ball
(2.7 g, 40 mm, Cd 0.5) and a foam dart taken as a point mass (1.3 g, 13 mm across, Cd 0.7). Per object: 30
observation throws at `calibrate residual`'s targets (floor, 1.2–2.0 m, ±30°) in one recorded session; a record
fitted from its first N throws (`throwctl.app.calibrate_residual`, the same code as the verb) written to a records
folder; a new session (which puts the newest record in force) throwing at 10 held-out floor targets. The residual
learns from the simulation's touch-down (no camera), or with `--camera` from where the simulated Kinect saw each
throw touch (its burst round the predicted touch-down); the held-out errors are always the true touch-down's.
Wall time of the fit is reported.

    /work/venv/bin/python bench/residual.py [--quick] [--camera]
"""
from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

TARGET_MEAN_M = 0.01
OBJECTS = {"pingpong": ({"mass_kg": 0.0027, "radius_m": 0.02, "drag_coefficient": 0.0}, 0.5),
           "foam_dart": ({"mass_kg": 0.0013, "radius_m": 0.0065, "drag_coefficient": 0.0}, 0.7)}


def held_out(n: int) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(33)
    out = []
    for _ in range(n):
        d, az = rng.uniform(1.25, 1.95), math.radians(rng.uniform(-28, 28))
        out.append((round(d * math.cos(az), 3), round(d * math.sin(az), 3), 0.0))
    return out


def main() -> int:
    p = C.parser(__doc__.splitlines()[0])
    p.add_argument("--camera", action="store_true", help="learn from the simulated camera's landings")
    a = p.parse_args()
    C.claim_stdout()
    from throwctl.app.calibrate_residual import calibrate_from_sessions, observations_from_session, residual_targets
    from throwctl.plan.residual import fit
    from throwctl.plan.throw import PlanRefused, Target
    from throwctl.rig import Rig
    from throwctl.session import Session

    counts = (5, 10) if a.quick else (5, 10, 20, 30)
    targets = held_out(3 if a.quick else 10)
    out = {}
    with tempfile.TemporaryDirectory(prefix="throwctl-bench-") as tmp:
        for name, (projectile, true_cd) in (list(OBJECTS.items())[:1] if a.quick else OBJECTS.items()):
            records_dir = Path(tmp) / name / "records"

            def rig_for() -> Rig:
                camera = {"type": "kinect.sim" if a.camera else "none"}
                return Rig.model_validate({"name": f"bench-{name}", "camera": camera, "projectile": projectile,
                                           "sim": {"drag_coefficient": true_cd},
                                           "calibration": {"records_dir": str(records_dir)}})

            def errors(rig) -> list[float]:
                errs = []
                with Session(rig, out_dir=Path(tmp) / name, verb="bench") as s:
                    for p in targets:
                        t = Target(np.array(p), np.array([0.0, 0.0, 1.0]), 0.1, sticky=False)
                        try:
                            land = s.throw(t).landing_truth
                        except PlanRefused:
                            land = None
                        errs.append(math.inf if land is None else float(np.linalg.norm(np.asarray(land) - t.position)))
                        s.move_to(rig.arm.home_q_rad, "home")
                return errs

            rig = rig_for()
            row = {"true_drag_coefficient": true_cd, **projectile}
            row["physics_alone"] = errors(rig)
            with Session(rig, out_dir=Path(tmp) / name, verb="observe") as s:
                for t in residual_targets(rig, max(counts)):
                    s.throw(t)
                    s.move_to(rig.arm.home_q_rad, "home")
                session = s.path
            observations = [o for o, _ in observations_from_session(session)]
            t0 = time.perf_counter()
            fit(observations, rig.arm.base_position_m)
            row["fit_ms_all"] = round((time.perf_counter() - t0) * 1e3, 2)
            for n in counts:
                # the record from the first n throws: a session file holding only those is what --from reads, so
                # the bench fits through the verb's own code on a copy of the observations cut to n
                made = calibrate_from_sessions([session], rig, records_dir, first=n)
                row[f"after_{n}"] = errors(rig_for())
                row[f"after_{n}_record"] = made["record"]
            out[name] = row
            C.log(name, {k: (round(float(np.mean(v)) * 100, 2) if isinstance(v, list) else v) for k, v in row.items()})

    def mean(v):
        return round(float(np.mean(v)), 4)
    summary = {name: {"physics_alone_mean_m": mean(r["physics_alone"]),
                      **{f"after_{n}_mean_m": mean(r[f"after_{n}"]) for n in counts},
                      **{f"after_{n}_max_m": round(max(r[f"after_{n}"]), 4) for n in counts},
                      "fit_ms_all": r["fit_ms_all"]} for name, r in out.items()}
    last = max(counts)
    C.emit(C.result("residual", a.quick, camera=a.camera, held_out_targets=len(targets), observed_throws=list(counts),
                    summary=summary, throws=out, target_mean_m=TARGET_MEAN_M,
                    meets_target=all(s[f"after_{last}_mean_m"] <= TARGET_MEAN_M for s in summary.values())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
