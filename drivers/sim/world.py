"""The MuJoCo cell: model, data, the simulation clock, and the ground truth nobody on the controller side reads.

One `SimWorld` backs every simulated device of a rig (arm, gripper, later the camera), so they share one
physics state and one clock. The cell is the same for every robot; the robot is its twin (models/twin.py: the
UR5e's in models/ur5e.py, the delta's in models/delta.py), and the world sizes its references, hold and state
by the twin's joints. Time advances only through `step_until`, which makes the cell lock-step with the control
loop and deterministic for a seed. Per physics step it applies the delayed servo reference (the arm's tracking
lag: a setpoint reaches the twin's servo `servo_lag_s` after it was pushed), the gripper's release at its true
instant (the step is split so the release is exact), quadratic air drag on the free projectile (on its
reference area: `CellGeometry.drag_area`), and it records the first touch-down (a box touches when any part of
it does). While none of that happens and the reference stays on one piece, the servo's input ramps and MuJoCo
takes the steps in one call (`_ramp`): the same steps, without a Python round per 0.5 ms."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import mujoco
import numpy as np
# numpy.random is imported with the world, not at the first release: that import takes ~10 ms, and in the
# middle of a throw it stalls the cycle of a real-time emulator that runs this world (the delta's first
# release then landed 5 cm long).
from numpy.random import default_rng

from drivers.base import DeviceError, Landing
from drivers.sim.models import dart as darts
from drivers.sim.models.cell import PLATE_HALF_SIZE_M, CellGeometry, cell_xml, quat_z_to
from drivers.sim.models.twin import Twin

TIME_EPS = 1e-9      # times this close are the same instant (the clock is a sum of physics steps)
PIVOT_HALF_WIDTH_M = 0.005   # a loosened grip's hinge: two points this far either side of the grasp, on the tool's x
# MuJoCo meets a non-finite or huge position, velocity or acceleration by resetting the whole state (the arm's
# too) and stepping on from there; the world then says so instead of re-running from its start
RESETS = {int(mujoco.mjtWarning.mjWARN_BADQPOS): "position", int(mujoco.mjtWarning.mjWARN_BADQVEL): "velocity",
          int(mujoco.mjtWarning.mjWARN_BADQACC): "acceleration"}
_QPOS, _QVEL, _QACC = RESETS          # read at every step: three indexings cost ~0.4 µs, a loop over the dict ~3


@dataclass(frozen=True)
class Truth:
    """What the simulated cell really does (hidden from the planner). The defaults are the UR5e cell's; each
    kind's are drivers.sim.config.SIM_DEFAULTS."""

    seed: int = 0
    release_delay_s: float = 0.030
    release_jitter_s: float = 0.002
    servo_lag_s: float = 0.034
    grasp_shift_sd_m: float = 0.002       # a dart: where along the shaft, and how tilted, it sits in the fingers
    grasp_tilt_sd_deg: float = 1.5
    loosened_grip_damping_nms: float = 2e-3   # the eased fingers' viscous friction on a pivoting object


