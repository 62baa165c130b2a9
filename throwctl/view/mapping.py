"""The mapping, pure (no I/O): a session's data → the `Send` items for Rerun, every stream as columns
(`rr.send_columns`), never one `rr.log` per message. Each theme has its module; this one puts the world (z up,
the floor) first and the rest in order."""
from __future__ import annotations

from typing import Iterator

from throwctl.view.camera import camera
from throwctl.view.events import events, session_log
from throwctl.view.joints import joint_plots
from throwctl.view.robot import robot
from throwctl.view.send import Send
from throwctl.view.session_data import SessionData
from throwctl.view.tactile import tactile
from throwctl.view.throws_3d import throws_3d


def build(d: SessionData) -> Iterator[Send]:
    """Everything to send for the session, in order; a generator, so Rerun encodes and writes the first items
    (the images, the bulk of the bytes) on its own thread while the rest is still being mapped."""
    import rerun as rr

    yield Send("/world", static=rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    floor_z = float(d.rig.get("workspace", {}).get("floor_z_m", 0.0))
    yield Send("/world/floor", static=rr.Boxes3D(centers=[[1.0, 0.0, floor_z - 0.005]], half_sizes=[[2.0, 2.0, 0.005]],
                                                 colors=[(110, 110, 110, 255)], fill_mode="solid"))
    for part in (camera, tactile, joint_plots, robot, throws_3d, events, session_log):
        yield from part(d)
