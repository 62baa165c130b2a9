"""Device interfaces shared by every backend (simulated, emulated or real).

The interfaces are robot-agnostic: a 6-DoF UR5e and a 3-DoF delta robot are both an `Arm` with `dof` joints.
Time is always the *device* clock (seconds), never the host's, so that release timing is done against the
robot's own measurement stamps.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, Sequence, runtime_checkable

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


class ProgramStopped(DeviceError):
    """The controller's program is not running (stopped on the pendant, or by its watchdog); the link is up."""


class EmergencyStop(DeviceError):
    """The emergency stop is engaged."""


class SetpointRejected(DeviceError):
    """A setpoint outside the arm's limits was refused before it was sent."""


class BadMeasurement(DeviceError):
    """The device reported a state that cannot be true (e.g. a time that is not a finite, non-negative number)."""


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

    def __post_init__(self):
        # plain floats for `check`, which runs on every setpoint: a loop over six floats costs a seventh of the
        # same test in numpy on arrays this small
        object.__setattr__(self, "_bounds", tuple(zip(np.asarray(self.lower, float).tolist(),
                                                      np.asarray(self.upper, float).tolist(),
                                                      np.asarray(self.velocity, float).tolist())))

    def first_broken(self, setpoints) -> tuple[int, str] | None:
        """The first of many (q, qd, …) setpoints that breaks the limits, as (index, why), or None: one
        vectorised test, then `check` on the first suspect for its exact reason."""
        try:
            q = np.array([s[0] for s in setpoints], float)
            qd = np.array([s[1] for s in setpoints], float)
        except (TypeError, ValueError):                 # ragged or not numbers: find the one by hand
            q = qd = None
        if q is not None and q.ndim == 2 and q.shape[1:] == qd.shape[1:] == (len(self._bounds),):
            ok = ((q >= self.lower) & (q <= self.upper)).all(axis=1) & (np.abs(qd) <= self.velocity).all(axis=1)
            suspects = np.flatnonzero(~ok).tolist()
        else:
            suspects = range(len(setpoints))
        for k in suspects:
            why = self.check(setpoints[k][0], setpoints[k][1])
            if why:
                return k, why
        return None

    def check(self, q, qd=None) -> str | None:
        """Return why (q, qd) breaks the limits, or None when it is inside them. Not one value per joint, or a
        value that is not a number (NaN: it fails no comparison, so it would pass a plain range test), breaks
        them too."""
        bounds = self._bounds
        if len(q) != len(bounds) or qd is not None and len(qd) != len(bounds):
            return (f"{len(q)} joint positions" + ("" if qd is None else f" and {len(qd)} speeds")
                    + f" for a {len(bounds)}-joint arm")
        for i, (x, (lo, hi, _)) in enumerate(zip(q, bounds)):
            if not lo <= x <= hi:
                return (f"joint {i + 1} position is not a number" if x != x else
                        f"joint {i + 1} position {float(x):.3f} rad outside [{lo:.3f}, {hi:.3f}]")
        if qd is not None:
            for i, (v, (_, _, vmax)) in enumerate(zip(qd, bounds)):
                if not abs(v) <= vmax:
                    return (f"joint {i + 1} speed is not a number" if v != v else
                            f"joint {i + 1} speed {abs(float(v)):.3f} rad/s above {vmax:.3f}")
        return None


@dataclass(frozen=True, eq=False)
class RobotModel:
    """What an arm declares about itself, for everything that records, draws or sizes by it: its joints and their
    limits, and the frames `/tf` and the viewer show, with the forward kinematics that places them.

    `spec` builds the same model again where the arm is not open (the recorder's writer process, the viewer): a
    "module:function" and its keyword arguments, all plain data."""

    kind: str                          # the robot kind, e.g. "ur5e"; planners are chosen by it
    joint_names: tuple[str, ...]
    limits: JointLimits
    frames: tuple[str, ...]            # the /tf frames, e.g. base … tcp
    parents: tuple[int, ...]           # each frame's parent (an index into `frames`), -1 for the world
    poses: Callable[[Sequence[float]], np.ndarray] = field(repr=False)   # q → world ← frame, (len(frames), 4, 4)
    spec: tuple[str, dict] = ("", {})
    # what a viewer draws as the robot's links, as pairs of frame names; empty: each frame joined to its parent
    # (right for a serial chain; a parallel robot's bars do not follow its frame tree)
    links: tuple[tuple[str, str], ...] = ()

    @property
    def dof(self) -> int:
        return len(self.joint_names)


def build_model(spec: tuple[str, dict] | list) -> RobotModel:
    """The RobotModel a `spec` names (RobotModel.spec)."""
    import importlib
    target, kwargs = spec
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)(**kwargs)


