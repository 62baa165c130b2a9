"""What every recording says of itself in its MCAP metadata besides its own session record: the software that
wrote it and the arm it drove (its RobotModel, for the viewer and later readers)."""
from __future__ import annotations

import importlib.metadata as md
import json
import platform

from throwctl import __version__


def versions() -> dict[str, str]:
    out = {"throwctl": __version__, "python": platform.python_version()}
    for pkg in ("mujoco", "ruckig", "mcap", "numpy", "ur-rtde", "rerun-sdk"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def robot_metadata(model) -> dict[str, str]:
    return {"kind": model.kind, "joint_names": json.dumps(list(model.joint_names)),
            "frames": json.dumps(list(model.frames)), "links": json.dumps([list(link) for link in model.links]),
            "model": json.dumps(list(model.spec))}
