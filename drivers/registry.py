"""Backends by type name. A rig names `[arm] type = "ur5e.sim"`; `open_devices` builds exactly that or fails.

Factories are imported lazily ("module:function"), so a missing SDK only matters to the rig that asks for it,
and the error says which backend needed what. There is no silent fallback to a simulated device.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from drivers.base import Arm, BackendUnavailable, Camera, Clock, Gripper, GroundTruth

# kind -> type name -> "module:factory"; a factory takes (section, rig, shared) and returns the device.
BACKENDS: dict[str, dict[str, str]] = {
    "arm": {"ur5e.sim": "drivers.sim.factories:open_arm", "ur5e.rtde": "drivers.ur5e.factories:open_arm"},
    "gripper": {"gripper.sim": "drivers.sim.factories:open_gripper",
                "gripper.ur_io": "drivers.ur5e.factories:open_gripper"},
    "camera": {"kinect.sim": "drivers.sim.camera:open_camera", "kinect.k4a": "drivers.camera.k4a:open_camera",
               "camera.uvc": "drivers.camera.uvc:open_camera"},
}


@dataclass
class Devices:
    arm: Arm
    gripper: Gripper
    clock: Clock
    truth: GroundTruth | None = None       # a simulated or emulated cell's ground truth; None on hardware
    camera: Camera | None = None           # the landing camera; None when the rig has none
    backends: dict[str, str] = field(default_factory=dict)

    def close(self) -> None:
        for closer in (getattr(self.camera, "close", None), self.gripper.disconnect,
                       getattr(self.truth, "close", None), self.arm.close):
            if closer is not None:
                closer()


def _factory(kind: str, type_name: str):
    known = BACKENDS.get(kind, {})
    if type_name not in known:
        raise BackendUnavailable(f"[{kind}] type {type_name!r} is not a known backend; "
                                 f"allowed: {', '.join(sorted(known))}")
    module, func = known[type_name].split(":")
    try:
        return getattr(importlib.import_module(module), func)
    except ImportError as e:
        raise BackendUnavailable(f"[{kind}] type {type_name!r} needs {e.name!r}, which is not installed") from e


def open_camera(rig: dict, shared: dict | None = None) -> Camera | None:
    """The rig's landing camera, or None for `type = "none"`; a simulated camera shares `shared`'s world."""
    section = rig.get("camera") or {"type": "none"}
    if section["type"] == "none":
        return None
    return _factory("camera", section["type"])(section, rig, {} if shared is None else shared)


def open_devices(rig: dict) -> Devices:
    """Build the arm, gripper and camera the rig names. `rig` is the rig as plain data (sections of dicts)."""
    shared: dict = {}
    arm = _factory("arm", rig["arm"]["type"])(rig["arm"], rig, shared)
    gripper = _factory("gripper", rig["gripper"]["type"])(rig["gripper"], rig, shared)
    arm.connect()
    gripper.connect()
    camera = open_camera(rig, shared)
    backends = {"arm": arm.name, "gripper": gripper.name} | ({"camera": camera.name} if camera else {})
    return Devices(arm=arm, gripper=gripper, clock=arm.clock, truth=shared.get("world") or shared.get("truth"),
                   camera=camera, backends=backends)
