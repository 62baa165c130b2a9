"""Replaying a logged throw: re-execute its commanded setpoints, or re-run perception on its logged frames.

A replay never re-plans: it streams the setpoints the loop sent (recorded at control rate on
`/arm/joint_state/commanded`, tagged with their throw) and opens the gripper at the release command time the
loop was given. Before anything moves, the setpoints (time-scaled by `--rate`) go through the same envelope
check as a plan — joint limits, speed and acceleration limits, floor, fence, base keep-out — and the ease-in
from the arm's present state to the logged start state is a checked move (throwctl.plan.moves).

In simulation the sim draws throw N's release jitter from (seed, N), so replaying throw N with the logged
seed reproduces its landing.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from throwctl.plan.throw import PlanRefused, Target
from throwctl.record.reader import SessionLog
from throwctl.record.topics import CALIBRATION_TOPIC, DETECTION_TOPIC, IMAGE_TOPIC
from throwctl.rig import Rig, RigError, parse_rig


MIN_RATE = 0.05


class ReplayError(ValueError):
    """The recording cannot be replayed as asked (no such throw, incomplete setpoints, …); one line."""


@dataclass(frozen=True)
class LoggedThrow:
    """Everything needed to re-execute one recorded throw."""

    source: Path
    index: int
    period_s: float
    q: np.ndarray           # (n, 6) commanded setpoints, one per control period from the throw's first cycle
    qd: np.ndarray
    qdd: np.ndarray
    plan: dict              # the logged ThrowPlan.to_dict()
    target: Target
    result: dict            # the logged ThrowResult.to_dict()

    @property
    def landing(self) -> np.ndarray | None:
        """Where the logged throw landed; None when it was not seen (or the file says something that is not a
        point: a NaN written as null, a mangled value)."""
        try:
            p = np.asarray(self.result.get("landing"), float)
        except (TypeError, ValueError):
            return None
        return p if p.shape == (3,) and np.all(np.isfinite(p)) else None


def recorded_rig(log: SessionLog) -> Rig:
    """The rig the session was recorded with (its `rig.toml` attachment)."""
    text = log.attachments.get("rig.toml")
    if text is None:
        raise ReplayError(f"{log.path}: the recording holds no rig.toml; pass --rig")
    try:
        return parse_rig(tomllib.loads(text.decode()), f"{log.path.name}:rig.toml")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise RigError(f"{log.path.name}:rig.toml: not valid TOML: {e}") from None


def complete_throws(log: SessionLog) -> list[int]:
    return sorted({m["throw"] for m in log.messages("/throw/result")})


def logged_throw(log: SessionLog, index: int | None = None) -> LoggedThrow:
    """Throw `index` of the session (default: its last complete throw)."""
    done = complete_throws(log)
    if index is None:
        if not done:
            raise ReplayError(f"{log.path}: no complete throw to replay (no /throw/result in the file)")
        index = done[-1]
    if index not in done:
        raise ReplayError(f"{log.path}: throw {index} did not complete in this recording (complete throws: "
                          f"{', '.join(map(str, done)) or 'none'})")
    try:
        return _logged_throw(log, index)
    except ReplayError:
        raise
    except (KeyError, TypeError, IndexError, ValueError, AttributeError, StopIteration) as e:
        raise ReplayError(f"{log.path}: throw {index} is not recorded as throwctl records it ({type(e).__name__}: "
                          f"{e}); was the file written by something else, or edited?") from e


def _logged_throw(log: SessionLog, index: int) -> LoggedThrow:
    plan_msg = next(m for m in log.messages("/throw/plan") if m["throw"] == index)
    result = next(m["result"] for m in log.messages("/throw/result") if m["throw"] == index)
    plan = plan_msg["plan"]
    # the throw's own cycles start at its loop's first instant: a move before it (the console's `home`, a
    # replay's ease-in) carries its tag too (files before t_start was recorded: all the tagged cycles)
    t_start = result.get("loop", {}).get("t_start", -math.inf)
    cmds = [m for m in log.messages("/arm/joint_state/commanded")
            if m.get("throw") == index and m["t"] >= t_start - 1e-9]
    if len(cmds) < 2:
        raise ReplayError(f"{log.path}: throw {index} has no commanded setpoints (recorded before format 2?)")
    t = np.array([m["t"] for m in cmds])
    period = float(np.median(np.diff(t)))
    n = int(round(plan["duration_s"] / period)) + 1
    # the throw's own trajectory: its first n cycles (the hold until landing follows with the same tag)
    if len(cmds) < n or not np.allclose(np.diff(t[:n]), period, atol=1e-6):
        raise ReplayError(f"{log.path}: throw {index}'s setpoints are incomplete or irregular "
                          f"({len(cmds)} of {n} control periods recorded)")
    tgt = plan["target"]
    target = Target(position=np.array(tgt["position"]), normal=np.array(tgt["normal"]), radius=tgt["radius"])
    joints = len(plan["release"]["q"])                  # the arm's, as it planned the throw
    q, qd, qdd = (_setpoints(log, index, cmds[:n], key, joints) for key in ("q", "qd", "qdd"))
    return LoggedThrow(source=log.path, index=index, period_s=period, q=q, qd=qd, qdd=qdd, plan=plan, target=target,
                       result=result)


def _setpoints(log: SessionLog, index: int, cmds: list[dict], key: str, joints: int) -> np.ndarray:
    """One field of the logged setpoints as an (n, joints) array. A JSON null (how a NaN is written) reads as
    NaN, which the envelope check then refuses with the joint and the time; a ragged or missing field is a
    ReplayError here."""
    try:
        values = np.array([m[key] for m in cmds], float)
    except (KeyError, TypeError, ValueError) as e:
        raise ReplayError(f"{log.path}: throw {index}'s commanded {key!r} cannot be read as joint values: {e}") from e
    if values.ndim != 2:
        raise ReplayError(f"{log.path}: throw {index}'s commanded {key!r} is not one list of joint values per cycle")
    if values.shape[1] != joints:
        raise ReplayError(f"{log.path}: throw {index}'s commanded {key!r} has {values.shape[1]} joint values per "
                          f"cycle; the arm that planned it has {joints}")
    return values


@dataclass(frozen=True)
class ReplayMotion:
    """The logged setpoints as the loop will stream them at `rate` (time scaled by 1/rate)."""

    logged: LoggedThrow
    rate: float

    @property
    def duration(self) -> float:
        return (len(self.logged.q) - 1) * self.logged.period_s / self.rate

    @property
    def t_release_command(self) -> float:
        return self.logged.plan["t_release_command"] / self.rate

    @property
    def t_release_measured(self) -> float:
        return self.logged.plan["t_release_measured"] / self.rate

    @property
    def tracking_lag_s(self) -> float:
        # the arm's lag is its own, whatever the rate: the logged value, unscaled
        return self.logged.plan["tracking_lag_s"]

    @property
    def flight_time_s(self) -> float:
        return self.logged.plan["flight_time_s"]

    def to_dict(self) -> dict:
        """The plan the logged throw was executed with (a replay re-executes it; nothing is re-planned)."""
        return self.logged.plan

    def sample(self, t: float) -> tuple[list, list, list]:
        lg, r = self.logged, self.rate
        u = min(max(t * r / lg.period_s, 0.0), len(lg.q) - 1.0)
        k = int(round(u))
        if abs(u - k) < 1e-6:           # on a logged cycle (always at rate 1): the setpoint exactly as sent
            return (lg.q[k].tolist(), (lg.qd[k] * r).tolist(), (lg.qdd[k] * r * r).tolist())
        k = int(u)
        a = u - k
        mix = lambda x: (1.0 - a) * x[k] + a * x[k + 1]          # noqa: E731
        return mix(lg.q).tolist(), (mix(lg.qd) * r).tolist(), (mix(lg.qdd) * r * r).tolist()


def replayed(logged: LoggedThrow, rate: float, planner) -> ReplayMotion:
    """The replay's motion, refused (PlanRefused, before anything moves) unless it is inside the envelope of the
    arm `planner` (a throwctl.plan.planner.Planner) plans for."""
    if not MIN_RATE <= rate <= 2.0:            # (slower than 1/20 would take hours and fill the disk)
        raise PlanRefused(f"--rate must be in [{MIN_RATE}, 2], got {rate}")
    if logged.q.shape[1] != planner.dof:
        raise PlanRefused(f"the logged throw is of a {logged.q.shape[1]}-joint arm; this arm has "
                          f"{planner.dof} joints")
    r = ReplayMotion(logged, rate)
    ts = np.arange(len(logged.q)) * logged.period_s / rate
    report = planner.check_samples(ts, logged.q, logged.qd * rate, logged.qdd * rate * rate)
    if not report.ok:
        raise PlanRefused(f"replaying throw {logged.index} at rate {rate:g}: {report.reason}")
    return r


# --------------------------------------------------------------------------------------------- perception
def replay_perception(log: SessionLog, index: int, rig: Rig) -> dict:
    """Re-run the landing detector on throw `index`'s logged frames with its logged calibration; compare."""
    from throwctl.perception.calibration import CameraCalibration
    from throwctl.perception.landing import ObjectShape, detect_landing
    from throwctl.perception.messages import decode_image

    frames = [m for m in log.messages(IMAGE_TOPIC) if m.get("throw") == index]
    reference = [m for m in frames if m.get("role") == "reference"]
    after = [m for m in frames if m.get("role") == "after"]
    cal = [m for m in log.messages(CALIBRATION_TOPIC) if m["throw"] == index]
    logged = [m for m in log.messages(DETECTION_TOPIC) if m["throw"] == index]
    if logged and logged[0]["detection"].get("method") == "impact":
        raise ReplayError(f"{log.path}: throw {index}'s landing was seen in a burst of frames round its touch-down, "
                          f"read with their depth; the recording keeps the colour frames only, so its perception "
                          f"cannot be re-run (throws at targets that hold what lands can)")
    if not reference or not after or not cal or not logged:
        raise ReplayError(f"{log.path}: throw {index} has no logged camera frames, calibration and detection "
                          f"to re-run (reference {len(reference)}, after {len(after)}, calibration {len(cal)})")
    from drivers.base import Frame
    plan = next(m["plan"] for m in log.messages("/throw/plan") if m["throw"] == index)
    target = plan["target"]
    det = detect_landing(decode_image(reference[0]), [Frame(t=m["t"], color=decode_image(m), index=m.get("index", 0))
                                                      for m in after],
                         CameraCalibration.from_dict(cal[0]["calibration"]),
                         object_radius=ObjectShape.of(rig.projectile),
                         target=Target(np.array(target["position"]), np.array(target["normal"]), target["radius"]))
    was = logged[0]["detection"]
    now_point = det.point_world if det.found else None
    was_point = None if not was.get("found") else np.asarray(was["point_world"], float)
    diff = (None if now_point is None or was_point is None
            else float(np.linalg.norm(now_point - was_point)))
    return {"throw": index, "frames": len(after) + 1, "landing": None if now_point is None else now_point.tolist(),
            "logged_landing": None if was_point is None else was_point.tolist(), "difference_m": diff,
            "agree": (now_point is None) == (was_point is None) and (diff is None or diff < 1e-3),
            "detection": det.to_dict()}
