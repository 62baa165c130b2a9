"""A test double of a second arm kind, "planar": a 2-link arm swinging in the horizontal plane, with its own rig
section, driver, RobotModel and planner, registered from outside (`register()`). Nothing of the UR5e's is used
or edited: this is what a new robot kind brings. Its clock is lock-step (waiting moves time on), it tracks each
setpoint exactly, and its gripper lets go at once; there is no simulated cell, so nothing sees the landing."""
from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Literal

import numpy as np

from drivers import registry
from drivers.base import Arm, Clock, Gripper, GripperState, JointState, SetpointRejected
from drivers.config import ArmConfig, GripperConfig
from drivers.serial_model import serial_arm
from throwctl.plan import planner as planners
from throwctl.plan.envelope import EnvelopeReport
from throwctl.plan.flight import fly
from throwctl.plan.moves import SettledMove
from throwctl.plan.planner import Timing, projectile_of, workspace_of
from throwctl.plan.throw import PHYSICS_AIM, ROBUST_BY_RELEASE, PlanRefused, ReleaseState, Target, ThrowPlan
from throwctl.plan.trajectory import JointTrajectory, MotionLimits, TrajectoryError, brake, reach

LINKS = (0.5, 0.4)
SPEED = 4.0                    # rad/s, each joint


class PlanarArmConfig(ArmConfig):
    type: Literal["planar.toy"] = "planar.toy"
    home_q_rad: tuple[float, float] = (-0.6, 0.3)

    def model(self):
        return serial_arm("planar", dh=[(0.0, LINKS[0], 0.0), (0.0, LINKS[1], 0.0)], lower=(-3.0, -2.5),
                          upper=(3.0, 2.5), velocity=(SPEED, SPEED), torque=(20.0, 20.0),
                          base_position=self.base_position_m, joint_names=("shoulder", "elbow"),
                          frames=("base", "upper_link", "fore_link", "tcp"))


class PlanarGripperConfig(GripperConfig):
    type: Literal["planar.gripper"] = "planar.gripper"


class StepClock(Clock):
    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> None:
        self.t = max(self.t, t)


class ToyArm(Arm):
    """An arm of any RobotModel that is exactly where it was told to be."""

    name = "planar.toy"

    def __init__(self, model, home_q, period_s: float = 0.002):
        self.model = model
        self.limits = model.limits
        self.period_s = period_s
        self.clock = StepClock()
        self.q = np.array(home_q, float)
        self.qd = np.zeros(model.dof)
        self.sent: list[np.ndarray] = []

    def state(self) -> JointState:
        return JointState(self.clock.now(), self.q.copy(), self.qd.copy())

    def servo(self, q, qd, qdd) -> None:
        if why := self.limits.check(q, qd):
            raise SetpointRejected(why)
        self.q, self.qd = np.array(q, float), np.array(qd, float)
        self.sent.append(self.q)

    def move_to(self, q, speed: float = 0.5) -> None:
        self.q, self.qd = np.array(q, float), np.zeros(self.model.dof)

    def stop(self) -> None:
        self.qd = np.zeros(self.model.dof)


class PlanarGripper(Gripper):
    name = "planar.gripper"

    def __init__(self, arm: ToyArm):
        self.arm, self.holding, self.t = arm, True, None

    def grasp(self) -> float:
        self.holding, self.t = True, self.arm.clock.now()
        return self.t

    def release(self) -> float:
        self.holding, self.t = False, self.arm.clock.now()
        return self.t

    def state(self) -> GripperState:
        return GripperState(self.holding, self.t)


def open_arm(config: PlanarArmConfig, context) -> ToyArm:
    return ToyArm(config.model(), config.home_q_rad, config.period_s)


def open_gripper(config: PlanarGripperConfig, context) -> PlanarGripper:
    return PlanarGripper(context.arm)


