"""One operator session: rig → devices → recorder → planner → loop. Runs throws and always cleans up.

Every session that moves or simulates is recorded to one MCAP file. The session's `close()` stops the arm and
closes the recording whatever happened before it.
"""
from __future__ import annotations

import itertools
import json
import math
import platform
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from calibration.in_force import in_force
from drivers.base import DeviceError
from drivers.registry import Devices, open_devices
from throwctl import __version__
from throwctl.control.loop import Loop, LoopResult, RunRefused
from throwctl.control.realtime import Realtime
from throwctl.paths import make_folder
from throwctl.plan.envelope import Workspace
from throwctl.plan.flight import Projectile
from throwctl.plan.kinematics import SerialArm
from throwctl.plan.moves import rest_to_rest
from throwctl.plan.throw import PlanRefused, Target, ThrowPlan, ThrowSettings, plan_throw

if TYPE_CHECKING:
    from throwctl.replay import LoggedThrow
from throwctl.plan.trajectory import MotionLimits
from throwctl.perception.capture import observe_landing
from throwctl.perception.messages import AsRecorded
from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_TOPIC
from throwctl.record.writer import Recorder, RecordingError
from throwctl.rig import Rig, parse_rig

FLIGHT_TIMEOUT_S = 3.0     # give up waiting for a landing this long after release
AFTER_LANDING_S = 0.1      # keep recording the object briefly after touch-down


@dataclass(frozen=True)
class ThrowResult:
    index: int
    target: Target
    landing: np.ndarray | None
    landing_source: str
    error_m: float | None
    hit: bool
    planned_t: float
    commanded_t: float | None
    actual_t: float | None
    plan: dict                                  # ThrowPlan.to_dict() of the plan executed (or replayed)
    loop: LoopResult
    landing_truth: np.ndarray | None = None     # the simulation's (or emulator's) own touch-down point
    landing_camera: np.ndarray | None = None    # where the landing camera saw it
    camera: dict | None = None                  # the detection: found, reason, confidence, reward, …
    replay: dict | None = None                  # for a replay: the session and throw it re-executed, the rate

    def unseen_reason(self) -> str | None:
        """Why no landing was seen (None when one was): the camera's reason, or that nothing watched it."""
        if self.landing is not None:
            return None
        if self.camera is not None:
            return self.camera.get("reason") or "the camera did not find it"
        if self.landing_source == "none":
            return "the rig has no landing camera and no simulation to say where it fell"
        if self.actual_t is None:
            return f"{self.landing_source} saw no release: the object stayed in the gripper"
        return f"{self.landing_source} saw no landing within {FLIGHT_TIMEOUT_S:g} s of the release"

    def to_dict(self) -> dict:
        r = self.plan["release"]
        out = {
            "throw": self.index,
            "target": self.target.position.tolist(),
            "landing": _list(self.landing),
            "landing_source": self.landing_source,
            "landing_truth": _list(self.landing_truth),
            "landing_camera": _list(self.landing_camera),
            "camera": self.camera,
            "error_m": self.error_m,
            "hit": self.hit,
            "unseen_reason": self.unseen_reason(),
            "predicted_landing": self.plan["predicted_landing"],
            "release": {"planned_t": self.planned_t, "commanded_t": self.commanded_t, "actual_t": self.actual_t,
                        "shift_s": self.loop.release_shift_s,     # + : commanded later, the arm ran behind
                        **{k: r[k] for k in ("q", "qd", "velocity", "speed", "elevation_deg", "accel_match")}},
            "loop": {"t_start": self.loop.t_start, "cycles": self.loop.cycles,
                     "missed_deadlines": self.loop.missed_deadlines,
                     "max_late_s": self.loop.max_late_s},
        }
        if self.replay is not None:
            out["replay"] = self.replay
        return out


def _list(v: np.ndarray | None) -> list | None:
    return None if v is None else v.tolist()


def plane_error(landing: np.ndarray, target: Target) -> float:
    """Distance from the target centre to the landing, measured in the target plane."""
    d = landing - target.position
    d = d - (d @ target.normal) * target.normal
    return float(np.linalg.norm(d))


