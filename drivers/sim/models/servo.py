"""Joint position servos of a simulated drive: how a (delayed) servo reference becomes MuJoCo's `ctrl`.

A real drive closes a stiff position/velocity loop and adds a torque feed-forward from a rigid-body model of
what it moves, so it follows a smooth reference closely and the command-to-motion lag is the controller's own
delay (which the world applies to the reference before it gets here). The servos model that: `general`
actuators acting as torque-limited PD controllers (force = kp·(ctrl − q) − kv·qd), whose control input also
carries the velocity and torque feed-forward, u = q_ref + (kv·qd_ref + damping·qd_ref + τ_ff) / kp. The
feed-forward is recomputed at the drive's rate (500 Hz), not every physics step, as a drive's would be.

Between two setpoints the reference is linear in time, and with the feed-forward held so is u. A servo that
`ramps` has u as its actuators' integrated state with ctrl its rate, so the world can set a ramp once and take
the physics steps up to the next change in one call (`ramp`) instead of one Python call per step: u at each
step's start is then exactly what `apply` would have written there.

The robot's structure decides τ_ff. A serial arm (`TreeServo`) needs its own inverse dynamics, M·q̈_ref plus
gravity and Coriolis on its joints. A closed chain (`ClosedChainServo`, the delta) has passive joints and
bodies that the motors move only through the loop constraints, so the motors' torque is the whole mechanism's
inverse dynamics projected onto them (see that class).
"""
from __future__ import annotations

import math

import mujoco
import numpy as np

FEED_FORWARD_PERIOD_S = 0.002


class TreeServo:
    """PD servos on the joints `dofs` of a serial chain (nothing else hangs on them through a constraint), their
    actuators `actuators` in the same order (integrators: models/ur5e.py), with inverse-dynamics feed-forward of
    the chain alone."""

    ramps = True

    def __init__(self, model: mujoco.MjModel, dofs, actuators, kp, kv):
        self.model = model
        self._dofs = _index(dofs)
        self._act = _index(actuators)
        if self.ramps:
            adr = [int(model.actuator_actadr[i]) for i in actuators]
            if min(adr) < 0:
                raise ValueError("TreeServo's actuators integrate their input: give them dyntype=\"integrator\"")
            self._state = _index(adr)
        kp, kv = np.asarray(kp, float), np.asarray(kv, float)
        self._inv_kp = 1.0 / kp
        self._kv_damping_per_kp = (kv + model.dof_damping[self._dofs]) / kp
        self._ff = np.zeros(model.nv)
        self._qacc_ref = np.zeros(model.nv)
        self._ff_torque = np.zeros(len(dofs))
        self._ff_input = np.zeros(len(dofs))
        self._ff_next = -np.inf

    def reset(self) -> None:
        """The robot was put somewhere at rest: the feed-forward is computed afresh at the next step (nothing of
        it depends on the past, but its schedule is in world time, which a restart sets back to 0)."""
        self._ff_torque[:] = 0.0
        self._ff_input[:] = 0.0
        self._ff_next = -np.inf

    def apply(self, d: mujoco.MjData, q_ref, qd_ref, qdd_ref) -> None:
        """The input for the next physics step, for the reference (q_ref, qd_ref, qdd_ref); qd_ref and qdd_ref
        None: hold q_ref still."""
        self.ramp(d, q_ref, qd_ref, qdd_ref, None)

    def ramp(self, d: mujoco.MjData, q_ref, qd_ref, qdd_ref, rate) -> None:
        """The input for the physics steps from now: for the reference (as `apply` takes it) now, moving on at
        `rate` = d/dt of (q_ref, qd_ref) (None: still). The caller keeps the feed-forward's schedule
        (`steps_to_update`) and ends the ramp where the reference bends."""
        self._update(d, qdd_ref)
        d.act[self._state] = self._input(q_ref, qd_ref)
        d.ctrl[self._act] = 0.0 if rate is None else rate[0] + self._kv_damping_per_kp * rate[1]

    def steps_to_update(self, t: float, dt: float) -> int:
        """Physics steps of dt from time t before the feed-forward is next recomputed (counting an update due at
        t as done)."""
        due = self._ff_next if t < self._ff_next else t + FEED_FORWARD_PERIOD_S - 1e-9
        return max(1, math.ceil((due - t) / dt))

    def _update(self, d: mujoco.MjData, qdd_ref) -> None:
        if d.time >= self._ff_next:
            self._ff_torque = self._feed_forward(d, qdd_ref)
            self._ff_input = self._ff_torque * self._inv_kp
            self._ff_next = d.time + FEED_FORWARD_PERIOD_S - 1e-9

    def _input(self, q_ref, qd_ref) -> np.ndarray:
        # the PD acts on q_ref; the rest rides in the control input (damping: the joints' own viscous friction)
        if qd_ref is None:
            return q_ref + self._ff_input
        return q_ref + self._kv_damping_per_kp * qd_ref + self._ff_input

    def _feed_forward(self, d: mujoco.MjData, qdd_ref) -> np.ndarray:
        self._qacc_ref[self._dofs] = 0.0 if qdd_ref is None else qdd_ref
        mujoco.mj_mulM(self.model, d, self._ff, self._qacc_ref)
        return self._ff[self._dofs] + d.qfrc_bias[self._dofs]


