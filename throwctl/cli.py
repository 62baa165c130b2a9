"""`throwctl <verb>`: parses, calls the session, prints. Human text goes to stderr, `--json` to stdout."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from calibration.identity import device_identity
from calibration.records import RecordError
from drivers.base import ConnectionLost, DeviceError
from drivers.registry import robot_kind
from throwctl import signals
from throwctl.control.loop import DeadlineMissed, RunRefused
from throwctl.execute import target_from
from throwctl.plan.planner import planner_for
from throwctl.app.sweep import (SweepError, parse_objects, parse_targets, parse_variations, resolve_workers,
                                 run_sweep)
from throwctl.plan.throw import PlanRefused
from throwctl.plan.robust_map import MapError
from throwctl.record.reader import SessionLogError
from throwctl.record.writer import RecordingError
from throwctl.probe import FRAMES, ProbeError
from throwctl.replay import ReplayError
from throwctl.learn import LearnMissing, TrainError
from throwctl.scale.on_ray import RayMissing
from throwctl.rig import NAMED_CELLS, RigError, host_problem, load_rig
from throwctl.session import Session, dart_throw_problem

err = Console(stderr=True, highlight=False, width=None if sys.stderr.isatty() else 120)

# The demo's preset targets on each built-in cell, by robot kind: floor bins round the robot and a board on a wall
# (normal towards the robot). The UR5e's: bins from 1.2 m to 2.2 m, ±30° round the base, the board 1.7 m away.
# The delta's: bins 0.9–1.5 m from the foot of its base (its floor range is 0.72–1.66 m), a board 1.0 m away.
DEMO_TARGETS = {
    "ur5e": [((1.2, 0.0, 0.0), (0, 0, 1)), ((1.7, 0.5, 0.0), (0, 0, 1)), ((2.2, -0.6, 0.0), (0, 0, 1)),
             ((1.7, 0.0, 0.75), (-1, 0, 0))],
    "delta": [((0.9, 0.0, 0.0), (0, 0, 1)), ((1.2, 0.4, 0.0), (0, 0, 1)), ((1.5, -0.3, 0.0), (0, 0, 1)),
              ((1.0, 0.0, 0.7), (-1, 0, 0))],
}

ROBOT_NAMES = {"ur5e": "UR5e", "delta": "delta robot"}     # as an operator is asked about them

EXAMPLES = {
    "demo": "throwctl demo",
    "throw": "throwctl throw --target 1.7 0.3 0 --json",
    "plan": "throwctl plan --target 1.7 0 1.0 --normal -1 0 0",
    "rig": "throwctl rig show > my-cell.toml",
    "emulate": "throwctl emulate ur5e --host 127.0.0.2   # then: throwctl throw --backend rtde --host 127.0.0.2 …",
    "doctor": "throwctl doctor --host 192.168.1.10",
    "calibrate": "throwctl calibrate camera --json",
    "session": "throwctl session   # then: status, plan 1.7 0 0, throw 1.7 0 0, last, help, quit",
    "view": "throwctl view logs/20261212-101500-demo.mcap --save demo.rrd   # or --serve for a browser",
    "replay": "throwctl replay logs/20261212-101500-demo.mcap --throw 2 --json",
    "probe": "throwctl probe --rig dart.toml --json   # a rig with a dart and [sensors.gel] type = \"gelsight.sim\"",
    "train": "throwctl train --darts 1,2 --throws 300 --out policies/dartbot",
    "evaluate": "throwctl evaluate --policy policies/dartbot --throws 40 --json",
    "sweep": "throwctl sweep --targets 1.2:2.2:0.2,-0.6:0.6:0.3 --objects ball,box --seeds 3 --json",
    "robust-map": "throwctl robust-map --out robust.json   # then in the rig: [throw] robust_map = \"robust.json\"",
}


def _whole(least: int, most: int | None = None):
    """An argparse type: a whole number from `least` (to `most`)."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if n < least or (most is not None and n > most):
            raise argparse.ArgumentTypeError(f"must be at least {least}, got {n}" if most is None else
                                             f"must be from {least} to {most}, got {n}")
        return n
    return parse


def _name(text: str) -> str:
    """An argparse type for a file or folder name: not empty (Path("") is the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty name (a folder or file is needed; . is this folder)")
    return text


class _Parser(argparse.ArgumentParser):
    """argparse, with every float spelling taken as a value: its own test for "a negative number, not an
    option" knows only -1 and -.5, so `--target 1.7 -1e-1 0` (or -inf) read as an option and failed with
    "expected 3 arguments". throwctl has no option that starts with a digit, so this cannot hide one."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self._negative_number_matcher = _NEGATIVE_NUMBER     # argparse's own (private) attribute: see above