class SimWorld:
    source = "sim_truth"          # as a GroundTruth: the simulation's own knowledge

    def __init__(self, geometry: CellGeometry, truth: Truth, *, robot: Twin, drag_coefficient: float,
                 air_density: float = 1.2, home_q=None):
        """The cell of `geometry` with `robot` in it, at rest at home_q (zeros if None) holding the object."""
        self.geometry = geometry
        self.truth = truth
        self.twin = robot
        self.dof = n = robot.dof
        self.model = mujoco.MjModel.from_xml_string(cell_xml(geometry, robot))
        self.data = mujoco.MjData(self.model)
        m = self.model
        qadr = [int(m.joint(j).qposadr[0]) for j in robot.joints]
        vadr = [int(m.joint(j).dofadr[0]) for j in robot.joints]
        if qadr != list(range(qadr[0], qadr[0] + n)) or vadr != list(range(vadr[0], vadr[0] + n)):
            raise ValueError(f"{robot.kind}: the driven joints must be consecutive in the model (qpos {qadr})")
        self._arm_q = self.data.qpos[qadr[0]:qadr[0] + n]        # views of the arm's joints
        self._arm_qd = self.data.qvel[vadr[0]:vadr[0] + n]
        self._servo = robot.servo(m)
        self._throw_index = 0
        self._dt = m.opt.timestep
        self._ball_body = m.body("projectile").id
        self._ball_geom = m.geom("projectile").id             # what touches down (a dart's head)
        self._ball_geoms = np.flatnonzero(m.geom_bodyid == self._ball_body)
        self._dart = geometry.dart_model
        self._air_density = air_density
        self._ball_qpos = m.joint("projectile").qposadr[0]
        self._ball_qvel = m.joint("projectile").dofadr[0]
        self._ball_v = self.data.qvel[self._ball_qvel:self._ball_qvel + 3]           # views
        self._warnings = self.data.warning.number
        self._ball_force = self.data.xfrc_applied[self._ball_body, :3]
        self._plate_geom = m.geom("target_plate").id
        self._floor_geom = m.geom("floor").id
        self._disc_geom = m.geom("target_disc").id
        self._target_body = m.body("target").id
        self._target_mocap = m.body_mocapid[self._target_body]
        self._grip = m.equality("grip").id
        self._pivots = (m.equality("pivot_a").id, m.equality("pivot_b").id)
        self._stick = m.equality("stick").id
        self._tool_body = m.body("tool").id
        self._tcp_site = m.site("tcp").id
        area = geometry.drag_area            # a ball's cross-section; a box's mean projected area (surface / 4)
        self._drag = 0.5 * air_density * drag_coefficient * area  # F = -drag*|v|*v
        # setpoints awaiting the tracking lag, [t, x = (q, qd, qdd), slope of x on to the next one (None for the
        # last)]: the reference is piecewise linear in time, and past the last setpoint q moves on at its qd
        self._ref: deque = deque()
        self._hold = np.zeros(n)
        self._still = np.zeros(n)
        self.sticky = False
        self.dart_grasp = (0.0, 0.0)           # a held dart's grasp: shift along its shaft (m), tilt (deg)
        self.drawn_grasp = (0.0, 0.0)          # the grasp the last pick drew (a regrasp moves from it)
        # the gripper opens this much later (earlier if negative) than its true delay: a drifted gripper, the
        # plan unchanged (throw --release-offset)
        self.release_offset_s = 0.0
        self.release_at: float | None = None   # true instant the object will be free
        self.released_t: float | None = None
        self.landing: Landing | None = None
        self.reset(home_q if home_q is not None else np.zeros(n))

    # ------------------------------------------------------------------ state
    @property
    def time(self) -> float:
        return float(self.data.time)

    def restart(self, q, seed: int) -> None:
        """The cell as built, whatever ran on it before: the clock at 0, the target where the model puts it, the
        arm at rest at q holding the object, and the releases drawn from `seed` (throw indices as given). A
        simulated throw is then a function of (cell, q, target, seed, index) alone, as a batch needs."""
        mujoco.mj_resetData(self.model, self.data)
        self.truth = replace(self.truth, seed=int(seed))
        self.sticky = False
        self._throw_index = 0
        self.reset(q)

    def reset(self, q) -> None:
        """Arm at rest at q, the projectile in the gripper."""
        d = self.data
        self.twin.assemble(self.model, d, q)
        d.qvel[:] = 0
        self._hold = np.array(q, float)
        self._ref.clear()
        self._servo.reset()
        mujoco.mj_kinematics(self.model, d)
        self.attach_projectile()

    def attach_projectile(self) -> None:
        """Put the object back in the gripper (a pick is outside this cell) and hold it by the weld; a dart's
        grasp is drawn anew from (seed, throw): where along the shaft and how tilted it sits (the hidden variable
        the tactile probe reveals)."""
        if self._dart is not None:
            t = self.truth
            shift, tilt = default_rng((t.seed, self._throw_index, 1)).normal(0.0, 1.0, 2)
            self.drawn_grasp = (t.grasp_shift_sd_m * shift, t.grasp_tilt_sd_deg * tilt)
        self._seat(self.drawn_grasp)

    def regrasp(self, shift_m: float, tilt_deg: float) -> None:
        """A dart grasped again where it was last drawn, moved `shift_m` along its shaft (towards the head) and
        turned `tilt_deg` about the closing axis (DartBot's regrasp; the table it is put down on and picked from
        again is outside this cell, like the pick)."""
        if self._dart is None:
            raise ValueError("a regrasp moves a dart's grasp along its shaft: the object is not a dart")
        self._seat((self.drawn_grasp[0] + shift_m, self.drawn_grasp[1] + tilt_deg))

    def _seat(self, grasp: tuple[float, float]) -> None:
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        self.dart_grasp = grasp
        pos, quat = self._hold_pose()
        m.eq_data[self._grip, 3:6] = pos
        m.eq_data[self._grip, 6:10] = quat
        a = self._ball_qpos
        tool = d.xmat[self._tool_body].reshape(3, 3)
        d.qpos[a:a + 3] = d.xpos[self._tool_body] + tool @ pos
        mujoco.mju_mulQuat(d.qpos[a + 3:a + 7], d.xquat[self._tool_body], quat)
        d.qvel[self._ball_qvel:self._ball_qvel + 6] = 0
        self._let_go()
        d.eq_active[self._grip] = 1
        d.eq_active[self._stick] = 0
        d.xfrc_applied[self._ball_body] = 0
        self.release_at = self.released_t = None
        self.landing = None
        mujoco.mj_forward(m, d)

    def _hold_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The object's pose in the tool frame as the gripper holds it: a ball or box centred on the grasp point;
        a dart by its grasped end, heading `dart_hold_deg` about the tool's x, at its grasp `dart_grasp`."""
        tcp = np.array([0.0, 0.0, self.twin.tcp_in_tool])
        if self._dart is None:
            return tcp, np.array([1.0, 0.0, 0.0, 0.0])
        grasp = darts.GRIP_LENGTH_M / 2 + self.dart_grasp[0]                # from the tail
        angle = math.radians(self.geometry.dart_hold_deg + self.dart_grasp[1])
        heading = np.array([0.0, -math.sin(angle), math.cos(angle)])      # the dart's body z in the tool frame
        quat = np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])
        return tcp + heading * (self._dart.com_from_tail - grasp), quat

    def launch_projectile(self, position, velocity=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
                          spin=(0.0, 0.0, 0.0)) -> None:
        """Set the object flying from `position` with `velocity`, at attitude `quat` spinning at `spin` (rad/s,
        world), out of the gripper (tests, benches)."""
        m, d = self.model, self.data
        a = self._ball_qpos
        self._let_go()
        d.eq_active[self._stick] = 0
        d.qpos[a:a + 3] = position
        d.qpos[a + 3:a + 7] = np.asarray(quat, float) / np.linalg.norm(quat)
        d.qvel[self._ball_qvel:self._ball_qvel + 6] = 0.0
        d.qvel[self._ball_qvel:self._ball_qvel + 3] = velocity
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, d.qpos[a + 3:a + 7])
        d.qvel[self._ball_qvel + 3:self._ball_qvel + 6] = rot.reshape(3, 3).T @ np.asarray(spin, float)  # local
        self.landing = None
        mujoco.mj_forward(m, d)

    @property
    def holding(self) -> bool:
        return bool(self.data.eq_active[self._grip] or self.data.eq_active[self._pivots[0]])

    def loosen(self) -> None:
        """The fingers ease off: the object hangs on a hinge about the tool's x (the closing axis) through the
        grasp point, turning against the fingers' friction (viscous, `loosened_grip_damping_nms`), as a dart
        pivots in a loosened grip. At the default 2e-3 N·m·s/rad a 4 g dart pivoting 5 cm from its centre of mass
        is overdamped: held level it turns down at ~1 rad/s (hanging within a few seconds), and it follows the
        hand's turning ~5 ms behind (I/c), swinging out only under the throw's accelerations."""
        damping = self.truth.loosened_grip_damping_nms
        m, d = self.model, self.data
        if not d.eq_active[self._grip]:
            return
        mujoco.mj_kinematics(m, d)
        tool_r, tool_p = d.xmat[self._tool_body].reshape(3, 3), d.xpos[self._tool_body]
        obj_r, obj_p = d.xmat[self._ball_body].reshape(3, 3), d.xpos[self._ball_body]
        for eq, side in zip(self._pivots, (1.0, -1.0)):
            local = np.array([side * PIVOT_HALF_WIDTH_M, 0.0, self.twin.tcp_in_tool])
            world = tool_p + tool_r @ local
            m.eq_data[eq, 0:3] = local
            m.eq_data[eq, 3:6] = obj_r.T @ (world - obj_p)
            d.eq_active[eq] = 1
        d.eq_active[self._grip] = 0
        m.dof_damping[self._ball_qvel + 3:self._ball_qvel + 6] = damping

    def arm_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        d = self.data
        return float(d.time), self._arm_q.copy(), self._arm_qd.copy()

    def arm_state_into(self, q: np.ndarray, qd: np.ndarray) -> float:
        """arm_state() read into the given arrays; returns the time."""
        q[:] = self._arm_q
        qd[:] = self._arm_qd
        return float(self.data.time)

    def projectile_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.xpos[self._ball_body].copy(), self.data.xquat[self._ball_body].copy()

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self._tcp_site].copy()

    def grip_wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """What the held object does to the gripper now: force (N) and torque (N·m) about the grasp point (the
        TCP), in the tool frame; zeros when nothing is held. Read off the constraint force MuJoCo solves on the
        object's free joint (the grip, a weld or the loosened hinge, is all that holds it: the object touches
        nothing else), at the state of the last step."""
        if not self.holding:
            return np.zeros(3), np.zeros(3)
        d = self.data
        a = self._ball_qvel
        force = d.qfrc_constraint[a:a + 3]                           # on the object, world, at its frame's origin
        rot = d.xmat[self._ball_body].reshape(3, 3)
        torque = rot @ d.qfrc_constraint[a + 3:a + 6]               # (a free joint's spin dofs are body-local)
        torque = torque + np.cross(d.xpos[self._ball_body] - d.site_xpos[self._tcp_site], force)
        tool = d.xmat[self._tool_body].reshape(3, 3)
        return -(tool.T @ force), -(tool.T @ torque)

    # ------------------------------------------------------------------ target
    def set_target(self, position, normal, radius: float, sticky: bool) -> None:
        """Move the target; an object stuck to it moves with it. Left behind, the weld would pull it to the
        target's new place within its 2 ms time constant: a shock that spun a ball up to thousands of rad/s and,
        seconds later, drove MuJoCo unstable (it then resets the whole state)."""
        m, d = self.model, self.data
        d.mocap_pos[self._target_mocap] = position
        d.mocap_quat[self._target_mocap] = quat_z_to(normal)
        m.geom_size[self._disc_geom, 0] = radius
        self.sticky = sticky
        mujoco.mj_forward(m, d)
        if d.eq_active[self._stick]:
            a = self._ball_qpos
            rt = d.xmat[self._target_body].reshape(3, 3)
            d.qpos[a:a + 3] = d.xpos[self._target_body] + rt @ m.eq_data[self._stick, 3:6]
            mujoco.mju_mulQuat(d.qpos[a + 3:a + 7], d.xquat[self._target_body], m.eq_data[self._stick, 6:10])
            d.qvel[self._ball_qvel:self._ball_qvel + 6] = 0
            mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ commands
    def push_setpoint(self, q, qd, qdd, t: float | None = None) -> None:
        """A servo setpoint for time t (default: now, never before the previous one); the joints start following
        it `servo_lag_s` later, like servoJ's lookahead."""
        ref = self._ref
        t = self.time if t is None else t
        if ref and t <= ref[-1][0] + TIME_EPS:          # not after the previous one: it takes that one's place
            t = ref.pop()[0]
        x = np.concatenate((q, qd, qdd), dtype=float)
        if ref:
            last = ref[-1]
            last[2] = (x - last[1]) / (t - last[0])
        ref.append([t, x, None])          # the last one's slope: q moves on at its qd (see _piece)

    def hold(self, q) -> None:
        """Drop pending setpoints and hold q (the controller's own stop, no lag)."""
        self._ref.clear()
        self._hold = np.asarray(q, float)

    def begin_throw(self, index: int) -> None:
        """The next release belongs to throw ``index`` of the session."""
        self._throw_index = int(index)

    def close(self) -> None:
        """Nothing to free: the model and data go with the world."""

    def schedule_release(self, t_command: float) -> float:
        """The gripper was told to open at t_command; the object is free after the true delay plus jitter."""
        # Each throw's draw comes from (seed, throw index), so a replay of throw N sees the same release.
        rng = default_rng((self.truth.seed, self._throw_index))
        jitter = rng.normal(0.0, self.truth.release_jitter_s) if self.truth.release_jitter_s > 0 else 0.0
        self.release_at = t_command + max(0.0, self.truth.release_delay_s + jitter + self.release_offset_s)
        return self.release_at

    # ------------------------------------------------------------------ stepping
    def step_until(self, t: float) -> None:
        d = self.data
        while d.time < t - 1e-9:
            before = float(d.time)
            steps = self._steps_on_one_ramp(t)
            if steps:
                self._ramp(steps)
            else:
                self._substep(min(self._dt, t - d.time))
            if self._warnings[_QPOS] or self._warnings[_QVEL] or self._warnings[_QACC]:
                kind = next(k for k in RESETS if self._warnings[k])
                raise DeviceError(f"the simulation went unstable after {before:.3f} s (a non-finite or huge "
                                  f"{RESETS[kind]} of degree of freedom {d.warning[kind].lastinfo}) and MuJoCo reset "
                                  "its state: start the simulated cell again")

    def _steps_on_one_ramp(self, t: float) -> int:
        """The whole physics steps from now towards t over which the servo's input is one ramp: no setpoint, no
        feed-forward update and no release falls inside them. 0: none (step by step, the servo set each step)."""
        if not self._servo.ramps:
            return 0
        d, dt = self.data, self._dt
        now = float(d.time)
        steps = min(math.floor((t - now + 1e-9) / dt), self._servo.steps_to_update(now, dt))
        if self.release_at is not None and self.holding:
            # the steps before the one _substep splits at the release
            steps = min(steps, math.ceil((self.release_at - 1e-12 - now) / dt) - 1)
        if steps < 1:
            return 0
        t_eff = now - self.truth.servo_lag_s
        self._drop_past(t_eff)
        bend = self._next_bend(t_eff)
        if bend < math.inf:
            steps = min(steps, math.floor((bend - t_eff + 1e-9) / dt))
        return max(steps, 0)

    def _ramp(self, steps: int) -> None:
        """`steps` physics steps with the servo's input on one ramp: in one MuJoCo call, or one by one while the
        object flies (its drag and touch-down are per step)."""
        d = self.data
        t_eff = float(d.time) - self.truth.servo_lag_s
        q, qd, qdd, rate = self._piece(t_eff)
        self._hold = q
        self._servo.ramp(d, q, qd, qdd, rate)
        for k in range(steps):
            if not self._flying():
                mujoco.mj_step(self.model, d, nstep=steps - k)
                return
            self._flight_step()

    def _drop_past(self, t_eff: float) -> None:
        # a setpoint stamped at t_eff to rounding (TIME_EPS) is in force there: it starts the piece, it is not a
        # bend inside it
        ref = self._ref
        while len(ref) >= 2 and ref[1][0] <= t_eff + TIME_EPS:
            ref.popleft()

    def _next_bend(self, t_eff: float) -> float:
        """Where the reference's piece in force at t_eff ends (after _drop_past(t_eff)): the next setpoint's time."""
        ref = self._ref
        if not ref:
            return math.inf
        if ref[0][0] > t_eff + TIME_EPS:
            return ref[0][0]
        return ref[1][0] if len(ref) >= 2 else math.inf

    def _piece(self, t_eff: float):
        """The reference (q, qd, qdd) at t_eff on the piece in force (after _drop_past) and its rate there, d/dt
        of (q, qd); held before the first setpoint (qd, qdd and the rate None)."""
        ref = self._ref
        if not ref or ref[0][0] > t_eff + TIME_EPS:
            return self._hold, None, None, None
        t0, x0, slope = ref[0]
        n = self.dof
        if slope is None:                 # past the last setpoint: q moves on at its qd, qd and qdd stay
            qd = x0[n:2 * n]
            return x0[:n] + qd * (t_eff - t0), qd, x0[2 * n:], (qd, self._still)
        x = x0 + slope * (t_eff - t0)
        return x[:n], x[n:2 * n], x[2 * n:], (slope[:n], slope[n:2 * n])

    def _reference(self, t_eff: float):
        self._drop_past(t_eff)
        q, qd, qdd, _ = self._piece(t_eff)
        self._hold = q
        return q, qd, qdd

    def _apply_servo(self) -> None:
        d = self.data
        self._servo.apply(d, *self._reference(d.time - self.truth.servo_lag_s))

    def _substep(self, dt: float) -> None:
        d = self.data
        if self.release_at is not None and self.holding and d.time + dt >= self.release_at - 1e-12:
            first = self.release_at - d.time
            if first > 1e-9:
                self._raw_step(first)
            self._let_go()
            self.released_t = float(d.time)
            rest = dt - max(first, 0.0)
            if rest > 1e-9:
                self._raw_step(rest)
            return
        self._raw_step(dt)

    def _let_go(self) -> None:
        d = self.data
        d.eq_active[self._grip] = 0
        for eq in self._pivots:
            d.eq_active[eq] = 0
        self.model.dof_damping[self._ball_qvel + 3:self._ball_qvel + 6] = 0.0

    def _raw_step(self, dt: float) -> None:
        m = self.model
        self._apply_servo()
        m.opt.timestep = dt
        self._flight_step() if self._flying() else mujoco.mj_step(m, self.data)
        m.opt.timestep = self._dt

    def _flying(self) -> bool:
        return not self.holding and self.landing is None

    def _flight_step(self) -> None:
        """One physics step of the free object: its air drag first, its touch-down after."""
        d = self.data
        v = self._ball_v
        if self._dart is None:
            self._ball_force[:] = v * (-self._drag * math.sqrt(v @ v))
        else:
            rot = d.xmat[self._ball_body].reshape(3, 3)
            w = rot @ d.qvel[self._ball_qvel + 3:self._ball_qvel + 6]      # a free joint's spin is body-local
            d.xfrc_applied[self._ball_body, :3], d.xfrc_applied[self._ball_body, 3:] = darts.aero_wrench(
                self._dart, rot, v, w, self._air_density)
        # mj_step finds contacts at the state *before* it integrates: keep that state's time and velocity
        t_before = float(d.time)
        v_before = d.qvel[self._ball_qvel:self._ball_qvel + 6].copy()
        mujoco.mj_step(self.model, d)
        if d.ncon:
            self._check_touchdown(t_before, v_before)

    def _on_floor_target(self) -> bool:
        """A bin's plate lies flush with the floor, so the floor may be touched first: inside the plate it is
        the target all the same."""
        d = self.data
        rt = d.xmat[self._target_body].reshape(3, 3)
        if rt[2, 2] < 1 - 1e-6 or abs(d.xpos[self._target_body][2] - self.geometry.floor_z) > 1e-6:
            return False
        local = rt.T @ (d.xpos[self._ball_body] - d.xpos[self._target_body])
        return bool(np.all(np.abs(local[:2]) <= PLATE_HALF_SIZE_M))

    def _check_touchdown(self, t: float, vel: np.ndarray) -> None:
        """Contacts, xpos, xmat, t and vel (the free joint's: linear, then angular in the body frame) all
        describe the state before the last step."""
        d = self.data
        c = d.contact
        n = d.ncon
        g1, g2 = c.geom1[:n], c.geom2[:n]
        mine1, mine2 = np.isin(g1, self._ball_geoms), np.isin(g2, self._ball_geoms)
        hit = mine1 | mine2
        if not hit.any():
            return
        i = int(np.flatnonzero(hit)[0])
        mine, other = (int(g1[i]), int(g2[i])) if mine1[i] else (int(g2[i]), int(g1[i]))
        target_normal = d.xmat[self._target_body].reshape(3, 3)[:, 2]
        target_pt = d.xpos[self._target_body]
        on_target = other == self._plate_geom or (other == self._floor_geom and self._on_floor_target())
        if on_target:
            normal, plane_pt = target_normal, target_pt
        else:
            normal = np.array([0.0, 0.0, 1.0])
            plane_pt = np.array([0.0, 0.0, self.geometry.floor_z])
        rot = d.xmat[self._ball_body].reshape(3, 3).copy()
        # the point whose arrival is the landing: the centre (a dart's head's), moving at its own velocity
        ahead = np.zeros(3) if self._dart is None else rot[:, 2] * self._dart.head_offset
        p = d.xpos[self._ball_body] + ahead
        v = vel[:3] + np.cross(rot @ vel[3:], ahead)
        # The contact appears a fraction of a step after touch-down: go back along v to where the surface
        # was exactly one contact distance away (a ball's radius; a box's support distance along the normal at
        # its orientation then: any part of it touches), then project the centre onto the plane.
        dist = (p - plane_pt) @ normal
        vn = v @ normal
        reach = self.geometry.contact_distance(rot.T @ normal)
        back = (reach - dist) / vn if vn < -1e-9 else 0.0
        p_touch = p + v * back
        point = p_touch - ((p_touch - plane_pt) @ normal) * normal
        d.xfrc_applied[self._ball_body] = 0              # on the ground: no more air drag
        face = None if self._dart is None else darts.face_angle_deg(rot, normal)
        # a magnetic board holds a dart only by its face (models/dart.py: FACE_TOLERANCE_DEG)
        held = on_target and self.sticky and (face is None or (mine == self._ball_geom
                                                               and face <= darts.FACE_TOLERANCE_DEG))
        self.landing = Landing(point=point, t=t + back, surface="target" if on_target else "floor",
                               velocity=v + self.model.opt.gravity * back, held=held, face_angle_deg=face)
        if held:
            self._stick_to_target(p_touch - ahead, point, normal)

    def _stick_to_target(self, p_touch: np.ndarray, point: np.ndarray, normal: np.ndarray) -> None:
        """Hold the object where it touched down, like a magnetic dartboard: weld it there (`p_touch`: its
        body's position then).

        A ball, or a dart on its face, stays as it touched. A flat box lands tumbling (an edge or a corner
        first); on a catching surface it slaps down flat on a large face, so it is welded lying flat, turned the
        least from its attitude at contact, its centre half its thickness above the landing point (its centre's
        projection at contact): the landing is where it touched, and what the camera sees at rest is that point
        at that height."""
        m, d = self.model, self.data
        quat = d.xquat[self._ball_body].copy()
        if self.geometry.projectile_shape == "box":
            quat = _lying_flat(quat, normal)
            p_touch = point + self.geometry.box_half_size[2] * normal
        rt = d.xmat[self._target_body].reshape(3, 3)
        rel_pos = rt.T @ (p_touch - d.xpos[self._target_body])
        d.qpos[self._ball_qpos:self._ball_qpos + 3] = p_touch
        d.qpos[self._ball_qpos + 3:self._ball_qpos + 7] = quat
        qt_inv = np.zeros(4)
        mujoco.mju_negQuat(qt_inv, d.xquat[self._target_body])
        rel_quat = np.zeros(4)
        mujoco.mju_mulQuat(rel_quat, qt_inv, quat)
        m.eq_data[self._stick, 3:6] = rel_pos
        m.eq_data[self._stick, 6:10] = rel_quat
        d.qvel[self._ball_qvel:self._ball_qvel + 6] = 0
        d.eq_active[self._stick] = 1


def _lying_flat(quat: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The attitude nearest `quat` whose body z (a box's shortest edge) lies along ±`normal`: the shortest
    rotation taking body z onto whichever of ±normal it is nearer."""
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, quat)
    z = r.reshape(3, 3)[:, 2]
    goal = normal if z @ normal >= 0 else -normal
    align = np.array([1.0 + float(z @ goal), *np.cross(z, goal)])      # cos >= 0: never the half-turn case
    align /= np.linalg.norm(align)
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, align, quat)
    return out / np.linalg.norm(out)
