"""One `Planner` protocol, a planner per robot kind, and the rig's choice of it.

A planner turns a target, the arm's measured joint positions and the calibration in force into a `ThrowPlan`
(data) or refuses (`PlanRefused`, one line). The calibration is an argument of every plan rather than state of
the planner, so a caller that plans with another release delay (calibration throws) passes it instead of
changing the planner under the session's feet. A second robot kind is a new driver and a new entry in
`PLANNERS`: nothing else here knows the UR5e.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from drivers.registry import robot_kind
from throwctl.plan import envelope
from throwctl.plan.dart_throw import BaseThrow, DartAction, DartPlan, plan_dart_throw
from throwctl.plan.delta_throw import DeltaPlanner
from throwctl.plan.envelope import EnvelopeReport, Workspace
from throwctl.plan.flight import Projectile
from throwctl.plan.kinematics import SerialArm
from throwctl.plan.moves import SettledMove, rest_to_rest
from throwctl.plan.release_window import ReleaseWindow, WindowState
from throwctl.plan.robust_map import GridSpec, MapError, RobustMap, build
from throwctl.plan.residual import Residual
from throwctl.plan.throw import (WINDOW_FIT_STEPS, Aim, PlanRefused, Target, ThrowPlan, ThrowSettings, plan_throw,
                                 plan_window_throw, release_states)
from throwctl.plan.trajectory import MotionLimits


@dataclass(frozen=True)
class Timing:
    """The calibration a plan is timed with."""

    release_delay_s: float        # open command → object free
    tracking_lag_s: float         # setpoint → measured motion

    @classmethod
    def of(cls, rig, calibration: dict | None = None) -> "Timing":
        """The rig file's values, overridden by `calibration` (calibration.in_force(rig).values) when given."""
        cal = {"release_delay_s": rig.calibration.release_delay_s,
               "tracking_lag_s": rig.calibration.tracking_lag_s, **(calibration or {})}
        return cls(release_delay_s=float(cal["release_delay_s"]), tracking_lag_s=float(cal["tracking_lag_s"]))


