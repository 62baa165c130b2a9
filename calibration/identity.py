"""The devices a calibration is measured on, as flat "section.key" → value pairs. Pure.

A record carries the identity of the devices it was made on (records.make(..., devices=...)), so a record made on
other devices is told apart from one made on these, and the key that differs can be named to the operator.

What identifies the devices depends on what a record calibrates:
- release_delay: the arm's backend (`arm.type`) and, on a controller, its address (`arm.host`); the gripper's
  backend and output (`gripper.type`, `gripper.output`); for an in-process simulation its whole `[sim]` section
  (the simulated cell's truth: its delay, jitter, servo lag, time step, pacing) except `sim.seed`, which picks a
  run's random draws, not the cell (`--seed` on every verb would otherwise put every record out of force), and
  how a dart sits and pivots in the fingers (`sim.grasp_*`, `sim.loosened_grip_damping_nms`: the object's
  hold, not what times the release).
- camera: the camera's backend, device and resolution (`camera.type`, `.device`, `.width`, `.height`).
- residual: what release_delay's are, and the object thrown (`projectile.*`): a residual is what the flight
  model misses for that object on those devices.
"""
from __future__ import annotations

import json

SIM_NOT_DEVICE = ("seed", "grasp_shift_sd_m", "grasp_tilt_sd_deg", "loosened_grip_damping_nms")
CAMERA_KEYS = ("type", "device", "width", "height")


def device_identity(rig, kind: str = "release_delay") -> dict:
    """The identity of `rig`'s devices (a throwctl.rig.Rig) for a record of `kind`: "section.key" → value."""
    d = rig.model_dump()
    if kind == "camera":
        return {f"camera.{k}": d["camera"][k] for k in CAMERA_KEYS}
    out = {"arm.type": d["arm"]["type"]}
    if not rig.simulated and "host" in d["arm"]:    # a simulated arm has no address; its host key is never read
        out["arm.host"] = d["arm"]["host"]
    out |= {f"gripper.{k}": d["gripper"][k] for k in ("type", "output") if k in d["gripper"]}
    if rig.simulated:
        out |= {f"sim.{k}": v for k, v in d["sim"].items() if k not in SIM_NOT_DEVICE}
    if kind == "residual":
        out |= {f"projectile.{k}": v for k, v in d["projectile"].items()}
    return json.loads(json.dumps(out))          # as a record holds it (a tuple is a list there)


def differences(recorded: dict, current: dict) -> list[tuple[str, object, object]]:
    """(key, recorded value, current value) for each key whose value differs; a key one side lacks has None."""
    return [(k, recorded.get(k), current.get(k)) for k in sorted(recorded.keys() | current.keys())
            if recorded.get(k) != current.get(k)]


def _value(v) -> str:
    return "none" if v is None else json.dumps(v)


def describe(diffs: list[tuple[str, object, object]], now: str = "this rig") -> str:
    """One line: "sim.release_delay_s = 0.047, this rig has 0.03; …" (`now`: what has the current values). Keys
    as rig errors name them ("[sim]" would also be taken for markup by the CLI's console)."""
    return "; ".join(f"{k} = {_value(was)}, {now} has {_value(is_)}" for k, was, is_ in diffs)