@dataclass(frozen=True)
class Landing:
    point: np.ndarray      # the object's centre (a dart's head's) at first touch-down, projected onto the surface
    t: float
    surface: str           # "target" or "floor"
    velocity: np.ndarray
    held: bool = False     # the surface kept it (a sticky target; a dart only face first)
    face_angle_deg: float | None = None     # a dart: its heading from square into the surface, at the touch

    def to_dict(self) -> dict:
        """As plain data (an emulator's status, a log line)."""
        return {"t": float(self.t), "point": [float(v) for v in self.point], "surface": self.surface,
                "velocity": [float(v) for v in self.velocity], "held": bool(self.held),
                "face_angle_deg": None if self.face_angle_deg is None else float(self.face_angle_deg)}

    @classmethod
    def from_dict(cls, d: dict) -> "Landing":
        return cls(point=np.array(d["point"], float), t=float(d["t"]), surface=d["surface"],
                   velocity=np.array(d["velocity"], float), held=bool(d["held"]),
                   face_angle_deg=d["face_angle_deg"])


@dataclass(frozen=True)
class GripperState:
    holding: bool
    t_command: float | None  # device time of the last open/close command


# --------------------------------------------------------------------------------------------- interfaces
# The interfaces are base classes: a backend subclasses one and inherits the lifecycle's no-op defaults, so the
# loop and the session call every hook unconditionally instead of asking whether a backend has it.
class Device:
    """What every device shares: connected is not armed. `connect` opens the link (a device that is connected
    does not move); `disconnect` closes it and frees what it holds. Both are idempotent."""

    name: str                      # the backend's type name, e.g. "ur5e.sim"

    def connect(self) -> None:
        pass

    def disconnect(self) -> None:
        pass


class Clock:
    """The loop's clock. In lock-step simulation waiting advances the physics; on hardware it sleeps."""

    def now(self) -> float:
        raise NotImplementedError

    def wait_until(self, t: float) -> None:
        raise NotImplementedError

    def lateness(self, t: float) -> float:
        """How far behind the instant t the caller is now (s): 0 in lock-step simulation, where nothing runs
        ahead; against the wall clock when paced; against the robot's own clock on hardware."""
        return 0.0

    def begin_run(self) -> None:
        """A control run is about to start its first wait (a paced simulation re-anchors its wall grid: the
        simulation stood still since the last run)."""


class Arm(Device):
    """A joint-space arm streamed one setpoint per control period.

    A run's lifecycle, as the control loop drives it: `prepare_servo()` before the first setpoint (arm the
    stream), `servo()` once per period, `finish_servo()` after the last (disarm); `stop()` on any fault."""

    period_s: float
    limits: JointLimits
    model: RobotModel              # what it is: joints, frames, forward kinematics (sizes the record, the viewer)
    clock: Clock                   # the arm's own clock: the loop's, and the release timer's
    helper_threads: tuple[int, ...] = ()   # native threads the driver's link needs above the loop's priority
    lost: bool = False             # the link dropped: nothing more goes over it, a new connection is needed

    @property
    def dof(self) -> int:
        return self.model.dof

    def state(self) -> JointState:
        """Latest measured state (device timestamp)."""
        raise NotImplementedError

    def state_into(self, q: np.ndarray, qd: np.ndarray) -> JointState:
        """The state read into the given arrays (which the JointState then holds), so a recording control loop
        allocates nothing per cycle (throwctl.record.journal). This default copies `state()`."""
        s = self.state()
        q[:] = s.q
        qd[:] = s.qd
        return JointState(s.t, q, qd)

    def prepare_servo(self) -> None:
        """Before a run's first setpoint: arm the stream (e.g. a controller watchdog)."""

    def servo(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        """Send one setpoint; called once per control period."""
        raise NotImplementedError

    def finish_servo(self) -> None:
        """After a run's last setpoint: end the stream and disarm what `prepare_servo` armed."""

    def move_to(self, q: np.ndarray, speed: float = 0.5) -> None:
        """Blocking point-to-point move to q at `speed` (fraction of the joint speed limits)."""
        raise NotImplementedError

    def stop(self) -> None:
        """Bring the arm to rest now."""
        raise NotImplementedError

    def resume(self) -> str:
        """Bring the controller back to where it takes commands after a stop (nothing moves); what was done."""
        return "nothing to resume: this arm has no controller program"


class Gripper(Device):
    def grasp(self) -> float:
        """Take hold of the object; returns the command's device time."""
        raise NotImplementedError

    def release(self) -> float:
        """Let go; returns the command's device time (the object leaves after the gripper's delay)."""
        raise NotImplementedError

    def loosen(self) -> float:
        """Ease the grip so the object pivots about the fingers' closing axis (DartBot's throw); returns the
        command's device time. A gripper that only opens and closes cannot."""
        raise DeviceError(f"{self.name} only opens and closes: it cannot loosen its grip")

    def regrasp(self, shift_m: float, tilt_rad: float) -> float:
        """Grasp the object again where it was last grasped, `shift_m` further along it (towards a dart's head)
        and turned `tilt_rad` about the fingers' closing axis (DartBot's regrasp: the hand moves along the
        sensor's y and turns about its x); returns the command's device time."""
        raise DeviceError(f"{self.name} cannot regrasp: on this cell the object would have to be put down and "
                          "picked up again, which it has no station for")

    def state(self) -> GripperState:
        raise NotImplementedError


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

    def begin_throw(self, index: int) -> None:
        """The next release is throw ``index`` of the session: a simulation draws that throw's randomness
        (release jitter) from (seed, index), so replaying throw N reproduces it."""

    def projectile_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position and orientation (w, x, y, z) of the object."""

    def close(self) -> None:
        """Let go of what it holds (an emulator's link); a simulation's world has nothing to free."""


# --------------------------------------------------------------------------------------------- cameras
# Colour is BGR uint8 (H, W, 3), OpenCV's order; depth is uint16 millimetres along the optical axis, 0 where
# there is no measurement, registered to the colour image. The camera frame is OpenCV's (x right, y down,
# z forward); a pose is world ← camera: p_world = rotation @ p_camera + translation.
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention: the centre of the top-left pixel is (0, 0))."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)   # OpenCV order k1 k2 p1 p2 [k3 k4 k5 k6 …]

    @property
    def matrix(self) -> np.ndarray:
        """The 3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, float)

    @classmethod
    def from_fov(cls, width: int, height: int, fovy_deg: float) -> "Intrinsics":
        """Square pixels, principal point at the image centre, vertical field of view `fovy_deg`."""
        fy = (height / 2.0) / np.tan(np.radians(fovy_deg) / 2.0)
        return cls(fx=float(fy), fy=float(fy), cx=(width - 1) / 2.0, cy=(height - 1) / 2.0,
                   width=int(width), height=int(height))

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height, "distortion": list(self.distortion)}

    @classmethod
    def from_dict(cls, d: dict) -> "Intrinsics":
        return cls(fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
                   width=int(d["width"]), height=int(d["height"]),
                   distortion=tuple(float(x) for x in d.get("distortion", (0.0,) * 5)))


