"""Simulated devices over one shared `SimWorld`: the arm (`ur5e.sim`, `delta.sim`: whichever robot the world's
twin is), `gripper.sim`, and the simulation clock."""
from __future__ import annotations

import math
import time

import numpy as np
import ruckig

from drivers.base import (Arm, Clock, DeviceError, Gripper, GripperState, JointLimits, JointState, RobotModel,
                          SetpointRejected)
from drivers.sim.world import SimWorld


class SimClock(Clock):
    """Simulation time. Lock-step: waiting steps the physics. Paced: the same, then sleeps to the wall clock."""

    def __init__(self, world: SimWorld, paced: bool = False):
        self.world = world
        self.paced = paced
        self._wall0: float | None = None
        self._sim0 = 0.0

    def now(self) -> float:
        return self.world.time

    def lateness(self, t: float) -> float:
        if not self.paced or self._wall0 is None:
            return 0.0
        return time.perf_counter() - (self._wall0 + (t - self._sim0))

    def begin_run(self) -> None:
        """A control run starts (the sim stood still since the last one): the next wait paces from the wall
        clock's now instead of racing to catch up with it."""
        self._wall0 = None

    def wait_until(self, t: float) -> None:
        self.world.step_until(t)
        if self.paced:
            if self._wall0 is None:
                self._wall0, self._sim0 = time.perf_counter(), t
            else:
                sleep_until_wall(self._wall0 + (t - self._sim0))


def sleep_until_wall(deadline: float) -> None:
    """Sleep most of the way, then spin: time.sleep alone overshoots by ~0.1 ms."""
    remaining = deadline - time.perf_counter()
    if remaining > 4e-4:
        time.sleep(remaining - 3e-4)
    while time.perf_counter() < deadline:
        pass


class SimArm(Arm):
    def __init__(self, world: SimWorld, period_s: float = 0.002, paced: bool = False,
                 model: RobotModel | None = None):
        """The world's robot as an arm. `model`: what it declares (its rig config's, with the rig's limits);
        by default its twin's."""
        self.world = world
        self.period_s = period_s
        self.name = f"{world.twin.kind}.sim"
        self.model = world.twin.robot_model() if model is None else model
        if (self.model.kind, self.model.dof) != (world.twin.kind, world.dof):
            raise ValueError(f"a {self.model.dof}-joint {self.model.kind} model for the cell's "
                             f"{world.dof}-joint {world.twin.kind}")
        self.limits: JointLimits = self.model.limits
        self.clock = SimClock(world, paced)
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def state(self) -> JointState:
        t, q, qd = self.world.arm_state()
        return JointState(t, q, qd)

    def state_into(self, q: np.ndarray, qd: np.ndarray) -> JointState:
        return JointState(self.world.arm_state_into(q, qd), q, qd)

    def servo(self, q, qd, qdd) -> None:
        why = self.limits.check(q, qd)
        if why:
            raise SetpointRejected(f"setpoint refused: {why}")
        self.world.push_setpoint(q, qd, qdd)

    def move_to(self, q, speed: float = 0.5) -> None:
        """Point-to-point like moveJ: a jerk-limited profile streamed through the servo, then settle."""
        q = np.asarray(q, float)
        why = self.limits.check(q)
        if why:
            raise SetpointRejected(f"move refused: {why}")
        s = self.state()
        gen = ruckig.Ruckig(self.dof, self.period_s)
        inp, out = ruckig.InputParameter(self.dof), ruckig.OutputParameter(self.dof)
        inp.current_position, inp.current_velocity = s.q.tolist(), s.qd.tolist()
        inp.current_acceleration = [0.0] * self.dof
        inp.target_position = q.tolist()
        inp.max_velocity = (self.limits.velocity * speed).tolist()
        inp.max_acceleration = [3.0] * self.dof
        inp.max_jerk = [30.0] * self.dof
        self.clock.begin_run()
        t = self.clock.now()
        result = ruckig.Result.Working
        while result == ruckig.Result.Working:
            result = gen.update(inp, out)
            t += self.period_s
            self.servo(out.new_position, out.new_velocity, out.new_acceleration)
            self.clock.wait_until(t)
            out.pass_to_input(inp)
        # wait out the tracking lag until the joints are at rest on the target
        deadline = t + 2.0
        while t < deadline:
            s = self.state()
            if np.abs(s.q - q).max() < 1e-3 and np.abs(s.qd).max() < 1e-2:
                break
            self.servo(q, np.zeros(self.dof), np.zeros(self.dof))
            t += self.period_s
            self.clock.wait_until(t)

    def stop(self) -> None:
        # The controller's own stop acts at once (no servo lag): hold where the joints will come to rest.
        s = self.state()
        stopping = s.qd * np.abs(s.qd) / (2 * 10.0)
        self.world.hold(s.q + stopping)


class SimGripper(Gripper):
    name = "gripper.sim"

    def __init__(self, world: SimWorld):
        self.world = world
        self._t_command: float | None = None

    def grasp(self) -> float:
        self.world.attach_projectile()
        self._t_command = self.world.time
        return self._t_command

    def release(self) -> float:
        self._t_command = self.world.time
        self.world.schedule_release(self._t_command)
        return self._t_command

    def loosen(self) -> float:
        self.world.loosen()
        return self.world.time

    def regrasp(self, shift_m: float, tilt_rad: float) -> float:
        try:
            self.world.regrasp(shift_m, math.degrees(tilt_rad))
        except ValueError as e:
            raise DeviceError(f"{self.name}: {e}") from None
        self._t_command = self.world.time
        return self._t_command

    def state(self) -> GripperState:
        return GripperState(holding=self.world.holding, t_command=self._t_command)
