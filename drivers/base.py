"""Device interfaces shared by every backend (simulated, emulated or real).

The interfaces are robot-agnostic: a 6-DoF UR5e and a 3-DoF delta robot are both an `Arm` with `dof` joints.
Time is always the *device* clock (seconds), never the host's, so that release timing is done against the
robot's own measurement stamps.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


# --------------------------------------------------------------------------------------------- errors
class DeviceError(RuntimeError):
    """Base class of every error a backend raises."""


class BackendUnavailable(DeviceError):
    """A backend's SDK or library is missing; the message says how to install it."""


class ConnectionLost(DeviceError):
    """The link to the device went away (no fresh sample, socket closed)."""


class ProtectiveStop(DeviceError):
    """The controller stopped the arm (limit exceeded, collision)."""


class EmergencyStop(DeviceError):
    """The emergency stop is engaged."""


class SetpointRejected(DeviceError):
    """A setpoint outside the arm's limits was refused before it was sent."""


# --------------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class JointState:
    """Measured joint state, stamped with the device clock."""

    t: float
    q: np.ndarray
    qd: np.ndarray


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits published by the maker (acceleration is a planning choice, not a maker figure)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray

    def check(self, q: np.ndarray, qd: np.ndarray | None = None) -> str | None:
        """Return why (q, qd) breaks the limits, or None when it is inside them."""
        q = np.asarray(q, dtype=float)
        bad_q = (q < self.lower) | (q > self.upper)
        if bad_q.any():
            i = int(np.argmax(bad_q))
            return (f"joint {i + 1} position {q[i]:.3f} rad outside "
                    f"[{self.lower[i]:.3f}, {self.upper[i]:.3f}]")
        if qd is not None:
            qd = np.asarray(qd, dtype=float)
            bad_qd = np.abs(qd) > self.velocity
            if bad_qd.any():
                i = int(np.argmax(bad_qd))
                return f"joint {i + 1} speed {abs(qd[i]):.3f} rad/s above {self.velocity[i]:.3f}"
        return None


@dataclass(frozen=True)
class Landing:
    point: np.ndarray      # the object's centre at first touch-down, projected onto the surface it touched
    t: float
    surface: str           # "target" or "floor"
    velocity: np.ndarray


@dataclass(frozen=True)
class GripperState:
    holding: bool
    t_command: float | None  # device time of the last open/close command


# --------------------------------------------------------------------------------------------- interfaces
@runtime_checkable
class Clock(Protocol):
    """The loop's clock. In lock-step simulation waiting advances the physics; on hardware it sleeps."""

    def now(self) -> float: ...

    def wait_until(self, t: float) -> None: ...

    def lateness(self, t: float) -> float:
        """How far behind the instant t the caller is now (s): 0 in lock-step simulation, where nothing runs
        ahead; against the wall clock when paced; against the robot's own clock on hardware."""


@runtime_checkable
class Arm(Protocol):
    name: str
    dof: int
    period_s: float
    limits: JointLimits

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def state(self) -> JointState:
        """Latest measured state (device timestamp)."""

    def servo(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        """Send one setpoint; called once per control period."""

    def move_to(self, q: np.ndarray, speed: float = 0.5) -> None:
        """Blocking point-to-point move to q at `speed` (fraction of the joint speed limits)."""

    def stop(self) -> None:
        """Bring the arm to rest now."""


@runtime_checkable
class Gripper(Protocol):
    name: str

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def close(self) -> float:
        """Grasp; returns the command's device time."""

    def open(self) -> float:
        """Release; returns the command's device time (the object leaves after the gripper's delay)."""

    def state(self) -> GripperState: ...


@runtime_checkable
class GroundTruth(Protocol):
    """What a simulated or emulated cell knows and real hardware does not say: where the object really is."""

    source: str                     # "sim_truth", "emulator_truth"

    @property
    def holding(self) -> bool: ...

    @property
    def released_t(self) -> float | None: ...

    @property
    def landing(self) -> Landing | None: ...

    def set_target(self, position, normal, radius: float, sticky: bool) -> None:
        """Place the target (bin or board) where the next throw goes."""

    def projectile_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and orientation (w, x, y, z) of the object."""
