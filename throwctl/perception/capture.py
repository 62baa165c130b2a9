"""Frames for one throw: the few captures landing detection needs, timed on the device clock.

Perception says which frames and how far apart; the caller says how the time between them passes (the throw
executor holds the arm at rest through the control loop, recorded; `waiting_on(clock)` waits on a clock, which in
lock-step simulation advances the physics). Each simulated capture renders for ~0.1 s of wall time.

Two kinds: frames after the landing, where the object lies still (`observe_landing`: a target that holds what
lands on it), and a burst at the camera's rate round the predicted touch-down (`burst_times`, `capture_burst`:
on any target, for `perception.impact`, which finds where it touched before it bounced or rolled on).
"""
from __future__ import annotations

from typing import Callable

from drivers.base import Camera, Frame
from throwctl.perception.calibration import CameraCalibration
from throwctl.perception.landing import DetectorParams, LandingDetection, ObjectShape, detect_landing_for_throw

FRAMES_AFTER = 3           # after-landing frames (the detector needs the object still in the last two)
FRAME_GAP_S = 0.05         # between them, device time
MAX_EXTRA_FRAMES = 3       # more frames while the object is still moving


def observe_landing(camera: Camera, wait: Callable[[float], None], reference: Frame, target,
                    object_radius: float | ObjectShape, *, calibration: CameraCalibration | None = None,
                    n: int = FRAMES_AFTER, gap_s: float = FRAME_GAP_S, max_extra: int = MAX_EXTRA_FRAMES,
                    object_height: float | None = None, params: DetectorParams = DetectorParams()
                    ) -> tuple[LandingDetection, CameraCalibration | None, list[Frame]]:
    """Capture `n` frames `gap_s` apart, detect; while the object is still moving capture up to `max_extra` more
    (one at a time, `gap_s` apart) and detect again on all of them. Returns (detection, calibration used,
    frames captured). `wait(s)` lets s device seconds pass between captures: the caller's choice of how.

    `object_radius`: a ball's radius, or the object's shape (an `ObjectShape`, or the rig's [projectile] section:
    a box's resting height and image size come from its edges)."""
    shape = ObjectShape.of(object_radius)

    def detect(frames, cal):
        return detect_landing_for_throw(camera, reference, frames, cal, target, shape,
                                        object_height=object_height, params=params)

    frames = []
    for k in range(n):
        if k:
            wait(gap_s)
        frames.append(camera.capture())
    det, cal = detect(frames, calibration)
    extra = 0
    while not det.found and det.reason and det.reason.startswith("object still moving") and extra < max_extra:
        wait(gap_s)
        frames.append(camera.capture())
        extra += 1
        det, cal = detect(frames, cal)
    return det, cal, frames


def waiting_on(clock) -> Callable[[float], None]:
    """`wait` for observe_landing that lets time pass on `clock` (in lock-step simulation: steps the physics
    with the arm holding its last setpoint)."""
    return lambda s: clock.wait_until(clock.now() + s)


def burst_times(t_touch: float, n: int, fps: float) -> list[float]:
    """Device times of `n` frames at `fps`, centred on the predicted touch-down `t_touch`: as many coming down as
    moving on, so a prediction off by up to ~1.5 frame gaps still leaves two on each side."""
    gap = 1.0 / fps
    return [t_touch + (k - (n - 1) / 2) * gap for k in range(n)]


def capture_burst(camera: Camera, wait: Callable[[float], None], now: Callable[[], float],
                  times: list[float]) -> list[Frame]:
    """A frame at each of `times` (device clock, `now()`), `wait(s)` letting the time between pass; a time
    already past when its turn comes is skipped (the frames' own stamps are what the fit uses)."""
    frames = []
    for t in times:
        ahead = t - now()
        if ahead < 0:
            continue
        if ahead > 0:
            wait(ahead)
        frames.append(camera.capture())
    return frames
