"""The emulated controller's robot as the MuJoCo delta of a rig's cell (`SimPlant`), so an EGM client moves, and
throws with, the same twin `delta.sim` runs in-process.

Lag, counted once. The controller's `\\LpFilter` (20 Hz, first order) is the controller's, so it is here, in
front of the twin, as in `LowPassPlant`. The twin's drive already delays its reference by the cell's
`servo_lag_s` (14 ms in the delta's [sim] defaults: the whole EGM lag); behind a filter that trails a ramp by
10.1 ms, and a controller that sends before it moves (a reply waits one period for the next step), that would
count the lag twice. So the cell's servo_lag_s is set to the drive's own delay, DRIVE_DELAY_S = 0 (as in
LowPassPlant): reference → measured is then ~14 ms, as with LowPassPlant, inside the manual's 10–20 ms.

Each 4 ms cycle (the controller's cycle thread is the only caller): the filter steps on the newest reference,
its output (with its rate and acceleration by differences) is pushed into the world stamped with the cycle's
end, as LowPassPlant stamps its filter's output, and the
physics steps to the cycle's controller time (plant time = controller time: both start at 0 and advance one
period a cycle). The gripper: a digVal that opens (`open_level`) schedules the release at the world's time
when the packet is applied — one period after the sample that packet answered — and the object leaves after the
cell's true delay and jitter (each release its own throw index, so its jitter is drawn anew); the other level
puts the object back in the cup (a pick). What really happened goes to stderr, one line each, JSON after
the word (the emulator's truth, as the UR emulator's `throwctl status` is):

    emulator: release {"t_command": 3.204, "release_at": 3.2391, "released_t": 3.2391, "throw": 1}
    emulator: landing {"t": 3.71, "point": [x, y, z], "surface": "floor", "velocity": [vx, vy, vz], "held": false, …}

The same truth is served over the network (it is a `TruthPlant`: RWS's private /throwctl/… routes), so a
session on another machine scores its throws as the in-process simulation does: each cycle publishes what
happened (`truth_status()`, read by RWS threads), and the target and the throw index are set on the cycle
thread (`Controller.apply`). A throw index given by `begin_throw` is the next release's (its jitter drawn
from (seed, index), as in-process); without one, releases count 1, 2, … themselves.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import replace

import numpy as np

from drivers.delta import kinematics
from drivers.delta.emulator.controller import TruthPlant
from drivers.delta.model import geometry_of
from drivers.sim.config import Cell
from drivers.sim.factories import new_world

__all__ = ["SimPlant", "DRIVE_DELAY_S"]

DRIVE_DELAY_S = 0.0


class SimPlant(TruthPlant):
    """The MuJoCo delta behind the controller's joint low-pass (see the module doc)."""

    def __init__(self, cell: Cell, *, cutoff_hz: float = 20.0, drive_delay_s: float = DRIVE_DELAY_S,
                 open_level: bool = True, log=None):
        if cell.robot is None or cell.robot.kind != "delta":
            raise ValueError("the sim plant needs a delta cell (Cell.robot: a delta's RobotModel)")
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise ValueError(f"low-pass cutoff must be a positive frequency, got {cutoff_hz}")
        cell = replace(cell, sim=cell.sim.model_copy(update={"servo_lag_s": float(drive_delay_s)}))
        self.cell = cell
        self.world = w = new_world(cell)
        self.geometry = geometry_of(cell.robot)
        lim = cell.robot.limits
        self._lo, self._hi = np.asarray(lim.lower, float), np.asarray(lim.upper, float)
        self.tau_s = 1.0 / (2 * math.pi * float(cutoff_hz))
        self.open_level = bool(open_level)
        self.log = log or (lambda msg: print(f"emulator: {msg}", file=sys.stderr, flush=True))
        q0 = w.arm_state()[1]
        self._f = q0.copy()                 # the filter's output
        self._fd = np.zeros_like(q0)
        self._ref = q0.copy()
        self._t = w.time
        self._tool = w.model.body("tool").id
        self._releases = 0
        self._next_throw: int | None = None         # begin_throw's index, for the next release only
        self._throw: int | None = None              # the index of the latest release
        self._t_command: float | None = None
        self._told_release = self._told_landing = True     # nothing to tell before the first release
        m = w.model
        self._target_mocap = int(m.body_mocapid[m.body("target").id])
        self._target_disc = m.geom("target_disc").id
        self._target = self._read_target()
        self._published = self._snapshot()

    def joints(self) -> list[float]:
        return self.world.arm_state()[1].tolist()

    def set_reference(self, q) -> None:
        if len(q) != len(self._ref):
            raise ValueError(f"reference has {len(q)} axes, the robot {len(self._ref)}")
        self._ref = np.clip(np.asarray(q, float), self._lo, self._hi)

    def step(self, dt: float) -> None:
        a = 1.0 - math.exp(-dt / self.tau_s)
        f = self._f + a * (self._ref - self._f)
        fd = (f - self._f) / dt
        w = self.world
        self._t += dt
        # stamped at the cycle's end, where the filter's output belongs (LowPassPlant's convention): the drive
        # then reaches it drive_delay_s later
        w.push_setpoint(f, fd, (fd - self._fd) / dt, self._t)
        self._f, self._fd = f, fd
        w.step_until(self._t)
        self._tell()
        self._published = self._snapshot()

    def set_output(self, value: bool) -> None:
        w = self.world
        if bool(value) == self.open_level:
            if w.holding and w.release_at is None:
                self._releases += 1
                self._throw = self._releases if self._next_throw is None else self._next_throw
                self._next_throw = None
                w.begin_throw(self._throw)
                self._t_command = w.time
                w.schedule_release(self._t_command)
                self._told_release = self._told_landing = False
        else:
            w.attach_projectile()           # a pick: the object back in the cup
            self._told_release = self._told_landing = True

    def cartesian(self) -> tuple[list[float], list[float]]:
        """The TCP in the base frame by the analytic FK of the measured joints (the world's own positions lag a
        physics step); the tool's orientation from the world (the base's axes are the world's)."""
        q = self.world.arm_state()[1]
        x = kinematics.fk(self.geometry, q)
        return [float(v) for v in x[:3]], [float(v) for v in self.world.data.xquat[self._tool]]

    def _tell(self) -> None:
        w = self.world
        if not self._told_release and w.released_t is not None:
            self._told_release = True
            self.log("release " + json.dumps({"t_command": self._t_command, "release_at": w.release_at,
                                              "released_t": w.released_t, "throw": self._throw}))
        if not self._told_landing and w.landing is not None:
            self._told_landing = True
            self.log("landing " + json.dumps(w.landing.to_dict()))

    # ------------------------------------------------------------------ the truth, served over RWS
    def _snapshot(self) -> tuple:
        """What this cycle leaves for RWS threads: copies only (the world changes under them)."""
        w = self.world
        pos, quat = w.projectile_pose()
        return (w.time, w.holding, self._t_command if w.release_at is not None else None, w.release_at,
                w.released_t, w.landing, self._throw, self._next_throw, pos.tolist(), quat.tolist(), self._target)

    def _read_target(self) -> dict:
        """The target as the world has it (mocap pose, disc radius, stickiness), not as it was asked for."""
        w = self.world
        d, m = w.data, w.model
        qw, qx, qy, qz = (float(v) for v in d.mocap_quat[self._target_mocap])
        normal = [2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)]   # R·ẑ
        return {"position": [float(v) for v in d.mocap_pos[self._target_mocap]], "normal": normal,
                "radius": float(m.geom_size[self._target_disc, 0]), "sticky": bool(w.sticky)}

    def truth_status(self) -> dict:
        (t, holding, t_command, release_at, released_t, landing, throw, next_throw, pos, quat,
         target) = self._published
        return {"t": t, "holding": bool(holding), "t_command": t_command, "release_at": release_at,
                "released_t": released_t, "throw": throw, "next_throw": next_throw,
                "landing": None if landing is None else landing.to_dict(),
                "projectile": {"position": pos, "orientation_wxyz": quat}, "target": target}

    def set_target(self, position, normal, radius: float, sticky: bool) -> None:
        self.world.set_target(position, normal, radius, sticky)
        self._target = self._read_target()
        self._published = self._snapshot()

    def begin_throw(self, index: int) -> None:
        self._next_throw = int(index)
        self._published = self._snapshot()