_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)(e[+-]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class Failed(Exception):
    """A verb that cannot do what it was asked: one line for the user, and the exit code."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="throwctl", description="Plan, execute, record, replay and calibrate robot throws. Works "
                "on the simulated cell unless --rig names a real one.")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    def verb(name: str, help: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=help, epilog=f"example: {EXAMPLES[name]}")

    def common(v: argparse.ArgumentParser, json_flag=True, out=True) -> None:
        v.add_argument("--rig", metavar="FILE", type=_name,
                       help="rig file (TOML); default: the built-in simulated cell")
        cell(v)
        if json_flag:
            v.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        if out:
            v.add_argument("--out", metavar="DIR", type=_name, default="logs",
                           help="where the session's MCAP goes (logs/)")

    def cell(v: argparse.ArgumentParser) -> None:
        v.add_argument("--cell", choices=list(NAMED_CELLS), help="a built-in simulated cell instead of a rig "
                       "file: ur5e (the default), delta, or dartbot (the UR5e with a GelSight, a dart and a board)")

    def target(v: argparse.ArgumentParser, required: bool = True) -> None:
        v.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"), required=required,
                       help="target centre in the world frame (m); floor at z=0" + ("" if required else
                                                                                     " (required without --policy)"))
        v.add_argument("--normal", nargs=3, type=float, metavar=("NX", "NY", "NZ"),
                       help="target plane normal (default: the rig's, +z for a floor bin)")

    def use_calibration(v: argparse.ArgumentParser) -> None:
        v.add_argument("--use-calibration", metavar="FILE", type=_name,
                       help="plan with this release-delay record even if it was made on other devices or another "
                            "rig (said in the start-up warnings and the session's metadata)")

    d = verb("demo", "a few throws on the simulated cell at preset targets, with a summary table")
    common(d)
    use_calibration(d)
    d.add_argument("--seed", type=int, help="simulation seed")
    t = verb("throw", "plan, check and execute one throw at a target; records the session")
    common(t)
    target(t, required=False)
    t.add_argument("--seed", type=int, help="simulation seed (same seed, same landing)")
    t.add_argument("--backend", choices=["sim", "rtde", "egm"], help="sim: in-process MuJoCo; rtde: a UR "
                   "controller, egm: an ABB delta's; a controller is real or `throwctl emulate` (default: the rig's)")
    t.add_argument("--host", help="the controller's address for --backend rtde or egm (default: the rig's)")
    t.add_argument("--yes", action="store_true", help="do not ask before moving real hardware")
    t.add_argument("--release-offset", type=float, metavar="MS", help="simulation: the gripper opens MS later "
                   "(negative: earlier, never before the command) than its true delay, the plan unchanged (how a "
                   "throw forgives a gripper that drifted)")
    t.add_argument("--probe", action="store_true", help="first the tactile probe (the rig's tactile sensor): its "
                   "20 values under \"probe\" in the JSON")
    t.add_argument("--policy", metavar="DIR", type=_name, help="DartBot's throw chosen by a trained policy "
                   "(throwctl train --out DIR): probe, decide, throw at the rig's board (no --target)")
    use_calibration(t)
    pr = verb("probe", "the tactile probe: grasp, lift at 0°, tilt 90° about the gripper's x, the gel's marker "
              "flow at each (DartBot's 20 tactile values); records the session")
    common(pr)
    pr.add_argument("--seed", type=int, help="simulation seed (picks the grasp and the gel's noise)")
    pr.add_argument("--yes", action="store_true", help="do not ask before moving real hardware")
    pl = verb("plan", "plan and check a throw without moving anything")
    common(pl, out=False)
    target(pl)
    r = verb("rig", "show the effective rig file")
    r.add_argument("action", choices=["show"])
    common(r, json_flag=False, out=False)
    r.add_argument("--backend", choices=["sim", "rtde", "egm"], help="the rig driving the same robot this way "
                   "(e.g. a built-in cell's rig for its real controller)")
    r.add_argument("--host", help="the controller's address for --backend rtde or egm")
    e = verb("emulate", "run a robot controller emulator over the simulated cell, in the foreground until "
             "Ctrl-C: ur5e (dashboard, script, RTDE) or delta (an IRC5's EGM + RWS 1.0)")
    e.add_argument("robot", choices=["ur5e", "delta"])
    e.add_argument("--host", default="127.0.0.1", help="address to listen on (loopback by default)")
    e.add_argument("--version", default="5.15", help="ur5e: controller version to report (e.g. 5.4, 5.15, 5.23)")
    common(e, json_flag=False, out=False)
    e.add_argument("--drop-at", type=float, metavar="T", help="fault: drop every connection at controller time T")
    e.add_argument("--protective-stop-at", type=float, metavar="T", help="ur5e fault: protective stop at time T")
    e.add_argument("--stop-at", type=float, metavar="T", help="delta fault: the RAPID task stops at time T")
    e.add_argument("--latency-ms", type=float, default=0.0, help="fault: delay each outgoing data package")
    e.add_argument("--jitter-ms", type=float, default=0.0, help="ur5e fault: ± jitter on that delay")
    e.add_argument("--egm-port", type=_whole(1, 65535), help="delta: the PC's EGM port to send to (default: "
                   "the rig's [arm] egm_port)")
    e.add_argument("--rws-port", type=_whole(1, 65535), help="delta: the RWS port to serve (default: the rig's "
                   "[arm] rws_port, 80; below 1024 needs root)")
    e.add_argument("--realtime", type=int, metavar="PRIO", help="run the emulator's control thread under "
                   "SCHED_FIFO at PRIO (when permitted), as a real controller's is")
    e.add_argument("--cpu", type=int, help="pin the emulator's control thread to this CPU")
    rm = verb("robust-map", "solve release windows on a grid of targets (the seed deck's Method II): throws at "
              "them then forgive the gripper opening early or late; written for [throw] robust_map")
    common(rm, out=False)
    rm.add_argument("--out", metavar="FILE", type=_name, default="robust-map.json", help="the map (JSON)")
    rm.add_argument("--png", metavar="FILE", type=_name, help="a heat map of the worst landing error per target "
                    "(default: the map's name with .png)")
    rm.add_argument("--rrd", metavar="FILE", type=_name, help="also the map as a Rerun recording (open it with "
                    "`rerun FILE`): the grid's targets in 3D, coloured by the worst landing error")
    rm.add_argument("--grid", type=float, default=0.1, metavar="M", help="grid step (m; 0.05–0.5)")
    rm.add_argument("--distances", default="1.2,2.2", metavar="NEAR,FAR", help="target distances from the base "
                    "axis (m)")
    rm.add_argument("--heights", default="0.5,1.0", metavar="LOW,HIGH|none", help="board centre heights (m), or "
                    "none for floor targets only")
    rm.add_argument("--no-floor", action="store_true", help="board targets only")
    rm.add_argument("--window", metavar="EARLY,LATE", help="ms the gripper may open early (negative) and late "
                    "(default: the rig's [throw] release_window_ms, -30,70)")
    rm.add_argument("--object", help="the object the windows are solved for: ball or box (default: the rig's)")
    w = verb("sweep", "a batch of simulated throws (targets × objects × seeds) on Ray workers or in this "
             "process; each throw's outcome written as a JSON line as it arrives")
    common(w)
    w.add_argument("--targets", required=True, metavar="FILE|GRID", help="a file, one target a line: x y z "
                   "[nx ny nz]; or a floor grid X0:X1:DX,Y0:Y1:DY[,Z]")
    w.add_argument("--objects", default="ball", help="comma-separated, from: ball, box (the rig's projectile "
                   "in that shape), dart1 … dart5 (DartBot's darts); default ball")
    w.add_argument("--vary", action="append", metavar="KEY=V1,V2", help="throw the batch once per value of a rig "
                   "key (section.key, e.g. sim.release_delay_s=0.02,0.04); repeat for every combination")
    w.add_argument("--seeds", type=_whole(1), default=1, help="seeds per target and object: the rig's [sim] "
                   "seed + 0 … N-1 (default 1)")
    w.add_argument("--workers", type=_whole(0), help="Ray workers (default: one per CPU of the Ray cluster, "
                   "a local one unless --address; 0: in this process, without Ray)")
    w.add_argument("--address", help="a Ray cluster's address (default: RAY_ADDRESS, else a local Ray)")
    w.add_argument("--mcap", action="store_true", help="also record each throw as a session of its own, "
                   "DIR/<time>-sweep/<index>-throw.mcap (on the machine of the worker that threw it)")
    tr = verb("train", "train DartBot's tactile policy (TD3, the paper's Table II) on the simulated dart cell; "
              "every training throw is recorded")
    common(tr, json_flag=True, out=False)
    tr.add_argument("--darts", default="1,2", help="the training darts, from 1-5 (default 1,2: the paper's)")
    tr.add_argument("--throws", type=_whole(1), default=1254, help="training throws (default 1254, the paper's "
                    "budget)")
    tr.add_argument("--out", metavar="DIR", type=_name, default="policies/dartbot", help="the training directory "
                    "(policy, replay buffer, checkpoints, the throws' sessions)")
    tr.add_argument("--resume", metavar="DIR", type=_name, help="continue a training directory's policy and replay "
                    "buffer, with its settings and darts, into --out")
    tr.add_argument("--seed", type=int, help="the TD3 seed (default 1, Table II's); the cells are seeded from it")
    tr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a Table II value, "
                    "e.g. learning_rate=3e-4, net_arch=256x256; repeatable")
    ev = verb("evaluate", "the paper's evaluation: THROWS throws per dart at the board, success = the face stuck, "
              "beside Table III and the baselines (analytic planner, tactile input zeroed, fixed action)")
    common(ev, out=False)
    ev.add_argument("--policy", metavar="DIR", type=_name, help="a training directory (throwctl train --out); "
                    "without it only the fixed and analytic baselines run")
    ev.add_argument("--darts", default="1,2,3,4,5", help="darts to evaluate (default all five)")
    ev.add_argument("--throws", type=_whole(1), default=40, help="throws per dart (default 40, the paper's)")
    ev.add_argument("--modes", help="comma-separated from policy, zeroed, fixed, analytic (default: all that "
                    "apply)")
    ev.add_argument("--fixed-action", metavar="PSI,H,ALPHA,T", help="the fixed mode's action in Table I's units, "
                    "ψ°,h_o mm,α_o°,t s (default 0,0,1.5,0.80: the base throw as it is)")
    ev.add_argument("--out", metavar="DIR", type=_name, default="logs", help="where the evaluation's sessions go")
    ev.add_argument("--seed", type=int, default=1, help="seeds the evaluation cells (apart from training's)")
    c = verb("calibrate", "calibrate the cell: camera (locate the landing camera against the target's markers), "
             "release-delay (estimate the gripper's delay from throws the camera scores) or residual (learn what "
             "the flight model misses from where throws land)")
    c.add_argument("what", choices=["camera", "release-delay", "residual"])
    common(c)
    c.add_argument("--frames", type=_whole(1), default=3, help="camera: frames to calibrate on (the best is kept)")
    c.add_argument("--throws", type=int, default=10, help="release-delay, residual: calibration throws to make")
    c.add_argument("--from", dest="sessions", nargs="+", metavar="SESSION", help="release-delay, residual: "
                   "estimate from these recorded sessions instead of throwing")
    c.add_argument("--records", metavar="DIR", type=_name, help="where records are read and written (default: the "
                   "rig's [calibration] records_dir, calibration/records)")
    c.add_argument("--yes", action="store_true", help="do not ask before moving real hardware")
    use_calibration(c)
    se = verb("session", "the operator's interactive console: status, home, plan, throw, target, calibrate, "
              "last, view, resume, help, quit (history, Tab completion; Ctrl-C stops motion)")
    common(se, json_flag=False)
    use_calibration(se)
    se.add_argument("--yes", action="store_true", help="do not ask before a console that moves real hardware")
    v = verb("view", "show a recorded session in Rerun (3D cell, joints, gripper, camera, per-throw timeline); "
             "the viewer listens on 127.0.0.1 only")
    v.add_argument("session", metavar="SESSION.mcap")
    v.add_argument("--save", metavar="OUT.rrd", type=_name,
                   help="write the Rerun recording (with its layout) and exit")
    v.add_argument("--serve", action="store_true", help="serve the web viewer on 127.0.0.1 until Ctrl-C")
    v.add_argument("--port", type=_whole(1, 65535), help="the viewer's gRPC port (default: a free one)")
    v.add_argument("--web-port", type=_whole(1, 65535), help="--serve: the web viewer's port (default: a free one)")
    rp = verb("replay", "re-execute a logged throw's commanded setpoints (no re-planning), or with --perception "
              "re-run the landing detector on its logged frames")
    rp.add_argument("session", metavar="SESSION.mcap")
    rp.add_argument("--throw", type=_whole(0), metavar="N", help="which throw, from 0 (default: the last complete "
                    "one)")
    rp.add_argument("--backend", choices=["sim", "rtde", "egm"], help="where to replay (default: the rig's)")
    rp.add_argument("--host", help="the controller's address for --backend rtde or egm")
    rp.add_argument("--rate", type=float, default=1.0, help="time scale: 0.5 replays at half speed (0.05–2)")
    rp.add_argument("--force", action="store_true", help="replay even if the calibration differs from the "
                    "recording's")
    rp.add_argument("--perception", action="store_true", help="re-run perception on the logged frames; no motion")
    rp.add_argument("--yes", action="store_true", help="do not ask before moving real hardware")
    use_calibration(rp)
    rp.add_argument("--rig", metavar="FILE", type=_name,
                    help="rig file (default: the rig recorded in the session)")
    cell(rp)
    rp.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    rp.add_argument("--out", metavar="DIR", type=_name, default="logs",
                    help="where the replay's session MCAP goes (logs/)")
    dr = verb("doctor", "check a UR or ABB (EGM) controller is ready for throwctl and say what to fix")
    dr.add_argument("--host", help="the controller's address (required for a UR; a delta's default: the rig's)")
    common(dr, out=False)
    return p


def _fail(msg: str, code: int, as_json: bool) -> int:
    """One line on stderr; with --json also the one object on stdout a script reads the failure from."""
    print(f"throwctl: {msg}", file=sys.stderr)
    if as_json:
        _emit({"error": msg, "exit_code": code}, True)
    return code


_json_out = sys.stdout


def _keep_stdout_for_json() -> None:
    """With --json, stdout carries the one object only: what libraries print there themselves (ur_rtde's C++
    "Reconnecting..." on a dropped link) goes to stderr, by moving file descriptor 1 onto it and writing the
    object to a copy of the original."""
    global _json_out
    sys.stdout.flush()
    _json_out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)


def _emit(obj: dict, as_json: bool) -> None:
    if as_json:
        _json_out.write(json.dumps(obj) + "\n")
        _json_out.flush()


def _summary(results, path: Path) -> None:
    table = Table(title="throws", title_style="bold")
    for col in ("#", "target (m)", "landing (m)", "error (cm)", "hit", "release v (m/s)", "elev (°)"):
        table.add_column(col, justify="right")
    for r in results:
        d = r.to_dict()
        table.add_row(str(r.index), " ".join(f"{x:.2f}" for x in d["target"]),
                      "—" if r.landing is None else " ".join(f"{x:.3f}" for x in d["landing"]),
                      "—" if r.error_m is None else f"{r.error_m * 100:.1f}",
                      "—" if r.landing is None else "yes" if r.hit else "no",
                      f"{d['release']['speed']:.2f}", f"{d['release']['elevation_deg']:.0f}")
    err.print(table)
    for r in results:
        if r.landing is None:
            err.print(f"throw {r.index}: no landing seen: {r.unseen_reason()}", markup=False, highlight=False,
                      soft_wrap=True)
    seen = [r for r in results if r.landing is not None]
    if seen:
        errs = [r.error_m for r in seen]
        sources = ", ".join(sorted({r.landing_source for r in seen}))
        unseen = len(results) - len(seen)
        err.print(f"mean error {100 * sum(errs) / len(errs):.1f} cm, worst {100 * max(errs):.1f} cm, "
                  f"hits {sum(r.hit for r in seen)}/{len(seen)} (landings seen by {sources}"
                  + (f"; {unseen} not seen)" if unseen else ")"))
    err.print(f"session: {path}")


def cmd_demo(a) -> int:
    rig = load_rig(a.rig, a.cell)
    if not rig.simulated:
        raise Failed("demo runs on the simulated cell only; drop --rig or use a rig with a .sim arm")
    start = time.perf_counter()
    with _session(rig, a.json, out_dir=a.out, verb="demo", seed=a.seed, use_calibration=a.use_calibration) as s:
        for pos, normal in DEMO_TARGETS[robot_kind(rig.arm.type)]:
            s.throw(target_from(rig, pos, normal))
    stats = s.stats
    if not a.json:
        _summary(s.throws, s.path)
        err.print(f"{stats.total} messages recorded, {stats.dropped_total} dropped, "
                  f"{time.perf_counter() - start:.1f} s")
    _emit({"throws": [r.to_dict() for r in s.throws], "session": str(s.path), "warnings": s.warnings,
           "messages": stats.total, "dropped": stats.dropped_total}, a.json)
    return 0


def _session(rig, as_json: bool, **kw) -> Session:
    """A session. The calibration warnings it starts with (no record, a mismatched one) are in its log, on
    stderr for a person, and under "warnings" in the --json object."""
    s = Session(rig, **kw)
    if not as_json:
        for text in s.warnings:
            err.print(f"[yellow]warning:[/yellow] {text}", soft_wrap=True)
    return s


def _confirm_motion(rig, yes: bool, what: str) -> None:
    """Real hardware moves only when the operator said so: --yes, or 'y' at a terminal."""
    if rig.simulated or yes:
        return
    if not sys.stdin.isatty():
        raise PlanRefused(f"{what} would move the arm at {rig.arm.host}; no terminal to ask on: pass --yes")
    robot = robot_kind(rig.arm.type)
    answer = input(f"{what} will move the {ROBOT_NAMES.get(robot, robot)} at {rig.arm.host}. Is the cell clear? "
                   "[y/N] ")
    if answer.strip().lower() not in ("y", "yes"):
        raise PlanRefused("not confirmed; nothing moved")


def cmd_throw(a) -> int:
    rig = load_rig(a.rig, a.cell).with_backend(a.backend, a.host)
    if a.policy is not None:
        return _policy_throw(a, rig)
    if a.target is None:
        raise Failed("throw: --target X Y Z is required (or --policy DIR for DartBot's throw at the rig's board)")
    target = target_from(rig, a.target, a.normal)
    if not rig.simulated:
        planner_for(rig).plan(target, rig.arm.home_q_rad)  # refuse an impossible target before asking anyone
        _confirm_motion(rig, a.yes, f"throw at {list(a.target)}")
    if a.release_offset is not None and not (rig.simulated and math.isfinite(a.release_offset)
                                             and abs(a.release_offset) <= 500):
        raise Failed(f"--release-offset {a.release_offset}: a number of ms within ±500, on the simulated cell only "
                     "(it moves the simulated gripper's opening)")
    with _session(rig, a.json, out_dir=a.out, verb="throw", seed=a.seed, use_calibration=a.use_calibration) as s:
        if a.release_offset is not None:
            s.devices.truth.release_offset_s = a.release_offset / 1e3
            s.log(f"release offset {a.release_offset:+g} ms: the simulated gripper opens that much later than its "
                  "true delay, the plan unchanged", "warning")
        probe = s.probe() if a.probe else None        # the grasp it measures is the one the throw keeps
        r = s.throw(target)
    out = r.to_dict() | {"session": str(s.path), "warnings": s.warnings}
    if probe is not None:
        out["probe"] = probe.to_dict()
    if a.json:
        _emit(out, True)
    else:
        _summary([r], s.path)
    return 0


def _policy_throw(a, rig) -> int:
    """DartBot's throw as a trained policy chooses it: probe, decide (deterministic), throw at the rig's board."""
    from throwctl.learn import require
    require()
    from throwctl.learn.policy import TactilePolicy
    policy = TactilePolicy.load(Path(a.policy))            # a bad directory is refused before anything moves
    if a.target is not None:
        raise Failed("throw --policy throws at the rig's board ([target]); leave out --target")
    if why := dart_throw_problem(rig):
        raise PlanRefused(why)
    if not rig.simulated:
        planner_for(rig).dart_throw(target_from(rig), policy.centre)   # an impossible path is refused first
        _confirm_motion(rig, a.yes, "DartBot's throw (probe, regrasp, throw)")
    with _session(rig, a.json, out_dir=a.out, verb="throw", seed=a.seed, use_calibration=a.use_calibration) as s:
        probe = s.probe()
        action = policy.decide(probe.vector())
        r = s.dart_throw(action)
    out = r.to_dict() | {"session": str(s.path), "warnings": s.warnings, "probe": probe.to_dict(),
                         "action": action.to_dict()}
    if a.json:
        _emit(out, True)
    else:
        err.print(f"policy {a.policy}: ψ {out['action']['psi_deg']:+.2f}°, h_o {out['action']['height_mm']:+.2f} mm, "
                  f"α_o {out['action']['angle_deg']:.2f}°, release {out['action']['release_s']:.3f} s")
        _summary([r], s.path)
    return 0


def _darts(text: str, what: str) -> tuple[int, ...]:
    try:
        darts = tuple(int(x) for x in text.split(","))
    except ValueError:
        darts = ()
    if not darts or any(d not in range(1, 6) for d in darts) or len(set(darts)) != len(darts):
        raise Failed(f"{what} {text}: comma-separated dart numbers from 1 to 5, each once (e.g. 1,2)")
    return darts


def cmd_train(a) -> int:
    from throwctl.learn import require
    require()
    from throwctl.learn.train import TrainSettings, train
    rig = load_rig(a.rig, a.cell or ("dartbot" if a.rig is None else None))
    if not rig.simulated:
        raise Failed("train: the policy learns on the simulated cell (thousands of throws); deploy it on the "
                     "real one with throw --policy")
    if a.resume and (a.set or a.seed is not None):
        raise Failed("train --resume continues with the training's own settings and seed (its training.json): "
                     "leave out --set and --seed")
    settings = TrainSettings().with_overrides(a.set)
    if a.seed is not None:
        settings = dataclasses.replace(settings, seed=a.seed)
    darts = _darts(a.darts, "--darts")
    report = None if a.json else (lambda line: err.print(line, markup=False, highlight=False))
    progress, path = train(rig, darts, a.throws, Path(a.out), settings,
                           resume=Path(a.resume) if a.resume else None, report=report)
    out = {"policy": str(path), "darts": list(darts), "throws": progress.throws, "episodes": progress.episodes,
           "hit_rate": progress.hit_rate, "mean_error_m": progress.mean_error_m,
           "wall_s": time.perf_counter() - progress.started}
    if not a.json:
        err.print(f"policy saved: {path}")
    _emit(out, a.json)
    return 0


def cmd_evaluate(a) -> int:
    from throwctl.learn import require
    require()
    from throwctl.learn.evaluate import MODES, evaluate, table_rows
    from throwctl.plan.dart_throw import CENTRE, DartAction
    rig = load_rig(a.rig, a.cell or ("dartbot" if a.rig is None else None))
    if not rig.simulated:
        raise Failed("evaluate: the protocol's 40 throws per dart run on the simulated cell")
    modes = tuple(a.modes.split(",")) if a.modes else tuple(m for m in MODES if a.policy or m in ("fixed",
                                                                                                   "analytic"))
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise Failed(f"--modes {a.modes}: comma-separated from {', '.join(MODES)}")
    if a.policy is None and any(m in ("policy", "zeroed") for m in modes):
        raise Failed("--modes policy and zeroed need --policy DIR (a training directory)")
    try:
        fixed = DartAction.parse(a.fixed_action) if a.fixed_action else CENTRE
    except ValueError as e:
        raise Failed(f"--fixed-action {e}") from None
    report = evaluate(rig, _darts(a.darts, "--darts"), a.throws, Path(a.out),
                      policy=Path(a.policy) if a.policy else None, modes=modes, seed=a.seed, fixed=fixed)
    if not a.json:
        table = Table(title=f"{a.throws} throws per dart: stuck, mean ± sd distance from the centre (cm)",
                      title_style="bold")
        for col in ("dart", "", "paper (Table III)", *report["modes"]):
            table.add_column(col, justify="right")
        for row in table_rows(report):
            table.add_row(*row)
        err.print(table)
    _emit(report, a.json)
    return 0


def cmd_probe(a) -> int:
    rig = load_rig(a.rig, a.cell)
    if not rig.simulated:
        _confirm_motion(rig, a.yes, "the tactile probe (grasp, lift, tilt 90°)")
    with _session(rig, a.json, out_dir=a.out, verb="probe", seed=a.seed) as s:
        probe = s.probe()
    out = probe.to_dict() | {"frames_per_attitude": FRAMES, "session": str(s.path), "warnings": s.warnings}
    if not a.json:
        for att in out["attitudes"]:
            err.print(f"{att['name']:>3}: ten largest displacements {' '.join(f'{v:.3f}' for v in att['top'])} px "
                      f"({att['found']} markers)")
        err.print(f"session: {s.path}")
    _emit(out, a.json)
    return 0


def cmd_plan(a) -> int:
    rig = load_rig(a.rig, a.cell)
    plan = planner_for(rig).plan(target_from(rig, a.target, a.normal), rig.arm.home_q_rad)
    d = plan.to_dict()
    if a.json:
        _emit(d, True)
    else:
        r = d["release"]
        qd, limit = [abs(x) for x in r["qd"]], rig.arm.model().limits.velocity
        j = max(range(len(qd)), key=lambda i: qd[i] / limit[i])          # the joint nearest its limit
        err.print(f"release at {[round(x, 3) for x in r['position']]} m, {r['speed']:.2f} m/s at "
                  f"{r['elevation_deg']:.0f}°, joint speeds up to {qd[j]:.2f} rad/s (joint {j + 1}, limit "
                  f"{limit[j]:.2f})")
        err.print(f"predicted landing {[round(x, 3) for x in d['predicted_landing']]} m after "
                  f"{d['flight_time_s']:.2f} s; trajectory {d['duration_s']:.2f} s; envelope ok "
                  f"(lowest point {d['envelope']['min_height_m']:.2f} m above the floor)")
        rb = d["robustness"]
        if rb["window_ms"] is not None:
            err.print(f"release window {rb['window_ms'][0]:+.0f}…{rb['window_ms'][1]:+.0f} ms ({rb['source']}): "
                      f"worst landing {rb['worst_m'] * 1e3:.1f} mm off, {rb['sensitivity_mm_per_ms']:.3f} mm/ms")
        elif rb["note"]:
            err.print(rb["note"])
    return 0


def cmd_rig(a) -> int:
    sys.stdout.write(load_rig(a.rig, a.cell).with_backend(a.backend, a.host).to_toml())
    return 0


def cmd_emulate(a) -> int:
    other = {"delta": ("--protective-stop-at", a.protective_stop_at, "--jitter-ms", a.jitter_ms or None),
             "ur5e": ("--stop-at", a.stop_at, "--egm-port", a.egm_port, "--rws-port", a.rws_port)}[a.robot]
    for flag, value in zip(other[::2], other[1::2]):
        if value is not None:
            raise Failed(f"{flag}: not an option of the {a.robot} emulator")
    if a.robot == "delta":
        return _emulate_delta(a)
    from drivers.ur5e.emulator import Faults, parse_version, run
    try:
        parse_version(a.version)
        faults = Faults(drop_at_s=a.drop_at, protective_stop_at_s=a.protective_stop_at,
                        latency_s=a.latency_ms / 1e3, jitter_s=a.jitter_ms / 1e3)
    except ValueError as e:
        raise Failed(str(e)) from None
    if why := host_problem(a.host):
        raise Failed(f"--host: {why}")               # ("" would listen on every interface)
    if a.host in ("0.0.0.0", "::"):
        err.print(f"warning: listening on every interface ({a.host}), not only this machine", soft_wrap=True)
    if a.realtime is not None and not 1 <= a.realtime <= 99:
        raise Failed(f"--realtime {a.realtime}: a SCHED_FIFO priority is 1 to 99")
    if a.cpu is not None and a.cpu not in os.sched_getaffinity(0):
        raise Failed(f"--cpu {a.cpu}: not one of the CPUs this process may use "
                     f"({', '.join(map(str, sorted(os.sched_getaffinity(0))))})")
    rig = load_rig(a.rig, a.cell)
    sim = rig.with_backend("sim")                    # the cell it emulates, simulated
    try:
        run(a.host, a.version, sim.cell(), sim.arm, faults, gripper_output=rig.gripper.output,
            gripper_open_high=rig.gripper.open_level, realtime_priority=a.realtime, cpu=a.cpu)
    except OSError as e:
        raise Failed(f"cannot listen on {a.host}: {e}") from None
    return 0


def _emulate_delta(a) -> int:
    """The IRC5 emulator (drivers.delta.emulator) for the rig's delta, sending EGM where the rig listens."""
    from drivers.delta.emulator.__main__ import main as emulator

    if why := host_problem(a.host):
        raise Failed(f"--host: {why}")
    rig = load_rig(a.rig, a.cell or (None if a.rig else "delta"))
    if robot_kind(rig.arm.type) != "delta":
        raise Failed(f"emulate delta: the rig's arm is {rig.arm.type!r}, not a delta (use --cell delta)")
    argv = ["--host", a.host, "--pc-host", rig.arm.egm_listen, "--egm-port", str(a.egm_port or rig.arm.egm_port),
            "--rws-port", str(a.rws_port or rig.arm.rws_port), "--latency-ms", str(a.latency_ms)]
    argv += ["--rig", a.rig] if a.rig else []
    for flag, value in (("--drop-at", a.drop_at), ("--stop-at", a.stop_at), ("--realtime", a.realtime),
                        ("--cpu", a.cpu)):
        if value is not None:
            argv += [flag, str(value)]
    return emulator(argv)


def cmd_robust_map(a) -> int:
    from throwctl.app import robust_map as rmap
    from throwctl.plan.robust_map import GridSpec
    rig = load_rig(a.rig, a.cell)
    if not (math.isfinite(a.grid) and 0.05 <= a.grid <= 0.5):
        raise Failed(f"--grid {a.grid:g}: a step from 0.05 to 0.5 m")
    if robot_kind(rig.arm.type) != "ur5e":
        raise Failed(f"robust-map: release windows are the UR5e's ([arm] type {rig.arm.type}); the delta's "
                     f"Cartesian throw has its own release phase")
    try:
        spec = GridSpec(distances_m=rmap.parse_pair("--distances", a.distances, 0.3, 10.0),
                        board_heights_m=None if a.heights == "none" else rmap.parse_pair("--heights", a.heights,
                                                                                           0.0, 3.0),
                        step_m=a.grid, floor=not a.no_floor)
        window = None if a.window is None else rmap.parse_pair("--window", a.window, -200.0, 200.0)
        rig = rmap.map_rig(rig, window, a.object)
    except rmap.RobustMapError as e:
        raise Failed(str(e)) from None
    n = len(spec.points(rig.workspace.floor_z_m))
    if n == 0:
        raise Failed("robust-map: no grid points (--no-floor with --heights none)")
    if a.json:
        m = rmap.solve(rig, spec)
    else:
        with _progress("robust map", n) as update:
            m = rmap.solve(rig, spec, lambda i, total, _e: update(i, total))
    digest = m.write(a.out)
    png = Path(a.png) if a.png else Path(a.out).with_suffix(".png")
    rmap.write_heat_map(m, png)
    if a.rrd:
        rmap.write_rerun(m, rig.arm.base_position_m, Path(a.rrd))
    summary = rmap.summary(m)
    _emit({"map": str(a.out), "sha256": digest, "png": str(png), "rrd": a.rrd, "surfaces": summary}, a.json)
    if not a.json:
        for surface, s in summary.items():
            med = s["median_sensitivity_mm_per_ms"]
            err.print(f"{surface}: {s['windows']}/{s['points']} targets with a window"
                      + ("" if med is None else f"; sensitivity median {med:.3f} mm/ms, worst landing error "
                                                f"{s['worst_m'] * 1e3:.1f} mm over the window"))
            for w in s["without"][:5]:
                err.print(f"  none at {w['distance_m']:.2f} m, {w['height_m']:.2f} m: {w['why']}")
        err.print(f"wrote {a.out} (sha256 {digest[:12]}…) and {png}; in the rig: [throw] robust_map = \"{a.out}\"")
    return 0


def cmd_sweep(a) -> int:
    rig = load_rig(a.rig, a.cell)
    targets, objects = parse_targets(a.targets), parse_objects(a.objects)
    variations = parse_variations(a.vary, rig)
    total = len(targets) * len(objects) * len(variations) * a.seeds
    workers = resolve_workers(a.workers, a.address)
    where = "in this process" if workers == 0 else f"on {workers} Ray workers"
    if a.json:
        result = run_sweep(rig, targets, objects, a.seeds, workers, Path(a.out), a.address, mcap=a.mcap,
                           variations=variations)
    else:
        with _progress(f"sweep, {where}", total) as update:
            result = run_sweep(rig, targets, objects, a.seeds, workers, Path(a.out), a.address, update, a.mcap,
                               variations)
        _sweep_summary(result)
    _emit({"throws": [o.to_dict() for o in result.outcomes], "summary": result.summary()}, a.json)
    return 0


def _sweep_summary(result) -> None:
    rows = result.outcomes
    table = Table(title="sweep", title_style="bold")
    varied = any(o.spec.variation for o in rows)
    for col in ("#", "target (m)", "object", *(("rig",) if varied else ()), "seed", "landing (m)", "error (cm)",
                "hit"):
        table.add_column(col, justify="right")
    shown = rows if len(rows) <= 40 else rows[:20] + rows[-20:]
    for o in shown:
        s = o.spec
        rig = (" ".join(f"{k}={v}" for k, v in s.variation),) if varied else ()
        table.add_row(str(s.index), " ".join(f"{x:.2f}" for x in s.target), s.object, *rig, str(s.seed),
                      o.status if o.landing is None else " ".join(f"{x:.3f}" for x in o.landing),
                      "—" if o.error_m is None else f"{o.error_m * 100:.1f}", "yes" if o.hit else "no")
    err.print(table)
    if len(rows) > 40:
        err.print(f"({len(rows) - 40} rows between these; all of them are in {result.results})")
    for o in rows:
        if o.status != "ok":
            err.print(f"throw {o.spec.index} {o.status}: {o.reason}", markup=False, highlight=False, soft_wrap=True)
    sm = result.summary()
    line = f"{sm['ok']} thrown, {sm['refused']} refused, {sm['failed']} failed; hits {sm['hits']}/{sm['ok']}"
    if sm["mean_error_m"] is not None:
        line += f"; mean error {sm['mean_error_m'] * 100:.1f} cm, worst {sm['worst_error_m'] * 100:.1f} cm"
    err.print(f"{line}; {sm['throws_per_s']:.1f} throws/s")
    err.print(f"results: {result.results}")


def cmd_calibrate(a) -> int:
    rig = load_rig(a.rig, a.cell)
    if a.records:
        rig = rig.model_copy(update={"calibration": rig.calibration.model_copy(update={"records_dir": a.records})})
    if a.use_calibration is not None and (a.what != "release-delay" or a.sessions):
        raise Failed("--use-calibration: only for live calibrate release-delay (the one that plans throws)")
    if a.what == "release-delay":
        return _calibrate_release_delay(a, rig)
    if a.what == "residual":
        return _calibrate_residual(a, rig)
    from drivers.registry import Context, open_sensor
    from throwctl.app.calibrate_camera import CalibrationError, run_calibration
    cam = open_sensor(rig.camera, Context(rig.device_set().cell))    # the camera only: the arm is not needed
    if cam is None:
        raise Failed("the rig has no camera: add [camera] type = kinect.sim | kinect.k4a | camera.uvc")
    try:
        out = run_calibration(cam, frames=a.frames, records_dir=rig.calibration.records_dir, rig=rig.name,
                              devices=device_identity(rig, "camera"))
    except CalibrationError as e:
        raise Failed(f"camera calibration failed: {e}", 4) from None
    finally:
        cam.disconnect()
    if a.json:
        _emit(out, True)
    else:
        err.print(f"{out['camera']}: markers {out['ids']} (missing {out['missing_ids']}), reprojection RMS "
                  f"{out['reprojection_rms_px']:.2f} px (max {out['reprojection_max_px']:.2f}), "
                  f"{out['distance_m']:.2f} m from the target; record {out['record']}")
    return 0


def cmd_session(a) -> int:
    from throwctl.app.console import run_console
    rig = load_rig(a.rig, a.cell)
    _confirm_motion(rig, a.yes, "this console")
    path = run_console(rig, out_dir=a.out, progress=_progress, use_calibration=a.use_calibration)
    err.print(f"session: {path}")
    return 0


@contextmanager
def _progress(description: str, total: int):
    """A progress bar for multi-throw work (on stderr, like all human output); yields update(done, total)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=err) as bar:
        task = bar.add_task(description, total=total)
        yield lambda done, n: bar.update(task, completed=done, total=n)


def _opened(path: str):
    """A recorded session, repaired first (into `<stem>.repaired.mcap`, said on stderr) if its writer was
    killed."""
    from throwctl.record.reader import open_session
    log = open_session(path, repair=True)
    if log.repaired is not None:
        err.print(f"{path}: {log.repaired.summary()} → {log.path}", soft_wrap=True)
    return log


def cmd_view(a) -> int:
    from throwctl.view import ViewError, view
    log = _opened(a.session)
    try:
        r = view(log.path, save=a.save, serve=a.serve, port=a.port, web_port=a.web_port)
    except ViewError as e:
        raise Failed(str(e)) from None
    if r.output is not None:
        err.print(f"{r.output}: {r.messages} messages, {r.throws} throws, robot from {r.robot}, "
                  f"{r.seconds:.1f} s")
    return 0


def cmd_replay(a) -> int:
    from throwctl.replay import logged_throw, recorded_rig, replay_perception
    log = _opened(a.session)
    rig = load_rig(a.rig, a.cell) if a.rig or a.cell else recorded_rig(log)
    if a.perception and a.use_calibration is not None:
        raise Failed("--use-calibration: not with --perception (nothing is planned or moved)")
    if a.perception:
        out = replay_perception(log, a.throw if a.throw is not None else logged_throw(log).index, rig)
        if a.json:
            _emit(out, True)
        else:
            diff = "—" if out["difference_m"] is None else f"{out['difference_m'] * 1e3:.2f} mm"
            err.print(f"throw {out['throw']}: re-detected {out['landing']} vs logged {out['logged_landing']} "
                      f"({diff}): {'agree' if out['agree'] else 'DIFFER'}")
        return 0 if out["agree"] else 1
    logged = logged_throw(log, a.throw)
    rig = rig.with_backend(a.backend, a.host)
    _check_calibration(log, rig, a.force, a.use_calibration)
    _confirm_motion(rig, a.yes, f"replaying throw {logged.index} of {Path(a.session).name}")
    with _session(rig, a.json, out_dir=a.out, verb="replay", use_calibration=a.use_calibration) as s:
        r = s.replay(logged, rate=a.rate)
    d = r.to_dict()
    was = logged.landing
    diff = None if r.landing is None or was is None else float(np.linalg.norm(r.landing - was))
    out = d | {"logged_landing": None if was is None else was.tolist(), "difference_m": diff,
               "session": str(s.path), "warnings": s.warnings}
    if a.json:
        _emit(out, True)
    else:
        _summary([r], s.path)
        err.print(f"logged landing {out['logged_landing']}; difference "
                  f"{'—' if diff is None else f'{diff * 1e3:.1f} mm'}")
    return 0


def _check_calibration(log, rig, force: bool, use_calibration: str | None = None) -> None:
    """A replay assumes the cell is calibrated as it was when recorded."""
    from calibration.in_force import in_force
    recorded = log.metadata.get("calibration", {}).get("hash")
    now = in_force(rig, use_calibration=use_calibration).hash
    if recorded != now and not force:
        raise PlanRefused(f"the rig's calibration ({now[:12]}) differs from the recording's "
                          f"({(recorded or 'none')[:12]}); pass --force to replay anyway")


def _calibrate_residual(a, rig) -> int:
    from throwctl.app.calibrate_residual import ResidualError, calibrate_from_sessions, run_live
    try:
        if a.sessions:
            out = calibrate_from_sessions([_opened(p).path for p in a.sessions], rig)
        else:
            if robot_kind(rig.arm.type) != "ur5e":
                raise Failed(f"calibrate residual: the residual corrects the UR5e planner's aim ([arm] type "
                             f"{rig.arm.type})")
            if a.throws < 3:
                raise Failed(f"--throws {a.throws}: a residual needs at least 3")
            _confirm_motion(rig, a.yes, f"{a.throws} calibration throws")
            with _progress("residual throws", a.throws) as update:
                out = run_live(rig, a.throws, a.out, progress=update)
    except ResidualError as e:
        raise Failed(f"residual calibration failed: {e}", 4) from None
    if a.json:
        _emit(out, True)
    else:
        err.print(f"residual from {out['throws']} throws (landings: "
                  f"{', '.join(f'{n} {k}' for k, n in out['landing_sources'].items())}): physics alone missed by "
                  f"{out['mean_miss_m'] * 100:.1f} cm on average, {out['max_miss_m'] * 100:.1f} cm at most; kernel "
                  f"length {out['length_m']:g} m, noise {out['noise_m'] * 1e3:g} mm")
        err.print(f"record {out['record']}: the planner aims with it from the next session (old records are kept)")
    return 0


def _calibrate_release_delay(a, rig) -> int:
    from throwctl.app.calibrate_release import ReleaseDelayError, calibrate_from_sessions, require_calibration, run_live
    try:
        if a.sessions:
            out = calibrate_from_sessions([_opened(p).path for p in a.sessions], rig)
        else:
            require_calibration(a.throws, rig.camera.type != "none")   # before the question, before anything moves
            _confirm_motion(rig, a.yes, f"{a.throws} calibration throws")
            with _progress("calibration throws", a.throws) as update:
                out = run_live(rig, a.throws, a.out, progress=update, on_warning=lambda t: err.print(t),
                               use_calibration=a.use_calibration)
    except ReleaseDelayError as e:
        raise Failed(f"release-delay calibration failed: {e}", 4) from None
    if a.json:
        _emit(out, True)
    else:
        lo, hi = out["ci95_ms"]
        err.print(f"release delay {out['delay_ms']:.2f} ms ± {out['std_ms']:.2f} ms (std of {out['n']} throws; "
                  f"95 % interval {lo:.2f}–{hi:.2f} ms; {out['n_rejected']} rejected)")
        for f in out["throws"]:
            d = "—" if f["delay_s"] is None else f"{f['delay_s'] * 1e3:.2f} ms"
            err.print(f"  throw {f['throw']}: {d}, residual {1e3 * (f['residual_m'] or 0):.1f} mm"
                      f"{'' if f['used'] else '  (rejected: ' + (f['rejected'] or 'outlier') + ')'}")
        prev = out["previous"]
        err.print(f"record {out['record']} (was {prev['release_delay_s'] * 1e3:.1f} ms from "
                  f"{prev['record'] or 'the rig file'}; old records are kept)")
    return 0


def cmd_doctor(a) -> int:
    from throwctl.app.doctor import diagnose, diagnose_egm
    if a.host is not None and (why := host_problem(a.host)):
        raise Failed(f"--host: {why}")
    rig = load_rig(a.rig, a.cell)
    if robot_kind(rig.arm.type) == "delta":
        arm = rig.arm.model_copy(update={"host": a.host}) if a.host else rig.arm
        host, title = f"{arm.host}:{arm.rws_port}", f"ABB controller at {arm.host}:{arm.rws_port}"
        checks = diagnose_egm(arm)
    else:
        if a.host is None:
            raise Failed("--host is required for a UR controller")
        host, title = a.host, f"UR controller at {a.host}"
        checks = diagnose(a.host, rig.gripper.output, rig.gripper.open_level)
    ok = all(c.ok for c in checks)
    if a.json:
        _emit({"host": host, "ok": ok, "checks": [c.to_dict() for c in checks]}, True)
    else:
        table = Table(title=title)
        for col in ("check", "", "detail", "what to do"):
            table.add_column(col)
        for c in checks:
            table.add_row(c.name, "ok" if c.ok else "FAIL", c.detail, c.fix)
        err.print(table)
        err.print("ready for throwctl" if ok else "not ready: fix the FAIL lines above")
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    signals.install()                              # SIGTERM, SIGHUP: stop the arm, close the recording, leave
    handler = {"demo": cmd_demo, "throw": cmd_throw, "plan": cmd_plan, "rig": cmd_rig, "emulate": cmd_emulate,
               "doctor": cmd_doctor, "calibrate": cmd_calibrate, "replay": cmd_replay,
               "session": cmd_session, "view": cmd_view, "sweep": cmd_sweep, "robust-map": cmd_robust_map,
               "probe": cmd_probe, "train": cmd_train, "evaluate": cmd_evaluate}[a.verb]
    as_json = getattr(a, "json", False)
    if as_json:
        _keep_stdout_for_json()
    try:
        return handler(a)
    except Failed as e:
        return _fail(str(e), e.code, as_json)
    except (PlanRefused, RunRefused) as e:
        return _fail(f"refused: {e}", 2, as_json)
    except RigError as e:
        return _fail(f"bad rig: {e}", 2, as_json)
    except ConnectionLost as e:
        _fail(f"{type(e).__name__}: {e}", 3, as_json)
        # The session is closed and recorded. Leave now: ur_rtde's destructors, run at a normal exit, wait on
        # the dead controller and can abort the process.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(3)
    except (SessionLogError, ReplayError, RecordError, SweepError, RayMissing, ProbeError, LearnMissing,
            TrainError, MapError) as e:
        return _fail(str(e), 2, as_json)
    except (DeviceError, RecordingError, DeadlineMissed) as e:
        return _fail(f"{type(e).__name__}: {e}", 3, as_json)
    except KeyboardInterrupt:
        return _fail("interrupted" + (": the arm was stopped and the session closed" if _moves(a) else ""), 130,
                     as_json)


def _moves(a) -> bool:
    """Whether the verb as given moves the arm (what an interruption then stopped)."""
    if a.verb == "calibrate":
        return a.what in ("release-delay", "residual") and not a.sessions
    if a.verb == "replay":
        return not a.perception
    return a.verb in ("demo", "throw", "session", "probe", "train", "evaluate")


if __name__ == "__main__":
    sys.exit(main())
