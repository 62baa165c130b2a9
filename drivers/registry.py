"""Backends by type name: the one list of every device throwctl can open, each with its config class and its
factory. A rig names `[arm] type = "ur5e.sim"`; its section is validated into that backend's config, and
`open_devices` builds exactly that or fails.

Config classes are pydantic only (cheap to import, so a rig is checked without any SDK); factories are imported
lazily ("module:function"), so a missing SDK only matters to the rig that asks for it, and the error says which
backend needed what. There is no silent fallback to a simulated device. A new device is one entry here (or a
`register` call, for a plug-in or a test's double) and its driver package.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from drivers.base import Arm, BackendUnavailable, Camera, Clock, Gripper, GroundTruth, Sensor
from drivers.config import ArmConfig, DeviceConfig, GripperConfig, SensorConfig


@dataclass(frozen=True)
class Backend:
    kind: str                      # "arm", "gripper" or "sensor"
    config: str                    # "module:Class", its rig section (a DeviceConfig)
    factory: str | None            # "module:function" (config, Context) → the device; None: no device ("none")
    simulated: bool = False        # lives in this process's simulated cell: needs a simulated arm
    arms: tuple[str, ...] = ()     # a gripper that works with these arm types only (empty: any, sim with sim)
    transport: str = ""            # an arm's name for `--backend` ("sim", "rtde")


BACKENDS: dict[str, Backend] = {
    "ur5e.sim": Backend("arm", "drivers.ur5e.config:UR5eArmConfig", "drivers.sim.factories:open_arm",
                        simulated=True, transport="sim"),
    "ur5e.rtde": Backend("arm", "drivers.ur5e.config:UR5eArmConfig", "drivers.ur5e.factories:open_arm",
                         transport="rtde"),
    "delta.sim": Backend("arm", "drivers.delta.config:DeltaArmConfig", "drivers.sim.factories:open_arm",
                         simulated=True, transport="sim"),
    "delta.egm": Backend("arm", "drivers.delta.config:DeltaArmConfig", "drivers.delta.factories:open_arm",
                         transport="egm"),
    "gripper.sim": Backend("gripper", "drivers.ur5e.config:OutputGripperConfig", "drivers.sim.factories:open_gripper",
                           simulated=True),
    "gripper.ur_io": Backend("gripper", "drivers.ur5e.config:OutputGripperConfig",
                             "drivers.ur5e.factories:open_gripper", arms=("ur5e.rtde",)),
    "gripper.egm": Backend("gripper", "drivers.delta.config:EgmGripperConfig", "drivers.delta.factories:open_gripper",
                           arms=("delta.egm",)),
    "none": Backend("sensor", "drivers.camera.config:CameraConfig", None),
    "kinect.sim": Backend("sensor", "drivers.camera.config:CameraConfig", "drivers.sim.camera:open_camera",
                          simulated=True),
    "kinect.k4a": Backend("sensor", "drivers.camera.config:CameraConfig", "drivers.camera.k4a:open_camera"),
    "camera.uvc": Backend("sensor", "drivers.camera.config:CameraConfig", "drivers.camera.uvc:open_camera"),
    "gelsight.uvc": Backend("sensor", "drivers.gelsight.config:GelSightConfig", "drivers.gelsight.uvc:open_sensor"),
    "gelsight.sim": Backend("sensor", "drivers.gelsight.config:SimGelSightConfig", "drivers.gelsight.sim:open_sensor",
                            simulated=True),
}


def register(type_name: str, backend: Backend) -> None:
    """Add a backend (a plug-in's device, a test's double); a type name is registered once."""
    if type_name in BACKENDS:
        raise ValueError(f"backend {type_name!r} is already registered")
    BACKENDS[type_name] = backend


def robot_kind(arm_type: str) -> str:
    """The robot an arm backend drives: "ur5e.sim" and "ur5e.rtde" are both a "ur5e"."""
    return arm_type.split(".", 1)[0]


def types(kind: str) -> list[str]:
    """The type names of `kind`'s backends, in the order they were registered."""
    return [name for name, b in BACKENDS.items() if b.kind == kind]


