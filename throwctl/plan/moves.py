"""Checked point-to-point moves at rest (home, the ease-in before a replay): Ruckig, then the envelope."""
from __future__ import annotations

import numpy as np

from throwctl.plan import envelope
from throwctl.plan.kinematics import SerialArm
from throwctl.plan.throw import PlanRefused
from throwctl.plan.trajectory import JointTrajectory, MotionLimits, TrajectoryError, reach

MOVE_LIMITS = 0.5           # fraction of the rig's speed and acceleration limits for moves that are not throws
AT_GOAL_RAD = 1e-4          # closer than this: no move needed
SETTLE_S = 0.5              # rest at the goal afterwards, so the arm's servo lag dies out


class SettledMove:
    """A rest-to-rest trajectory followed by `settle_s` holding its end."""

    def __init__(self, traj: JointTrajectory, settle_s: float = SETTLE_S):
        self.traj, self.duration = traj, traj.duration + settle_s

    def sample(self, t: float):
        return self.traj.sample(min(t, self.traj.duration))


def rest_to_rest(q_now, q_goal, motion: MotionLimits, arm: SerialArm, velocity_limit: np.ndarray,
                 workspace: envelope.Workspace, what: str = "the move") -> SettledMove | None:
    """A move from rest at q_now to rest at q_goal, refused (PlanRefused) unless inside the envelope; None when
    the arm is already there."""
    q_now, q_goal = np.asarray(q_now, float), np.asarray(q_goal, float)
    if np.abs(q_now - q_goal).max() < AT_GOAL_RAD:
        return None
    zero = np.zeros(len(q_goal))
    try:
        move = reach(q_now, q_goal, zero, zero, motion.scaled(MOVE_LIMITS, MOVE_LIMITS))
    except TrajectoryError as e:
        raise PlanRefused(f"{what}: {e}") from None
    traj = JointTrajectory([("move", move)], hold_s=0.0)
    report = envelope.check(traj, arm, velocity_limit, workspace)
    if not report.ok:
        raise PlanRefused(f"{what} is unsafe: {report.reason}")
    return SettledMove(traj)