def target_from(rig: Rig, position=None, normal=None) -> Target:
    t = rig.target
    n = np.asarray(normal if normal is not None else t.normal, float)
    norm = float(np.linalg.norm(n))
    return Target(position=np.asarray(position if position is not None else t.position_m, float),
                  normal=n / norm if norm > 0 else n, radius=t.radius_m)     # (a zero normal: refused by the plan)


class Planner:
    """The rig's planning model: kinematics, limits, workspace, projectile and calibration. Pure."""

    def __init__(self, rig: Rig, calibration: dict | None = None):
        """`calibration`: the values in force (calibration.in_force(rig).values); None: the rig file's."""
        a = rig.arm
        from drivers.ur5e import spec  # the UR5e's published limits and DH table
        cal = {"release_delay_s": rig.calibration.release_delay_s, "tracking_lag_s": rig.calibration.tracking_lag_s,
               **(calibration or {})}
        self.arm = SerialArm.ur5e(base_position=a.base_position_m, tool_length=a.tool_length_m)
        self.velocity_limit = spec.VELOCITY_LIMIT_RAD_S.copy()
        t = rig.throw
        self.settings = ThrowSettings(
            release_points=np.array(t.release_points_m), seed_q=np.array(t.seed_q_rad),
            elevations_rad=tuple(math.radians(e) for e in t.elevations_deg),
            motion=MotionLimits(self.velocity_limit * a.speed_fraction, np.array(a.max_acceleration_rad_s2),
                                np.array(a.max_jerk_rad_s3)),
            approach_speed=t.approach_speed, windup_margin=t.windup_margin, period_s=a.period_s,
            tracking_lag_s=cal["tracking_lag_s"], release_delay_s=cal["release_delay_s"])
        w = rig.workspace
        self.workspace = Workspace(base_position=np.array(a.base_position_m), floor_z=w.floor_z_m,
                                   min_clearance=w.min_clearance_m, fence_radius=w.fence_radius_m,
                                   base_keepout_radius=w.base_keepout_radius_m)
        p = rig.projectile
        if p.shape == "box":      # drag on surface / 4, touch-down mid-way in its contact distances (Projectile.box)
            self.projectile = Projectile.box(p.mass_kg, p.size_m, p.drag_coefficient, w.air_density_kg_m3)
        else:
            self.projectile = Projectile(mass_kg=p.mass_kg, radius_m=p.radius_m,
                                         drag_coefficient=p.drag_coefficient, air_density_kg_m3=w.air_density_kg_m3)

    def plan(self, target: Target, q_now) -> ThrowPlan:
        return plan_throw(self.arm, target, np.asarray(q_now, float), self.settings, self.projectile,
                          self.workspace, self.velocity_limit)


class _Holding:
    """A clock for the camera: while it waits, the loop keeps the arm at rest at q, at control rate, recorded."""

    def __init__(self, loop: Loop, clock, q: list, tag: int):
        self.loop, self.clock, self.tag = loop, clock, tag
        zero = [0.0] * len(q)
        self.setpoint = (q, zero, zero)

    def now(self) -> float:
        return self.clock.now()

    def run(self, duration: float, **kw) -> LoopResult:
        return self.loop.run(lambda _t: self.setpoint, duration, tag=self.tag, **kw)

    def wait_until(self, t: float) -> None:
        if t > self.clock.now():
            self.run(t - self.clock.now())


def session_path(out_dir: Path, verb: str) -> Path:
    """The first free name for a new session file in `out_dir` (made if needed). Only creating the file takes
    the name: the Recorder does, exclusively, and Session tries the next free name if another session (this
    process or another, started in the same second) took it first."""
    why = make_folder(out_dir)
    if why:
        raise RecordingError(f"cannot create the session folder {out_dir}: {why}")
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    for n in itertools.count():
        path = out_dir / f"{stamp}-{verb}{f'-{n}' if n else ''}.mcap"
        if not path.exists():
            return path
    raise AssertionError("unreachable")