def backend(kind: str, type_name: str) -> Backend:
    b = BACKENDS.get(type_name)
    if b is None or b.kind != kind:
        raise BackendUnavailable(f"[{kind}] type {type_name!r} is not a known backend; "
                                 f"allowed: {', '.join(sorted(types(kind)))}")
    return b


def _load(target: str):
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


def config_class(kind: str, type_name: str) -> type[DeviceConfig]:
    """The config class of a backend (BackendUnavailable for a type that is not one of `kind`'s)."""
    return _load(backend(kind, type_name).config)


def works_with(gripper: str, arm: str) -> bool:
    """Whether a gripper backend can be used with an arm backend: one wired to certain arms' controllers only
    with those; otherwise a simulated gripper with a simulated arm, a real one with a real one."""
    g, a = backend("gripper", gripper), backend("arm", arm)
    return arm in g.arms if g.arms else g.simulated == a.simulated


# --------------------------------------------------------------------------------------------- opening
class Context:
    """What a factory may use besides its own config: the rig's simulated cell (`cell`, drivers.sim.config.Cell,
    None on hardware), the one world every simulated device shares (`world`, made by the first that needs it),
    the arm opened before the others (a gripper wired to its controller), and the cell's ground truth."""

    def __init__(self, cell=None):
        self.cell = cell
        self.world = None
        self.arm: Arm | None = None
        self.truth: GroundTruth | None = None


@dataclass(frozen=True)
class DeviceSet:
    """What a rig asks to open: its arm, gripper and named sensors' configs, and its simulated cell if any."""

    arm: ArmConfig
    gripper: GripperConfig
    sensors: dict[str, SensorConfig] = field(default_factory=dict)
    cell: object | None = None


@dataclass
class Devices:
    arm: Arm
    gripper: Gripper
    clock: Clock
    truth: GroundTruth | None = None       # a simulated or emulated cell's ground truth; None on hardware
    sensors: dict[str, Sensor] = field(default_factory=dict)   # by the rig's name for them
    backends: dict[str, str] = field(default_factory=dict)     # role → backend type name

    @property
    def camera(self) -> Camera | None:
        """The landing camera (the sensor the rig's [camera] section names), or None."""
        return self.sensors.get("camera")

    def close(self) -> None:
        for sensor in self.sensors.values():
            sensor.disconnect()
        self.gripper.disconnect()
        if self.truth is not None:
            self.truth.close()
        self.arm.disconnect()


def _factory(kind: str, type_name: str):
    target = backend(kind, type_name).factory
    try:
        return _load(target)
    except ImportError as e:
        raise BackendUnavailable(f"[{kind}] type {type_name!r} needs {e.name!r}, which is not installed") from e


def open_sensor(config: SensorConfig, context: Context | None = None) -> Sensor | None:
    """One sensor (None for `type = "none"`); a simulated one shares the context's world."""
    if backend("sensor", config.type).factory is None:
        return None
    return _factory("sensor", config.type)(config, context or Context())


def open_devices(want: DeviceSet) -> Devices:
    """Open the arm, the gripper and the sensors `want` names, connected (not armed: nothing moves)."""
    context = Context(want.cell)
    arm = _factory("arm", want.arm.type)(want.arm, context)
    context.arm = arm
    opened: list = []                       # closed again, last first, when a later one fails
    try:
        gripper = _factory("gripper", want.gripper.type)(want.gripper, context)
        arm.connect()
        opened.append(arm.disconnect)
        gripper.connect()
        opened.append(gripper.disconnect)
        sensors = {}
        for name, config in want.sensors.items():
            sensor = open_sensor(config, context)
            if sensor is not None:
                sensors[name] = sensor
                opened.append(sensor.disconnect)
    except BaseException:
        if context.truth is not None:
            opened.insert(0, context.truth.close)
        for close in reversed(opened):
            try:
                close()
            except Exception:                  # noqa: BLE001 - the error that stopped the opening comes first
                pass
        raise
    backends = ({"arm": arm.name, "gripper": gripper.name}
                | {("camera" if name == "camera" else f"sensor.{name}"): s.name for name, s in sensors.items()})
    return Devices(arm=arm, gripper=gripper, clock=arm.clock, truth=context.world or context.truth,
                   sensors=sensors, backends=backends)