class Planner(Protocol):
    """What every robot kind's planner offers the executor, the session, calibration and the benches."""

    kind: str                     # the robot kind it plans for ("ur5e")
    timing: Timing                # the calibration `plan` uses when it is given none
    workspace: Workspace
    projectile: Projectile

    def plan(self, target: Target, q_now, timing: Timing | None = None, *, prefer: str | None = None) -> ThrowPlan:
        """A checked plan from the arm at `q_now`, or PlanRefused. `prefer`: "robust" (least sensitive to
        release-time error), "sensitive" (calibration throws, whose landing must show the delay), or None for
        the planner's own setting."""

    @property
    def dof(self) -> int: ...

    def move(self, q_now, q_goal, what: str = "the move") -> SettledMove | None:
        """A checked move from rest to rest (home, a replay's ease-in), PlanRefused when it would leave the
        envelope; None when the arm is already there."""

    def check_samples(self, ts, q, qd, qdd) -> EnvelopeReport:
        """Setpoints that were not planned here (a logged throw to replay) against this arm's envelope."""

    def tcp_state(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """The TCP's position and velocity (world) at joint positions q and speeds qd: where an object let go
        there starts (release-delay calibration fits it to where the object landed)."""

    def turned(self, q, rotation: np.ndarray) -> np.ndarray | None:
        """Joint positions that turn the tool at q by `rotation` (3×3, in the tool's frame), its TCP kept (the
        tactile probe's tilt); None when the arm cannot."""

    def dart_throw(self, target: Target, action: DartAction) -> DartPlan:
        """DartBot's base throw with `action` applied (throwctl.plan.dart_throw), checked whole, or PlanRefused
        (a robot kind without one refuses)."""


WINDOW_REFIT_STEPS = 24       # a map-seeded window the short fit leaves outside a limit gets this many more


class SerialArmPlanner:
    """The UR5e's planner: its DH kinematics, joint limits, the rig's release candidates and the drag-aware
    flight model (throwctl.plan.throw). Pure."""

    kind = "ur5e"

    def __init__(self, rig, timing: Timing, residual: Residual | None = None):
        from drivers.ur5e import spec  # the UR5e's published limits and DH table
        a = rig.arm
        self.timing = timing
        self.residual = residual
        self.arm = SerialArm.ur5e(base_position=a.base_position_m, tool_length=a.tool_length_m)
        self.velocity_limit = spec.VELOCITY_LIMIT_RAD_S.copy()
        t = rig.throw
        self.settings = ThrowSettings(
            release_points=np.array(t.release_points_m), seed_q=np.array(t.seed_q_rad),
            elevations_rad=tuple(math.radians(e) for e in t.elevations_deg),
            motion=MotionLimits(self.velocity_limit * a.speed_fraction, np.array(a.max_acceleration_rad_s2),
                                np.array(a.max_jerk_rad_s3)),
            approach_speed=t.approach_speed, windup_margin=t.windup_margin, period_s=a.period_s,
            tracking_lag_s=timing.tracking_lag_s, release_delay_s=timing.release_delay_s)
        self.workspace = workspace_of(rig)
        self.projectile = projectile_of(rig)
        d = rig.dart_throw
        self.base_throw = None if d is None else BaseThrow(np.array(d.waypoints_rad), d.joint_speed_rad_s,
                                                           self.settings.motion, d.settle_s)
        early, late = t.release_window_ms
        self.window = ReleaseWindow(-early / 1e3, late / 1e3)
        self.robust_map = None
        if t.robust_map is not None:
            m = RobustMap.read(t.robust_map)
            if why := m.mismatch(self.map_identity()):
                raise MapError(f"[throw] robust_map {t.robust_map} was solved for {why}: run throwctl robust-map "
                               f"for this rig")
            self.robust_map = m

    def _settings(self, timing: Timing | None, prefer: str | None) -> ThrowSettings:
        settings = self.settings
        if (timing is not None and timing != self.timing) or (prefer is not None and prefer != settings.prefer):
            t = timing or self.timing
            settings = dataclasses.replace(settings, release_delay_s=t.release_delay_s,
                                           tracking_lag_s=t.tracking_lag_s, prefer=prefer or settings.prefer)
        return settings

    def plan(self, target: Target, q_now, timing: Timing | None = None, *, prefer: str | None = None) -> ThrowPlan:
        """With a residual in force, a robust throw aims its physics where the residual says it lands on the
        target (the plan's `aim`). With a robust map in force, it rides a release window fitted from the map's;
        where that cannot be had, the throw the planner makes without one, its plan saying why
        (`robustness.note`). Calibration throws (prefer="sensitive") use neither: they measure the physics."""
        settings = self._settings(timing, prefer)
        if self.residual is None or settings.prefer != "robust":
            return self._plan(target, np.asarray(q_now, float), settings)
        position, miss, sigma = self.residual.aim_for(target.position, target.normal)
        plan = self._plan(dataclasses.replace(target, position=position), np.asarray(q_now, float), settings)
        return dataclasses.replace(plan, target=target,
                                   aim=Aim(f"residual {self.residual.source}", position, miss, sigma))

    def _plan(self, target: Target, q_now: np.ndarray, settings: ThrowSettings) -> ThrowPlan:
        note = ""
        if self.robust_map is not None and settings.prefer == "robust":
            seed, where = self.robust_map.seed(target.position, target.normal, self.workspace.base_position)
            if seed is None:
                note = f"robust map not used: {where}"
            else:
                for steps in (WINDOW_FIT_STEPS, WINDOW_REFIT_STEPS):    # a longer fit only where the short fails
                    try:
                        return plan_window_throw(self.arm, target, q_now, settings, self.projectile, self.workspace,
                                                 self.velocity_limit, seed, self.robust_map.window,
                                                 f"robust map {self.robust_map.source} ({where})", fit_steps=steps)
                    except PlanRefused as e:
                        note = f"robust map not used: {e}"
        plan = plan_throw(self.arm, target, q_now, settings, self.projectile, self.workspace, self.velocity_limit)
        return dataclasses.replace(plan, robustness=plan.robustness.noted(note)) if note else plan

    # ------------------------------------------------------------------ the robust map (throwctl robust-map)
    def map_identity(self) -> dict:
        """What a robust map's windows depend on: the arm, its throw limits, the object, the workspace and the
        window. A map made with any of them otherwise is not used (RobustMap.mismatch)."""
        def floats(x):
            return [round(float(v), 9) for v in np.asarray(x, float).reshape(-1)]
        m, p, w = self.settings.motion, self.projectile, self.workspace
        return {"arm": "ur5e", "base_m": floats(self.arm.base[:3, 3]), "tool_m": floats(self.arm.tool[:3, 3]),
                "velocity_rad_s": floats(m.velocity), "acceleration_rad_s2": floats(m.acceleration),
                "jerk_rad_s3": floats(m.jerk),
                "projectile": floats([p.mass_kg, p.radius_m, p.drag_coefficient, p.air_density_kg_m3,
                                      p.drag_area_m2 or 0.0]),
                "workspace": floats([w.floor_z, w.min_clearance, w.fence_radius, w.base_keepout_radius]),
                "window_ms": floats([-self.window.early_s * 1e3, self.window.late_s * 1e3])}

    def build_robust_map(self, spec: GridSpec, q_start, progress=None) -> RobustMap:
        """The seed deck's Method II on `spec` for this rig (throwctl.plan.robust_map.build), each window checked
        as a whole throw from rest at `q_start`."""
        q_start = np.asarray(q_start, float)

        def target(position, normal) -> Target:
            return Target(position, normal, 0.1, sticky=False)

        def plan_window(position, normal, state: WindowState, steps: int) -> ThrowPlan:
            return plan_window_throw(self.arm, target(position, normal), q_start, self.settings, self.projectile,
                                     self.workspace, self.velocity_limit, state, self.window, "robust map build",
                                     fit_steps=steps)

        def releases(position, normal) -> list[WindowState]:
            return release_states(self.arm, target(position, normal), self.settings, self.projectile, 4)
        return build(spec, self.workspace.base_position, self.workspace.floor_z, plan_window, releases, self.window,
                     self.map_identity(), progress)

    @property
    def dof(self) -> int:
        return len(self.velocity_limit)

    def move(self, q_now, q_goal, what: str = "the move") -> SettledMove | None:
        return rest_to_rest(q_now, q_goal, self.settings.motion, self.arm, self.velocity_limit, self.workspace, what)

    def check_samples(self, ts, q, qd, qdd) -> EnvelopeReport:
        return envelope.check_samples(ts, q, qd, self.arm, self.velocity_limit, self.workspace, qdd=qdd,
                                      acceleration_limit=self.settings.motion.acceleration)

    def tcp_state(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        return self.arm.fk(q)[:3, 3], self.arm.tcp_velocity(q, qd)

    def dart_throw(self, target: Target, action: DartAction) -> DartPlan:
        if self.base_throw is None:
            raise PlanRefused("the rig has no [dart_throw] section: DartBot's base throw needs its waypoints")
        return plan_dart_throw(self.base_throw, action, target, check=self.check_samples, tcp_state=self.tcp_state,
                               projectile=self.projectile, tracking_lag_s=self.timing.tracking_lag_s,
                               release_delay_s=self.timing.release_delay_s)

    def turned(self, q, rotation: np.ndarray) -> np.ndarray | None:
        pose = self.arm.fk(q)
        pose[:3, :3] = pose[:3, :3] @ rotation
        return self.arm.ik(pose, np.asarray(q, float))


def workspace_of(rig) -> Workspace:
    a, w = rig.arm, rig.workspace
    return Workspace(base_position=np.array(a.base_position_m), floor_z=w.floor_z_m,
                     min_clearance=w.min_clearance_m, fence_radius=w.fence_radius_m,
                     base_keepout_radius=w.base_keepout_radius_m)


def projectile_of(rig) -> Projectile:
    p, w = rig.projectile, rig.workspace
    if p.shape == "box":      # drag on surface / 4, touch-down mid-way in its contact distances (Projectile.box)
        return Projectile.box(p.mass_kg, p.size_m, p.drag_coefficient, w.air_density_kg_m3)
    return Projectile(mass_kg=p.mass_kg, radius_m=p.radius_m, drag_coefficient=p.drag_coefficient,
                      air_density_kg_m3=w.air_density_kg_m3)


PLANNERS: dict[str, type] = {"ur5e": SerialArmPlanner, "delta": DeltaPlanner}


def planner_for(rig, calibration: dict | None = None, residual: Residual | None = None) -> Planner:
    """The planner of the rig's robot kind, timed with `calibration` (the values in force; None: the rig
    file's), its aim corrected by `residual` (the residual record in force; the UR5e's planner only)."""
    kind = robot_kind(rig.arm.type)
    if kind not in PLANNERS:
        raise ValueError(f"[arm] type {rig.arm.type!r}: no planner for robot kind {kind!r}; "
                         f"planners exist for {', '.join(sorted(PLANNERS))}")
    if residual is not None:
        if kind != "ur5e":
            raise ValueError(f"a residual corrects the UR5e planner's aim; robot kind {kind!r} has none")
        return PLANNERS[kind](rig, Timing.of(rig, calibration), residual)
    return PLANNERS[kind](rig, Timing.of(rig, calibration))
