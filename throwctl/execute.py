"""The throw executor: a planned (or replayed) motion → the loop → the release → the landing → a `ThrowResult`.

It runs on a set of open devices and needs no session: the session, calibration, the benches (recording off)
and, later, a Gymnasium environment and batch workers use it the same way. Recording is a `record(topic, t,
message)` callable, or nothing (`record=None`: not even the loop's joint states are kept). The motion reaches
the loop as the object it is (a `ThrowPlan`, a replay's `ReplayMotion`): anything with the `Motion` shape.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from drivers.base import Camera, Frame, Landing
from drivers.registry import Devices
from throwctl.control.loop import Loop, LoopResult, Record, discard
from throwctl.control.realtime import Realtime
from throwctl.perception.capture import burst_times, capture_burst, observe_landing
from throwctl.perception.impact import arrival_velocity, detect_impact_for_throw
from throwctl.perception.messages import AsRecorded
from throwctl.plan.throw import Target
from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_TOPIC

FLIGHT_TIMEOUT_S = 3.0     # give up waiting for a landing this long after release
AFTER_LANDING_S = 0.1      # keep recording the object briefly after touch-down
HOLD_MARGIN_S = 0.5        # hold this long past the predicted landing before looking again


class Motion(Protocol):
    """What the executor streams for one throw: a setpoint per instant and the release's timing on it."""

    duration: float               # s of trajectory time
    t_release_command: float      # trajectory time at which to tell the gripper to open
    t_release_measured: float     # trajectory time at which the measured arm passes the release state
    tracking_lag_s: float         # setpoint → measured motion, as planned
    flight_time_s: float          # predicted, release to landing

    def sample(self, t: float) -> tuple: ...

    def to_dict(self) -> dict:
        """The plan as recorded (ThrowPlan.to_dict())."""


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
    impact: Landing | None = None               # the simulation's touch-down of a dart: its attitude, whether it stuck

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
            "robustness": self.plan.get("robustness"),        # None: a plan without (DartBot's base throw)
            "aim": self.plan.get("aim"),
            "release": {"planned_t": self.planned_t, "commanded_t": self.commanded_t, "actual_t": self.actual_t,
                        "shift_s": self.loop.release_shift_s,     # + : commanded later, the arm ran behind
                        **{k: r[k] for k in ("q", "qd", "velocity", "speed", "elevation_deg", "accel_match")}},
            "loop": {"t_start": self.loop.t_start, "cycles": self.loop.cycles,
                     "missed_deadlines": self.loop.missed_deadlines,
                     "max_late_s": self.loop.max_late_s},
        }
        if self.impact is not None:
            out["impact"] = {"face_angle_deg": self.impact.face_angle_deg, "stuck": self.impact.held,
                             "surface": self.impact.surface}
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


def target_from(rig, position=None, normal=None, sticky: bool | None = None) -> Target:
    """The rig's target, or one at `position` facing `normal` (normalised; a zero normal is refused by the
    plan), holding what lands on it as the rig's target does unless `sticky` says otherwise."""
    t = rig.target
    n = np.asarray(normal if normal is not None else t.normal, float)
    norm = float(np.linalg.norm(n))
    return Target(position=np.asarray(position if position is not None else t.position_m, float),
                  normal=n / norm if norm > 0 else n, radius=t.radius_m,
                  sticky=t.sticky if sticky is None else sticky)


