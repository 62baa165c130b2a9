"""The tactile sensor's probe frames (reference, 0°, 90°) and, on each attitude's frame, the markers' flow from the
reference as arrows, drawn `ARROW_GAIN` times longer than they are (a dart moves the markers by a tenth of a
pixel)."""
from __future__ import annotations

import numpy as np

from throwctl.record.topics import TACTILE_IMAGE_TOPIC
from throwctl.view.send import Send, send_rows, timelines
from throwctl.view.session_data import SessionData

ARROW_GAIN = 100.0
ENTITY = "/tactile/image"


def tactile(d: SessionData) -> list[Send]:
    """/tactile/image (the frames) and /tactile/image/flow (the arrows, from each attitude's frame on)."""
    import rerun as rr

    out: list[Send] = []
    images = d.columns.get(TACTILE_IMAGE_TOPIC)
    if images is None or not len(images["t"]):
        return out
    import pyarrow as pa

    blob = pa.concat_arrays(images["blob"]) if len(images["blob"]) > 1 else images["blob"][0]
    send_rows(d, out, ENTITY, images["t"], lambda r: rr.EncodedImage.columns(
        blob=blob.take(pa.array(r)), media_type=["image/jpeg"] * len(r)), given=images["throw"])
    frames = {(k, role): t for t, k, role in zip(images["t"], images["throw"], images["role"])}
    for m in d.messages.get("/tactile/probe", []):
        k = m.get("throw")
        reference = np.asarray(m["reference"], float)
        for attitude, flow in zip(m["attitudes"], m["flow"]):
            t = frames.get((k, attitude["name"]))
            if t is None:
                continue
            v = np.array([[np.nan, np.nan] if f is None or None in f else f for f in flow], float)
            ok = np.isfinite(v).all(axis=1)
            out.append(Send(f"{ENTITY}/flow", rr.Arrows2D.columns(
                origins=reference[ok], vectors=ARROW_GAIN * v[ok], colors=[(230, 60, 60)] * int(ok.sum()),
                radii=[0.8] * int(ok.sum())).partition([int(ok.sum())]),
                timelines(d, np.array([t]), None if k is None else np.array([k]))))
    return out
