"""Frames for one throw: the few captures landing detection needs, timed on the device clock.

In simulation `clock.wait_until` advances the physics (lock-step), so "50 ms apart" is 50 ms of sim time and
the arm holds its last setpoint meanwhile. Call these when the arm is at rest and the loop is not running
(each simulated capture renders for ~0.1 s of wall time).
"""
from __future__ import annotations

from drivers.base import Camera, Frame
from throwctl.perception.calibration import CameraCalibration
from throwctl.perception.landing import DetectorParams, LandingDetection, ObjectShape, detect_landing_for_throw

FRAMES_AFTER = 3           # after-landing frames (the detector needs the object still in the last two)
FRAME_GAP_S = 0.05         # between them, device time
MAX_EXTRA_FRAMES = 3       # more frames while the object is still moving


def capture_after(camera: Camera, clock, n: int = FRAMES_AFTER, gap_s: float = FRAME_GAP_S) -> list[Frame]:
    """`n` frames `gap_s` apart on the device clock, the first one now."""
    frames = []
    for k in range(n):
        if k:
            clock.wait_until(clock.now() + gap_s)
        frames.append(camera.capture())
    return frames


def observe_landing(camera: Camera, clock, reference: Frame, target, object_radius: float | ObjectShape, *,
                    calibration: CameraCalibration | None = None, n: int = FRAMES_AFTER,
                    gap_s: float = FRAME_GAP_S, max_extra: int = MAX_EXTRA_FRAMES,
                    object_height: float | None = None, params: DetectorParams = DetectorParams()
                    ) -> tuple[LandingDetection, CameraCalibration | None, list[Frame]]:
    """Capture `n` frames, detect; while the object is still moving capture up to `max_extra` more (one at a time,
    `gap_s` apart) and detect again on all of them. Returns (detection, calibration used, frames captured).

    `object_radius`: a ball's radius, or the object's shape (an `ObjectShape`, or the rig's [projectile] section:
    a box's resting height and image size come from its edges)."""
    object_radius = ObjectShape.of(object_radius)
    frames = capture_after(camera, clock, n, gap_s)
    det, cal = detect_landing_for_throw(camera, reference, frames, calibration, target, object_radius,
                                        object_height=object_height, params=params)
    extra = 0
    while not det.found and det.reason and det.reason.startswith("object still moving") and extra < max_extra:
        clock.wait_until(clock.now() + gap_s)
        frames.append(camera.capture())
        extra += 1
        det, cal = detect_landing_for_throw(camera, reference, frames, cal, target, object_radius,
                                            object_height=object_height, params=params)
    return det, cal, frames