class Executor:
    """Runs throws and moves on one set of open devices through one control loop.

    `camera`: the landing camera (None: the landing is the simulation's truth where there is one). The rig gives
    the camera's settings and the object's shape."""

    def __init__(self, devices: Devices, rig, *, camera: Camera | None = None, record: Record | None = None,
                 realtime: Realtime | None = None, profile: bool = False):
        self.devices, self.rig, self.profile = devices, rig, profile
        self.record = discard if record is None else record
        self.camera = None if camera is None else AsRecorded(camera, rig.camera.jpeg_quality)
        self.loop = Loop(devices.arm, devices.gripper, devices.clock, record=self.record,
                         max_missed_streak=rig.arm.missed_deadline_streak, realtime=realtime)

    def move(self, motion, tag: int) -> LoopResult:
        """Stream a motion with no release (a move home, a replay's ease-in): `motion.sample`, `.duration`."""
        return self.loop.run(motion.sample, motion.duration, tag=tag)

    def grip(self, command: str, tag: int) -> float:
        """The gripper told to "close" (grasp), "open" (release) or "loosen", recorded; the command's time. (A
        throw's release is the loop's, timed on the measured arm.)"""
        gripper = self.devices.gripper
        t = {"close": gripper.grasp, "open": gripper.release, "loosen": gripper.loosen}[command]()
        self.record("/gripper/command", t, {"t": t, "throw": tag, "command": command})
        return t

    def regrasp(self, shift_m: float, tilt_rad: float, tag: int) -> float:
        """The object grasped again `shift_m` along it and turned `tilt_rad` about the closing axis from where it
        was last grasped (Gripper.regrasp), recorded; the command's time."""
        t = self.devices.gripper.regrasp(shift_m, tilt_rad)
        self.record("/gripper/command", t, {"t": t, "throw": tag, "command": "regrasp", "shift_m": shift_m,
                                            "tilt_rad": tilt_rad})
        return t

    def hold(self, q, seconds: float, tag: int, **run) -> LoopResult:
        """Keep the arm at rest at q for `seconds` at control rate (recorded like any run)."""
        zero = [0.0] * len(q)
        setpoint = (list(q), zero, zero)
        return self.loop.run(lambda _t: setpoint, seconds, tag=tag, **run)

    def throw(self, index: int, target: Target, motion: Motion, *, replay: dict | None = None,
              keep_states: bool = False) -> ThrowResult:
        """Stream the motion, fire the release, hold until landed, see where it landed, record it all.
        `replay`: what a replay re-executes (its throw's randomness is drawn again); `keep_states`: the result's
        loop holds every measured state of the throw's run."""
        dev, truth, rec, cam = self.devices, self.devices.truth, self.record, self.camera
        plan = motion.to_dict()
        if truth is not None:                          # a simulated cell: place the board or bin
            truth.set_target(target.position, target.normal, target.radius, target.sticky)
            truth.begin_throw(replay["throw"] if replay else index)
        if not dev.gripper.state().holding:
            self.grip("close", index)
        if self.rig.gripper.loosen_at_start:           # the object pivots in the fingers from here on
            self.grip("loosen", index)
        reference = None
        if cam is not None:                            # the target as it is before the throw
            reference = cam.capture()
            rec(IMAGE_TOPIC, reference.t, cam.message(reference, index, "reference"))

        released = False

        def observe(t: float) -> None:
            nonlocal released
            if truth is None or truth.holding:
                return
            if not released:
                released = True
                rec("/gripper/release", truth.released_t, {"t": truth.released_t, "throw": index,
                                                           "source": truth.source})
            pos, quat = truth.projectile_pose()
            rec("/projectile/pose", t, {"t": t, "throw": index, "position": pos.tolist(),
                                        "orientation_wxyz": quat.tolist()})

        # the open is timed on the measured arm: where it is on its trajectory, not only the robot's clock
        res = self.loop.run(motion.sample, motion.duration, t_open=motion.t_release_command,
                            lag_s=motion.tracking_lag_s, on_cycle=observe, profile=self.profile, tag=index,
                            keep_states=keep_states)
        q_end = list(motion.sample(motion.duration)[0])
        burst = [] if cam is None else self._burst(motion, res, target, q_end, index, observe)
        settle = self.rig.camera.settle_s if cam is not None else AFTER_LANDING_S
        t_landed = res.t_start + motion.t_release_measured + motion.flight_time_s + settle

        def landed(_s) -> bool:
            if truth is None:                          # no ground truth: wait out the predicted flight
                return dev.clock.now() >= t_landed
            if truth.landing is not None:
                return dev.clock.now() >= truth.landing.t + settle
            return truth.released_t is not None and dev.clock.now() > truth.released_t + FLIGHT_TIMEOUT_S

        # the final pose held (still at control rate, still recorded) until the object has landed: for the
        # predicted rest of the flight and a margin first (a run is checked and journaled whole before it starts,
        # and a hold sized for the worst case made most of a throw's rows for nothing), then, not landed yet, as
        # long as a landing can still come
        for seconds in (t_landed - dev.clock.now() + HOLD_MARGIN_S, FLIGHT_TIMEOUT_S + 1.0):
            if landed(None):
                break
            self.hold(q_end, min(max(seconds, 0.0), FLIGHT_TIMEOUT_S + 1.0), index, until=landed, on_cycle=observe)
        landing_truth = None if truth is None or truth.landing is None else truth.landing.point
        detection = landing_camera = None
        if cam is not None:
            arrival = arrival_velocity(plan["release"]["velocity"], motion.flight_time_s)
            detection = self._detect_landing(lambda s: self.hold(q_end, s, index), reference, target, index,
                                             landing_truth, burst, arrival)
            landing_camera = detection.point_world if detection.found else None
        landing = landing_camera if cam is not None else landing_truth
        err = None if landing is None else plane_error(landing, target)
        # a dart's attitude at the touch (a dart is a hit only when the board held it)
        impact = None if truth is None or truth.landing is None or truth.landing.face_angle_deg is None \
            else truth.landing
        result = ThrowResult(
            index=index, target=target, landing=landing,
            landing_source=cam.name if cam is not None else (truth.source if truth else "none"),
            error_m=err, hit=err is not None and err <= target.radius and (impact is None or impact.held),
            planned_t=res.t_start + motion.t_release_measured, commanded_t=res.t_open_command,
            actual_t=None if truth is None else truth.released_t, plan=plan, loop=res,
            landing_truth=landing_truth, landing_camera=landing_camera,
            camera=None if detection is None else detection.to_dict(), replay=replay, impact=impact)
        t_end = dev.clock.now()
        rec("/throw/result", t_end, {"t": t_end, "throw": index, "result": result.to_dict()})
        rec("/loop/stats", t_end, {"t": t_end, "throw": index, "cycles": res.cycles,
                                   "missed_deadlines": res.missed_deadlines, "max_late_s": res.max_late_s})
        return result

    def _burst(self, motion: Motion, res: LoopResult, target: Target, q_end, index: int, observe) -> list[Frame]:
        """On a target that does not hold what lands on it, frames at the camera's burst rate round the predicted
        touch-down, the arm held (and the object's flight recorded) between them. Timed as the real cell can: the
        open command's time, the plan's release delay and flight time."""
        cfg = self.rig.camera
        if target.sticky or not cfg.burst_frames or res.t_open_command is None:
            return []
        t_touch = (res.t_open_command + (motion.t_release_measured - motion.t_release_command)
                   + motion.flight_time_s)
        return capture_burst(self.camera, lambda s: self.hold(q_end, s, index, on_cycle=observe),
                             self.devices.clock.now, burst_times(t_touch, cfg.burst_frames, cfg.burst_rate))

    def _detect_landing(self, wait: Callable[[float], None], reference, target: Target, index: int, truth_point,
                        burst: list[Frame], arrival: np.ndarray):
        """The touch-down from the burst when there is one; else, or when it shows none, frames after the landing
        (the arm held and recorded between them) and where the object lies. The detection, all recorded."""
        rec, cam, cfg = self.record, self.camera, self.rig.camera
        cal = impact = None
        for f in burst:
            rec(IMAGE_TOPIC, f.t, cam.message(f, index, "burst"))
        if burst:
            impact, cal = detect_impact_for_throw(cam, reference, burst, None, target, self.rig.projectile,
                                                  arrival=arrival)
        if impact is not None and impact.found:
            detection = impact
        else:
            detection, cal, frames = observe_landing(cam, wait, reference, target, self.rig.projectile,
                                                     calibration=cal, n=cfg.frames_after, gap_s=cfg.frame_gap_s)
            for f in frames:
                rec(IMAGE_TOPIC, f.t, cam.message(f, index, "after"))
            if impact is not None:                     # where it rests, and why not where it touched
                detection = dataclasses.replace(detection, impact={**(impact.impact or {}), "reason": impact.reason})
        if cal is not None:
            rec(CALIBRATION_TOPIC, reference.t, {"t": reference.t, "throw": index, "calibration": cal.to_dict()})
        t = self.devices.clock.now()
        err = (None if truth_point is None or not detection.found
               else float(np.linalg.norm(detection.point_world - truth_point)))
        rec(DETECTION_TOPIC, t, {"t": t, "throw": index, "detection": detection.to_dict(),
                                 "truth": _list(truth_point), "error_m": err})
        return detection