@dataclass(frozen=True)
class CameraPose:
    """World ← camera (OpenCV camera axes): p_world = rotation @ p_camera + translation."""

    rotation: np.ndarray      # 3×3, orthonormal
    translation: np.ndarray   # 3, the camera centre in the world, m

    @property
    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def to_world(self, p_camera) -> np.ndarray:
        return np.asarray(p_camera, float) @ self.rotation.T + self.translation

    def to_camera(self, p_world) -> np.ndarray:
        return (np.asarray(p_world, float) - self.translation) @ self.rotation

    def to_dict(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation": self.translation.tolist()}


@dataclass(frozen=True)
class Frame:
    """One capture. `t` is the device clock (s); `pose` is world ← camera at that instant, None if unknown."""

    t: float
    color: np.ndarray                         # (H, W, 3) uint8, BGR
    depth: np.ndarray | None = None           # (H, W) uint16, mm, 0 = no data; None for colour-only cameras
    index: int = 0                            # capture counter of the camera that took it
    pose: CameraPose | None = None
    meta: dict = field(default_factory=dict)  # backend extras (e.g. host time, exposure)

    @property
    def shape(self) -> tuple[int, int]:
        return self.color.shape[:2]


class Sensor(Device):
    """A device that measures when asked: a landing camera, a tactile sensor. The rig names each one; `kind`
    says what it produces."""

    kind: str = "sensor"

    def capture(self) -> Frame:
        """One fresh measurement, stamped with the device's clock."""
        raise NotImplementedError


@dataclass(frozen=True)
class MarkerLayout:
    """The marker grid printed on a tactile sensor's gel, as it shows on the sensor's processed frame."""

    rows: int
    cols: int
    pitch_px: float


class Tactile(Sensor):
    """A vision-based tactile sensor (a GelSight): `capture()` gives the processed gel image (`Frame.color`,
    BGR), stamped in the device's clock; `reference()` the unloaded gel's frame the markers' displacements are
    measured from (taken when asked: the gel must be touching nothing then); `markers` the grid on the gel."""

    kind = "tactile"
    markers: MarkerLayout

    def reference(self) -> Frame:
        """A fresh frame of the unloaded gel."""
        return self.capture()


class Camera(Sensor):
    """A camera that captures only when asked (no free-running stream the caller has to drain). `connect`
    starts the device; `capture()` connects on first use."""

    kind = "camera"
    intrinsics: Intrinsics
    has_depth: bool

    def capture(self) -> Frame:
        """One fresh frame: colour, depth when the camera has it, device timestamp, pose when known."""
        raise NotImplementedError

    def pose(self) -> CameraPose | None:
        """World ← camera now (OpenCV axes), or None when the camera is not located in the world."""
        return None