def _versions() -> dict[str, str]:
    import importlib.metadata as md
    out = {"throwctl": __version__, "python": platform.python_version()}
    for pkg in ("mujoco", "ruckig", "mcap", "numpy", "ur-rtde", "rerun-sdk"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


class Session:
    def __init__(self, rig: Rig, *, out_dir: Path | str = "logs", verb: str = "session",
                 seed: int | None = None, profile: bool = False):
        if seed is not None and rig.sim is not None:   # validated like a rig file's (a negative seed is refused)
            data = rig.model_dump()
            data["sim"]["seed"] = seed
            rig = parse_rig(data, "command line")
        self.rig = rig
        self.calibration = in_force(rig)              # latest matching records, else the rig file's values
        self.warnings: list[str] = list(self.calibration.warnings)   # for the CLI to print at start
        self.planner = Planner(rig, self.calibration.values)
        self.devices: Devices = open_devices(rig.model_dump())
        meta = {
            "session": {"verb": verb, "rig": rig.name, "started": datetime.now().isoformat(timespec="seconds"),
                        "clock": "sim" if rig.simulated else "robot",
                        "seed": str(rig.sim.seed) if rig.sim else ""},
            "versions": _versions(),
            "backends": dict(self.devices.backends),
            "calibration": {k: v if isinstance(v, str) else json.dumps(v)
                            for k, v in self.calibration.metadata().items()},
        }
        try:
            self.recorder = self._recorder(Path(out_dir), verb, meta)
        except BaseException:
            self.devices.close()
            raise
        # [arm] realtime: SCHED_FIFO for the loop on a real arm; never for a lock-step sim (CPU-bound, it would
        # starve the machine)
        self.loop = Loop(self.devices.arm, self.devices.gripper, self.devices.clock,
                         record=self.recorder.write, max_missed_streak=rig.arm.missed_deadline_streak,
                         realtime=None if rig.simulated else Realtime.for_arm(rig.arm))
        t0 = self.devices.clock.now()
        for text in self.warnings:                     # a missing or mismatched record is said at start
            self.recorder.write("/log", t0, {"t": t0, "level": "warning", "text": text})
        self.profile = profile
        self.throws: list[ThrowResult] = []
        self._started = 0      # throws begun (their plan recorded): one stopped early keeps its index
        self._closed = False

    def _recorder(self, out_dir: Path, verb: str, meta: dict) -> Recorder:
        """The session's Recorder on a new file of its own (self.path)."""
        rig = self.rig
        while True:
            self.path = session_path(out_dir, verb)
            try:
                return Recorder(self.path, meta, attachments={"rig.toml": rig.to_toml().encode()},
                                arm={"base_position": list(rig.arm.base_position_m),
                                     "tool_length": rig.arm.tool_length_m})
            except FileExistsError:            # another session took the name since: the next free one
                continue
            except OSError as e:
                raise RecordingError(f"cannot create the session file {self.path}: {e.strerror or e}") from e

    # ------------------------------------------------------------------ verbs
    @property
    def next_index(self) -> int:
        """The index the next throw gets (moves before it carry it too)."""
        return self._started

    def _begin(self, t_now: float, message: dict) -> int:
        """Record a throw's plan; the throw has its index from then on, whether it completes or not."""
        index = self._started
        self.recorder.write("/throw/plan", t_now, {"t": t_now, "throw": index, **message})
        self._started += 1
        return index

    def plan(self, target: Target) -> ThrowPlan:
        return self.planner.plan(target, self.devices.arm.state().q)

    def throw(self, target: Target) -> ThrowResult:
        t_now = self.devices.clock.now()
        try:
            plan = self.plan(target)                   # refuses before anything moves
        except PlanRefused as e:
            self.recorder.write("/log", t_now, {"t": t_now, "level": "error",
                                                "text": f"throw {self.next_index} refused: {e}"})
            raise
        plan_dict = plan.to_dict()
        index = self._begin(t_now, {"plan": plan_dict})
        traj = plan.trajectory
        with self._abort_logged(index):
            return self._execute(index, target, traj.sample, traj.duration, plan.t_release_command,
                                 plan.t_release_measured, plan_dict)

    def replay(self, logged: "LoggedThrow", rate: float = 1.0) -> ThrowResult:
        """Re-execute a logged throw's commanded setpoints (no re-planning) at `rate`, after easing in from the
        arm's state to the logged start state. Everything is checked against the envelope before it moves."""
        from throwctl.replay import replayed
        t_now = self.devices.clock.now()
        p = self.planner
        try:
            motion = replayed(logged, rate, p.arm, p.velocity_limit, p.settings.motion, p.workspace)
            approach = self._move(logged.q[0], "the ease-in to the logged start state")
        except PlanRefused as e:
            self.recorder.write("/log", t_now, {"t": t_now, "level": "error", "text": f"replay refused: {e}"})
            raise
        info = {"session": str(logged.source), "throw": logged.index, "rate": rate}
        index = self._begin(t_now, {"plan": logged.plan, "replay": info})
        with self._abort_logged(index):
            if approach is not None:
                self.loop.run(approach.sample, approach.duration, tag=index)
            return self._execute(index, logged.target, motion.sample, motion.duration, motion.t_open,
                                 motion.t_release_measured, logged.plan, replay=info)

    def move_to(self, q, what: str = "the move") -> None:
        """A checked rest-to-rest move (e.g. home) through the loop: recorded, and stopped by Ctrl-C."""
        move = self._move(q, what)
        if move is not None:
            with self._abort_logged(self.next_index, what):
                self.loop.run(move.sample, move.duration, tag=self.next_index)

    def _move(self, q, what: str):
        p = self.planner
        return rest_to_rest(self.devices.arm.state().q, q, p.settings.motion, p.arm, p.velocity_limit,
                            p.workspace, what)

    def _execute(self, index: int, target: Target, sample, duration: float, t_open: float | None,
                 t_release_measured: float, plan: dict, replay: dict | None = None) -> ThrowResult:
        """Stream the setpoints, fire the release, hold until landed, see where it landed, record it all."""
        dev, truth, rec = self.devices, self.devices.truth, self.recorder
        if truth is not None:                          # a simulated cell: place the board or bin
            truth.set_target(target.position, target.normal, target.radius, self.rig.target.sticky)
            truth.begin_throw(replay["throw"] if replay else index)
        if not dev.gripper.state().holding:
            t_close = dev.gripper.close()
            rec.write("/gripper/command", t_close, {"t": t_close, "throw": index, "command": "close"})
        cam_cfg = self.rig.camera
        # the detector sees the recorded (JPEG) pixels, so perception replays on the recording agree with it
        cam = None if dev.camera is None else AsRecorded(dev.camera, cam_cfg.jpeg_quality)
        reference = None
        if cam is not None:                            # the target as it is before the throw
            reference = cam.capture()
            rec.write(IMAGE_TOPIC, reference.t, cam.message(reference, index, "reference"))

        in_flight = {"released": False}

        def observe(t: float) -> None:
            if truth is None or truth.holding:
                return
            if not in_flight["released"]:
                in_flight["released"] = True
                rec.write("/gripper/release", truth.released_t,
                          {"t": truth.released_t, "throw": index, "source": truth.source})
            pos, quat = truth.projectile_pose()
            rec.write("/projectile/pose", t, {"t": t, "throw": index, "position": pos.tolist(),
                                              "orientation_wxyz": quat.tolist()})

        # the open is timed on the measured arm: where it is on its trajectory, not only the robot's clock
        res = self.loop.run(sample, duration, t_open=t_open, lag_s=plan["tracking_lag_s"], on_cycle=observe,
                            profile=self.profile, tag=index)
        # Hold the final pose (still at control rate, still recorded) until the object has landed.
        q_end = list(sample(duration)[0])

        settle = cam_cfg.settle_s if cam is not None else AFTER_LANDING_S

        def landed(_s) -> bool:
            if truth is None:                          # no ground truth: wait out the predicted flight
                return dev.clock.now() >= res.t_start + t_release_measured + plan["flight_time_s"] + settle
            if truth.landing is not None:
                return dev.clock.now() >= truth.landing.t + settle
            return truth.released_t is not None and dev.clock.now() > truth.released_t + FLIGHT_TIMEOUT_S

        hold = _Holding(self.loop, dev.clock, q_end, index)
        if not landed(None):
            hold.run(FLIGHT_TIMEOUT_S + 1.0, until=landed, on_cycle=observe)
        landing_truth = None if truth is None or truth.landing is None else truth.landing.point
        detection = landing_camera = None
        if cam is not None:
            detection = self._detect_landing(cam, hold, reference, target, index, landing_truth)
            landing_camera = detection.point_world if detection.found else None
        landing = landing_camera if cam is not None else landing_truth
        err = None if landing is None else plane_error(landing, target)
        result = ThrowResult(
            index=index, target=target, landing=landing,
            landing_source=cam.name if cam is not None else (truth.source if truth else "none"),
            error_m=err, hit=err is not None and err <= target.radius,
            planned_t=res.t_start + t_release_measured, commanded_t=res.t_open_command,
            actual_t=None if truth is None else truth.released_t, plan=plan, loop=res,
            landing_truth=landing_truth, landing_camera=landing_camera,
            camera=None if detection is None else detection.to_dict(), replay=replay)
        t_end = dev.clock.now()
        rec.write("/throw/result", t_end, {"t": t_end, "throw": index, "result": result.to_dict()})
        rec.write("/loop/stats", t_end, {"t": t_end, "throw": index, "cycles": res.cycles,
                                         "missed_deadlines": res.missed_deadlines, "max_late_s": res.max_late_s})
        rec.flush()
        self.throws.append(result)
        return result

    @contextmanager
    def _abort_logged(self, index: int, what: str | None = None):
        """Whatever ends a throw early (Ctrl-C, a fault) stops the arm and is said in the session's record. The
        loop stops the arm itself when it is running; this covers the rest of the throw (capture, holding). A run
        the loop refused before its first setpoint (RunRefused) is logged as refused, with no stop."""
        try:
            yield
        except BaseException as e:
            refused = isinstance(e, RunRefused)         # refused before its first setpoint: nothing to stop
            if not refused:
                try:
                    self.devices.arm.stop()            # idempotent; a driver with a dead link does nothing
                except DeviceError:
                    pass
            try:
                t = self.devices.clock.now()           # ur_rtde keeps its last values on a dead link
            except DeviceError:
                t = 0.0
            why = "interrupted" if isinstance(e, KeyboardInterrupt) else f"{type(e).__name__}: {e}"
            text = f"refused: {e}" if refused else f"aborted, arm stopped: {why}"
            self.recorder.write("/log", t, {"level": "error", "text": f"{what or f'throw {index}'} {text}"})
            raise

    def _detect_landing(self, cam, hold: "_Holding", reference, target: Target, index: int, truth_point):
        """Frames after the landing (the arm held and recorded meanwhile), the detection, all recorded."""
        rec, cfg = self.recorder, self.rig.camera
        detection, cal, frames = observe_landing(cam, hold, reference, target, self.rig.projectile,
                                                 n=cfg.frames_after, gap_s=cfg.frame_gap_s)
        for f in frames:
            rec.write(IMAGE_TOPIC, f.t, cam.message(f, index, "after"))
        if cal is not None:
            rec.write(CALIBRATION_TOPIC, reference.t, {"t": reference.t, "throw": index,
                                                       "calibration": cal.to_dict()})
        t = self.devices.clock.now()
        err = (None if truth_point is None or not detection.found
               else float(np.linalg.norm(detection.point_world - truth_point)))
        rec.write(DETECTION_TOPIC, t, {"t": t, "throw": index, "detection": detection.to_dict(),
                                       "truth": _list(truth_point), "error_m": err})
        return detection

    # ------------------------------------------------------------------ lifetime
    def close(self):
        if self._closed:
            return self.stats
        self._closed = True
        try:
            self.devices.arm.stop()
            self.devices.close()
        finally:
            self.stats = self.recorder.close()
        return self.stats

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

