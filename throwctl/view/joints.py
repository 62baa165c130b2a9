"""The joint plots: measured against commanded q and qd per joint on `time`, and each throw's measured q on
`throw_time` so the throws line up."""
from __future__ import annotations

import numpy as np

from throwctl.view.read import COMMANDED, MEASURED
from throwctl.view.send import Send, throw_colors, timelines
from throwctl.view.session_data import SessionData

_MEASURED_RGB, _COMMANDED_RGB = (31, 119, 180), (255, 127, 14)


def joint_plots(d: SessionData) -> list[Send]:
    """/arm/q|qd/<joint>/measured|commanded, and /throws/k/q/<joint>."""
    import rerun as rr

    out: list[Send] = []
    for topic, which, rgb in ((MEASURED, "measured", _MEASURED_RGB), (COMMANDED, "commanded", _COMMANDED_RGB)):
        c = d.columns.get(topic)
        if c is None:
            continue
        t = c["t"]
        for key, unit in (("q", "rad"), ("qd", "rad/s")):
            v = c.get(key)
            if v is None:
                continue
            for j in range(v.shape[1]):
                entity = f"/arm/{key}/{d.joint_name(j)}/{which}"
                out.append(Send(entity, static=rr.SeriesLines(names=f"{which} {key} ({unit})", colors=[rgb],
                                                              widths=1.5 if which == "measured" else 1.0)))
                out.append(Send(entity, rr.Scalars.columns(scalars=v[:, j]), timelines(d, t)))
            if topic == MEASURED and key == "q":
                out += _per_throw_q(d, t, v)
    return out


def _per_throw_q(d: SessionData, t: np.ndarray, q: np.ndarray) -> list[Send]:
    """Measured q of each throw on throw_time (and throw): the plots where throws line up."""
    import rerun as rr

    out: list[Send] = []
    for th, rgb in zip(d.throws, throw_colors(len(d.throws))):
        rows = np.nonzero((t >= th.start) & (t < th.end))[0]
        if rows.size == 0:
            continue
        times = timelines(d, t[rows], np.full(rows.size, th.index), per_throw=True)
        for j in range(q.shape[1]):
            entity = f"/throws/{th.index}/q/{d.joint_name(j)}"
            out.append(Send(entity, static=rr.SeriesLines(names=f"throw {th.index}", colors=[rgb])))
            out.append(Send(entity, rr.Scalars.columns(scalars=q[rows, j]), times))
    return out