class PlanarPlanner:
    """Swings both joints up to SPEED·share and lets go where the tool points at the target: a throw in the
    horizontal plane through the target's azimuth (the toy's accuracy is not the point)."""

    kind = "planar"

    def __init__(self, rig, timing: Timing):
        self.timing = timing
        self.model = rig.arm.model()
        self.workspace = workspace_of(rig)
        self.projectile = projectile_of(rig)
        self.period = rig.arm.period_s
        self.limits = MotionLimits(np.full(2, SPEED * rig.arm.speed_fraction), np.full(2, 20.0), np.full(2, 400.0))

    def plan(self, target: Target, q_now, timing: Timing | None = None, *, prefer: str | None = None) -> ThrowPlan:
        t = timing or self.timing
        q_now = np.asarray(q_now, float)
        azimuth = math.atan2(target.position[1], target.position[0])
        q_rel = np.array([azimuth - 0.4, 0.8])       # the elbow bent, the tool swinging towards the target
        qd_rel = np.array([0.6, 0.6]) * self.limits.velocity
        try:
            swing = reach(q_now, q_rel, qd_rel, np.zeros(2), self.limits)
            stop = brake(q_rel, qd_rel, np.zeros(2), self.limits)
        except TrajectoryError as e:
            raise PlanRefused(f"the planar arm cannot swing there: {e}") from None
        traj = JointTrajectory([("swing", swing), ("brake", stop)], hold_s=max(0.0, t.release_delay_s))
        poses = self.model.poses(q_rel)
        p = poses[-1][:3, 3]
        eps = 1e-6
        v = (self.model.poses(q_rel + eps * qd_rel)[-1][:3, 3] - p) / eps
        flight = fly(p, v, self.projectile, target.plane)
        if flight is None:
            raise PlanRefused("the planar arm's throw never comes down on the target's plane")
        speed = float(np.linalg.norm(v))
        release = ReleaseState(q=q_rel, qd=qd_rel, qdd=np.zeros(2), position=p, velocity=v, speed=speed,
                               elevation_rad=math.asin(v[2] / speed), accel_match=0.0,
                               timing_sensitivity_mm_per_ms=speed)
        return ThrowPlan(target=target, release=release, predicted_landing=flight.landing,
                         flight_time_s=flight.time_s, q_start=q_now, q_windup=q_now, trajectory=traj,
                         t_release=traj.end_of("swing"), tracking_lag_s=t.tracking_lag_s,
                         release_delay_s=t.release_delay_s,
                         envelope=EnvelopeReport(True, "", float(p[2]), float(sum(LINKS)), 0.0, 0.6),
                         robustness=ROBUST_BY_RELEASE, aim=PHYSICS_AIM)


    dof = 2

    def move(self, q_now, q_goal, what: str = "the move") -> SettledMove | None:
        if np.abs(np.asarray(q_now) - np.asarray(q_goal)).max() < 1e-4:
            return None
        zero = np.zeros(2)
        return SettledMove(JointTrajectory([("move", reach(q_now, q_goal, zero, zero, self.limits))]))

    def check_samples(self, ts, q, qd, qdd) -> EnvelopeReport:
        broken = self.model.limits.first_broken(list(zip(q, qd)))
        return EnvelopeReport(broken is None, "" if broken is None else broken[1], 0.0, 0.0, 0.0, 0.0)


@contextmanager
def registered():
    """The planar kind known to the registry and the planners while in the block (as a plug-in would register
    it), and forgotten after, so no other test sees it."""
    registry.register("planar.toy", registry.Backend("arm", f"{__name__}:PlanarArmConfig", f"{__name__}:open_arm",
                                                     transport="toy"))
    registry.register("planar.gripper", registry.Backend("gripper", f"{__name__}:PlanarGripperConfig",
                                                         f"{__name__}:open_gripper", arms=("planar.toy",)))
    planners.PLANNERS["planar"] = PlanarPlanner
    try:
        yield
    finally:
        del registry.BACKENDS["planar.toy"], registry.BACKENDS["planar.gripper"], planners.PLANNERS["planar"]
