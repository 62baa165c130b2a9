"""`throwctl <verb>`: parses, calls the session, prints. Human text goes to stderr, `--json` to stdout."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from drivers.base import DeviceError
from throwctl.plan.throw import PlanRefused
from throwctl.record.writer import RecordingError
from throwctl.rig import RigError, load_rig
from throwctl.session import Session, target_from

err = Console(stderr=True, highlight=False)

# The demo's preset targets on the built-in cell: floor bins from 1.2 m to 2.2 m, ±30° round the base, and a
# board on a wall 1.7 m away (normal towards the robot) that holds what hits it.
DEMO_TARGETS = [
    ((1.2, 0.0, 0.0), (0, 0, 1), False),
    ((1.7, 0.5, 0.0), (0, 0, 1), False),
    ((2.2, -0.6, 0.0), (0, 0, 1), False),
    ((1.7, 0.0, 0.75), (-1, 0, 0), True),
]

EXAMPLES = {
    "demo": "throwctl demo",
    "throw": "throwctl throw --target 1.7 0.3 0 --json",
    "plan": "throwctl plan --target 1.7 0 1.0 --normal -1 0 0",
    "rig": "throwctl rig show > my-cell.toml",
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="throwctl", description="Plan, execute, record, replay and calibrate "
                                "robot throws. Works on the simulated cell unless --rig names a real one.")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    def verb(name: str, help: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=help, epilog=f"example: {EXAMPLES[name]}")

    def common(v: argparse.ArgumentParser, json_flag=True, out=True) -> None:
        v.add_argument("--rig", metavar="FILE", help="rig file (TOML); default: the built-in simulated cell")
        if json_flag:
            v.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        if out:
            v.add_argument("--out", metavar="DIR", default="logs", help="where the session's MCAP goes (logs/)")

    def target(v: argparse.ArgumentParser) -> None:
        v.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"), required=True,
                       help="target centre in the world frame (m); floor at z=0")
        v.add_argument("--normal", nargs=3, type=float, metavar=("NX", "NY", "NZ"),
                       help="target plane normal (default: the rig's, +z for a floor bin)")

    d = verb("demo", "a few throws on the simulated cell at preset targets, with a summary table")
    common(d)
    d.add_argument("--seed", type=int, help="simulation seed")
    t = verb("throw", "plan, check and execute one throw at a target; records the session")
    common(t)
    target(t)
    t.add_argument("--seed", type=int, help="simulation seed (same seed, same landing)")
    pl = verb("plan", "plan and check a throw without moving anything")
    common(pl, out=False)
    target(pl)
    r = verb("rig", "show the effective rig file")
    r.add_argument("action", choices=["show"])
    common(r, json_flag=False, out=False)
    return p


def _fail(msg: str, code: int = 2) -> int:
    print(f"throwctl: {msg}", file=sys.stderr)
    return code


def _emit(obj: dict, as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(obj) + "\n")


def _summary(results, path: Path) -> None:
    table = Table(title="throws", title_style="bold")
    for col in ("#", "target (m)", "landing (m)", "error (cm)", "hit", "release v (m/s)", "elev (°)"):
        table.add_column(col, justify="right")
    for r in results:
        d = r.to_dict()
        table.add_row(str(r.index), " ".join(f"{x:.2f}" for x in d["target"]),
                      "—" if r.landing is None else " ".join(f"{x:.3f}" for x in d["landing"]),
                      "—" if r.error_m is None else f"{r.error_m * 100:.1f}", "yes" if r.hit else "no",
                      f"{d['release']['speed']:.2f}", f"{d['release']['elevation_deg']:.0f}")
    err.print(table)
    errs = [r.error_m for r in results if r.error_m is not None]
    if errs:
        err.print(f"mean error {100 * sum(errs) / len(errs):.1f} cm, worst {100 * max(errs):.1f} cm, "
                  f"hits {sum(r.hit for r in results)}/{len(results)}")
    err.print(f"session: {path}")


def cmd_demo(a) -> int:
    rig = load_rig(a.rig)
    if not rig.simulated:
        return _fail("demo runs on the simulated cell only; drop --rig or use a rig with a .sim arm")
    start = time.perf_counter()
    with Session(rig, out_dir=a.out, verb="demo", seed=a.seed) as s:
        for pos, normal, sticky in DEMO_TARGETS:
            s.rig = s.rig.model_copy(update={"target": s.rig.target.model_copy(update={"sticky": sticky})})
            s.throw(target_from(rig, pos, normal))
    stats = s.stats
    if not a.json:
        _summary(s.throws, s.path)
        err.print(f"{stats.total} messages recorded, {stats.dropped_total} dropped, "
                  f"{time.perf_counter() - start:.1f} s")
    _emit({"throws": [r.to_dict() for r in s.throws], "session": str(s.path),
           "messages": stats.total, "dropped": stats.dropped_total}, a.json)
    return 0


def cmd_throw(a) -> int:
    rig = load_rig(a.rig)
    with Session(rig, out_dir=a.out, verb="throw", seed=a.seed) as s:
        r = s.throw(target_from(rig, a.target, a.normal))
    out = r.to_dict() | {"session": str(s.path)}
    if a.json:
        _emit(out, True)
    else:
        _summary([r], s.path)
    return 0


def cmd_plan(a) -> int:
    from drivers.ur5e import spec
    from throwctl.session import Planner
    rig = load_rig(a.rig)
    plan = Planner(rig).plan(target_from(rig, a.target, a.normal), rig.arm.home_q_rad)
    d = plan.to_dict()
    if a.json:
        _emit(d, True)
    else:
        r = d["release"]
        err.print(f"release at {[round(x, 3) for x in r['position']]} m, {r['speed']:.2f} m/s at "
                  f"{r['elevation_deg']:.0f}°, joint speeds up to {max(abs(x) for x in r['qd']):.2f} rad/s "
                  f"(limit {spec.VELOCITY_LIMIT_RAD_S[0]:.2f})")
        err.print(f"predicted landing {[round(x, 3) for x in d['predicted_landing']]} m after "
                  f"{d['flight_time_s']:.2f} s; trajectory {d['duration_s']:.2f} s; envelope ok "
                  f"(lowest point {d['envelope']['min_height_m']:.2f} m above the floor)")
    return 0


def cmd_rig(a) -> int:
    sys.stdout.write(load_rig(a.rig).to_toml())
    return 0


def _terminate(signum, frame):
    # SIGTERM unwinds like Ctrl-C: the loop stops the arm, the session closes its recording.
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    handler = {"demo": cmd_demo, "throw": cmd_throw, "plan": cmd_plan, "rig": cmd_rig}[a.verb]
    try:
        return handler(a)
    except PlanRefused as e:
        return _fail(f"refused: {e}")
    except RigError as e:
        return _fail(f"bad rig: {e}")
    except (DeviceError, RecordingError) as e:
        return _fail(f"{type(e).__name__}: {e}", 3)
    except KeyboardInterrupt:
        return _fail("interrupted: the arm was stopped and the session closed", 130)


if __name__ == "__main__":
    sys.exit(main())