class ClosedChainServo(TreeServo):
    """PD servos on the motor joints of a closed chain, with the mechanism's inverse dynamics as feed-forward.

    The loop constraints (and the gripper's weld while it holds) tie every other degree of freedom to the
    motors: with J the active equality constraints' Jacobian split into its motor and passive columns,
    J_m·θ̈ + J_p·q̈_p = c, so q̈_p = G·θ̈ + h with G = −J_p⁺·J_m. G maps motor rates onto the constraint's null
    space, on which the constraint forces do no work, so by virtual work the motors' torque for θ̈ is
    τ = f_m + Gᵀ·f_p with f = M·q̈ + bias − passive forces, q̈ = (θ̈, G·θ̈ + h). h is what the passive joints do
    at zero motor acceleration (the velocity-product terms: at 3 m/s an elbow's centripetal acceleration is up to a
    third of a 100 m/s² throw's); it is read off the last step's accelerations, h = q̈_p − G·θ̈, which at 0.5 ms
    is as good as current; after a reset there is no last step, and at rest h is 0. Joints no active constraint
    reaches (a free-flying object) get no share. This is the "torque feed-forward from the dynamic model" a
    delta's controller runs, with MuJoCo as its model.

    Its input depends on the measured rate, so it cannot ramp: it is written every physics step (`ctrl`; the
    actuators have no state)."""

    ramps = False

    def __init__(self, model: mujoco.MjModel, dofs, actuators, kp, kv):
        super().__init__(model, dofs, actuators, kp, kv)
        if mujoco.mj_isSparse(model):
            raise ValueError("ClosedChainServo reads the dense constraint Jacobian: compile with jacobian=dense")
        self._passive = np.setdiff1d(np.arange(model.nv), np.asarray(dofs, int))
        self._qacc = np.zeros(model.nv)
        self._kv = np.asarray(kv, float)
        self._damping = model.dof_damping[self._dofs].copy()
        self._at_rest = True

    def reset(self) -> None:
        # the accelerations MuJoCo last computed belong to the state before the reset, with another ctrl
        self._at_rest = True
        self._ff_next = -np.inf

    def apply(self, d: mujoco.MjData, q_ref, qd_ref, qdd_ref) -> None:
        """As TreeServo's, but the velocity loop is closed here on the measured rate (the actuators carry only
        kp, `biasprm="0 -kp 0"`): an implicit integrator treats an actuator's velocity gain implicitly against
        the motor joint's own inertia alone, not the platform's that the loop adds, so a stiff gain on a light
        motor moves it less than the constraint solver assumed and the loops open (to ~0.1 mm at 100 m/s²).
        Sampled once per physics step, as a drive's velocity loop is, it is stable far past these gains."""
        self._update(d, qdd_ref)
        qd = d.qvel[self._dofs]
        if qd_ref is None:
            d.ctrl[self._act] = q_ref + (self._ff_torque - self._kv * qd) * self._inv_kp
        else:
            d.ctrl[self._act] = q_ref + (self._kv * (qd_ref - qd) + self._damping * qd_ref
                                         + self._ff_torque) * self._inv_kp

    def _feed_forward(self, d: mujoco.MjData, qdd_ref) -> np.ndarray:
        m = self.model
        jac = d.efc_J[:d.ne * m.nv].reshape(d.ne, m.nv)          # the equality rows come first
        jp = jac[:, self._passive]
        tied = self._passive[jp.any(axis=0)]                      # the passive dofs a constraint reaches
        jp = jac[:, tied]
        jm = jac[:, self._dofs]
        if jp.shape[0] == jp.shape[1]:
            g = -np.linalg.solve(jp, jm)                          # (tied, motors)
        else:
            g = -np.linalg.lstsq(jp, jm, rcond=None)[0]
        qacc = self._qacc
        qacc[:] = 0.0
        qacc[self._dofs] = 0.0 if qdd_ref is None else qdd_ref
        qacc[tied] = g @ qacc[self._dofs]
        if not self._at_rest:
            qacc[tied] += d.qacc[tied] - g @ d.qacc[self._dofs]
        self._at_rest = False
        mujoco.mj_mulM(m, d, self._ff, qacc)
        f = self._ff[tied] + d.qfrc_bias[tied] - d.qfrc_passive[tied]
        return self._ff[self._dofs] + d.qfrc_bias[self._dofs] + g.T @ f


def _index(ids):
    """Consecutive ids as a slice (a view, as fast as the arm's own arrays), others as an index array."""
    ids = [int(i) for i in ids]
    if ids == list(range(ids[0], ids[0] + len(ids))):
        return slice(ids[0], ids[0] + len(ids))
    return np.asarray(ids, int)
