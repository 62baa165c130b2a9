"""The stored default layout (blueprint): the cell and the landing camera on top, the gripper/object lanes beside
them, the joint plots (measured vs commanded, throws lined up) and the events and log below."""
from __future__ import annotations

from throwctl.record.topics import TACTILE_IMAGE_TOPIC
from throwctl.view.read import COMMANDED, MEASURED
from throwctl.view.session_data import SessionData


def blueprint(d: SessionData):
    """The stored default layout: the cell, the camera, gripper/object lanes, joint plots, events and log."""
    import rerun.blueprint as rrb

    n_joints = max((c["q"].shape[1] for c in (d.columns.get(MEASURED), d.columns.get(COMMANDED))
                    if c is not None and "q" in c), default=0)
    joints = [d.joint_name(j) for j in range(n_joints)]

    def plots(key: str, unit: str):
        return [rrb.TimeSeriesView(origin=f"/arm/{key}/{j}", name=f"{j} {key} ({unit})") for j in joints]

    lined_up = []
    if d.columns.get(MEASURED) is not None and d.throws:
        lined_up = [rrb.TimeSeriesView(origin="/", contents=[f"+ /throws/{th.index}/q/{j}" for th in d.throws],
                                       name=f"{j} q per throw (timeline throw_time)") for j in joints]
    tabs = [rrb.Grid(*v, name=n) for v, n in ((plots("q", "rad"), "joint q: measured vs commanded"),
                                             (plots("qd", "rad/s"), "joint qd: measured vs commanded"),
                                             (lined_up, "throws lined up")) if v]
    views = [rrb.Spatial2DView(origin="/world/camera", name="Landing camera")]
    if TACTILE_IMAGE_TOPIC in d.columns:
        views.append(rrb.Spatial2DView(origin="/tactile/image", name="Gel (marker flow ×100)"))
    right = rrb.Vertical(rrb.Horizontal(*views),
                         rrb.StateTimelineView(origin="/", contents=["+ /gripper", "+ /projectile/state"],
                                               name="Gripper and object"), row_shares=[3, 1])
    top = rrb.Horizontal(rrb.Spatial3DView(origin="/world", name="Cell"), right, column_shares=[3, 2])
    events = rrb.TextLogView(origin="/", contents=["+ /events", "+ /log"], name="Events and log")
    bottom = rrb.Horizontal(rrb.Tabs(*tabs), events, column_shares=[3, 2]) if tabs else events
    return rrb.Blueprint(rrb.Vertical(top, bottom, row_shares=[3, 2]), rrb.TimePanel(timeline="time"),
                         collapse_panels=False)
