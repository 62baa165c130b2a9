"""The tactile probe (DartBot's): how the grasped object loads the gel at two attitudes of the hand.

Grasp the object, take the gel's reference (the grasp's own press, the object's weight still on the table),
lift with the gripper as it is (0°), record; tilt the gripper 90° about its x axis (the fingers' closing axis),
record. At each attitude the markers' flow from the reference gives the ten largest displacements (ascending):
the 20 values DartBot's policy reads. The object's weight shears the gel and its moment about the fingers twists
it, and the two attitudes weigh the two differently, so together they tell mass from where the centre of mass
sits in the hand (which sets how the object pivots when the grip loosens).

The probe belongs to a throw: `index` is the throw it reveals the grasp of (a simulated cell draws the grasp per
throw). A session records what it measured (`Session.probe`: `/tactile/probe`, both attitudes' features and
marker fields, and `/tactile/image`, the reference frame and each attitude's last).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.base import Frame, Tactile
from throwctl.perception.tactile import TactileFeatures, detect, features, grid_order, track

TILT_RAD = math.pi / 2
SETTLE_S = 0.3                 # held still at each attitude before the frame: the arm's servo lag dies out
MAX_FLOW_PX = 15.0             # a marker moves less than half the marker pitch between reference and load
FRAMES = 8                     # frames averaged at each attitude (a third of a second at the Mini's 25 fps)


class ProbeError(ValueError):
    """The probe cannot run here (no tactile sensor, an arm that cannot tilt its gripper): one line."""


@dataclass(frozen=True)
class Attitude:
    name: str                         # "0°" or "90°"
    features: TactileFeatures
    flow: np.ndarray                  # (markers, 2) px, reference order; NaN where a marker was not found
    found: int                        # markers tracked (of rows × cols)
    frame: Frame                      # the last of the frames averaged (what the record shows)


@dataclass(frozen=True)
class Probe:
    reference: np.ndarray             # the reference markers (rows·cols, 2) px
    attitudes: tuple[Attitude, Attitude]
    reference_frame: Frame

    def vector(self) -> np.ndarray:
        """DartBot's 20 tactile values: the ten largest displacements at 0°, then at 90°."""
        return np.concatenate([a.features.top for a in self.attitudes])

    def to_dict(self) -> dict:
        return {"features": self.vector().tolist(),
                "attitudes": [{"name": a.name, "top": a.features.top.tolist(), "found": a.found,
                               "centroid": a.features.centroid.tolist(), "shear": a.features.shear.tolist(),
                               "twist_rad": a.features.twist_rad} for a in self.attitudes]}

    def frames(self) -> list[tuple[str, Frame]]:
        """(role, frame): the reference, then each attitude's."""
        return [("reference", self.reference_frame)] + [(a.name, a.frame) for a in self.attitudes]

    def message(self, t: float, index: int, sensor: str) -> dict:
        """The `/tactile/probe` record."""
        return {"t": t, "throw": index, "sensor": sensor, **self.to_dict(),
                "reference": self.reference.tolist(),
                "flow": [np.where(np.isfinite(a.flow), a.flow, None).tolist() for a in self.attitudes]}


def tactile_sensor(devices) -> tuple[str, Tactile]:
    """The rig's tactile sensor (the first named), or ProbeError saying what to add."""
    for name, sensor in devices.sensors.items():
        if isinstance(sensor, Tactile):
            return name, sensor
    raise ProbeError('the rig has no tactile sensor: add one, e.g. [sensors.gel] type = "gelsight.sim" '
                     '(or "gelsight.uvc" on the real cell)')


def tilted(planner, q) -> np.ndarray:
    """The joint positions that turn the gripper at q by TILT_RAD about its own x axis, its grasp point kept."""
    c, s = math.cos(TILT_RAD), math.sin(TILT_RAD)
    q_tilt = planner.turned(q, np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]))
    if q_tilt is None:
        raise ProbeError(f"the probe tilts the gripper 90° about its x axis: a {planner.kind} cannot from "
                         f"{np.round(q, 3).tolist()}")
    return q_tilt


def flow_features(sensor: Tactile, reference: np.ndarray, name: str, frames: int = FRAMES) -> Attitude:
    """The marker flow from `reference`, the mean over `frames` consecutive frames (a 4 g dart moves the markers
    by a tenth of a pixel, a few times one frame's tracking noise: the mean of 8 cuts that noise ~2.8×), and its
    features. A marker counts when it was found in every frame."""
    shots = [sensor.capture() for _ in range(frames)]
    flow = np.stack([track(reference, detect(f.color), MAX_FLOW_PX) - reference for f in shots]).mean(axis=0)
    return Attitude(name, features(reference, flow), flow, int(np.isfinite(flow).all(axis=1).sum()), shots[-1])


def reference_markers(sensor: Tactile, frames: int = FRAMES) -> tuple[np.ndarray, Frame]:
    """The reference markers, row by row, the mean over `frames` reference frames (the flow is measured from
    them at both attitudes, so their noise would count as much as all of an attitude's frames together), and the
    last of those frames."""
    layout = sensor.markers
    shots = [sensor.reference() for _ in range(frames)]
    grids = [grid_order(detect(f.color), layout.rows, layout.cols) for f in shots]
    return np.mean(grids, axis=0), shots[-1]


def run_probe(devices, executor, planner, index: int, q_home) -> Probe:
    """Grasp (the throw `index`'s grasp), reference, lift at 0° and record, tilt 90° and record, back to
    `q_home`. Moves are checked like any (planner.move) and run through `executor` (recorded)."""
    name, sensor = tactile_sensor(devices)
    q_tilt = tilted(planner, np.asarray(q_home, float))
    truth = devices.truth
    if truth is not None:
        truth.begin_throw(index)
    def go(q, what: str) -> None:
        move = planner.move(devices.arm.state().q, q, what)
        if move is not None:
            executor.move(move, index)

    if devices.gripper.state().holding:
        executor.grip("open", index)
        executor.hold(devices.arm.state().q, SETTLE_S, index)
    executor.grip("close", index)
    reference, reference_frame = reference_markers(sensor)
    attitudes = []
    for label, q in (("0°", np.asarray(q_home, float)), ("90°", q_tilt)):
        go(q, f"the probe's move to {label}")
        executor.hold(q, SETTLE_S, index)
        attitudes.append(flow_features(sensor, reference, label))
    go(q_home, "the probe's move back")
    return Probe(reference, tuple(attitudes), reference_frame)
