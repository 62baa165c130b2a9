"""Where did the object land? Difference images against a reference frame, mapped onto the target plane.

Pure: images and a `CameraCalibration` in, a `LandingDetection` out (no device, no clock).

Per frame, inside the watched square of the target plane (the layout's `watch_half_size`), at 1/`scale` resolution
(1/3 by default; the centroid is refined at full resolution):

1. **Lighting-robust difference.** Per pixel and channel the log ratio  L_c = ln(cur_c + k) − ln(ref_c + k),
   minus the frame's global per-channel gain (the median of L_c over a sparse grid of the watched area), so a
   global lighting change (brighter, dimmer, a colour cast) cancels. A pixel is *changed* when its colour
   changed — the spread max_c L_c − min_c L_c exceeds `chroma_threshold` — or when its brightness changed
   beyond what a shadow or a lamp does (mean_c L_c above `brighter_threshold` or below `darker_threshold`).
   Shadows (a uniform dimming of every channel, spread ≈ 0) are therefore not objects; an object of the
   plate's own colour that is only moderately darker is not seen either (documented limit).
2. **Threshold → morphology** (open 3×3, close 3×3) → connected components (contours' areas and centroids).
3. **Candidates**: blobs whose area is within [`min_area_ratio`, `max_area_ratio`] × the area the object would
   have at that spot (`ObjectShape.projected_area` seen from the camera, × (f / distance)²: π r² for a ball; for
   a box lying flat its top face foreshortened plus its sides, averaged over its turn about the normal). Each
   candidate's centroid is refined at full resolution in a window round the blob (sub-pixel moments of the
   full-resolution mask), and it must be an object that *appeared*: it stands out from the ring of plate round
   it more in this frame than in the reference (a blob that stood out more in the reference is an object that
   has gone: not a landing).
4. **Landed** = a candidate present at the same place (within `stable_px` or `stable_fraction` of its radius)
   with a similar area in the last `min_stable_frames` frames. Anything else is "still moving" or "nothing".
5. **Mapping**: centroid → undistorted pixel → homography → target plane; then the height correction: the
   centroid is the image of the object's centre (the silhouette of a ball, or of a box — a centrally symmetric
   body — is centred on its centre's image, up to perspective), which is `height` above the plane (a ball's
   radius; half the thickness of a box lying flat on its largest face, as the cell's catching targets hold it:
   a box resting on a narrow face would be read `Δh · cot(view elevation)` off — documented limit), so the
   point on the viewing ray at that height is taken (camera centre from `solvePnP`) and dropped onto the plane
   along the normal. World point = target centre + plane axes · (x, y) (the cell's `quat_z_to` axes).

Confidence (0–1) is the product of a size score exp(−|ln(area / expected)|), a stillness score
1 − 0.5 · shift / tolerance, a contrast score min(1, mean chroma spread / (2 · threshold)), and 1 / (number of
landed candidates) — it flags odd shapes, jitter, faint blobs and ambiguity; it is not a probability.

DartBot's reward (see `dartbot_reward`) scores the landing the way that paper's landing camera did.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.base import Frame
from throwctl.perception.calibration import CalibrationError, CameraCalibration, calibrate


# --------------------------------------------------------------------------------------------- scoring
def dartbot_reward(distance_m: float | None, radius_m: float = 0.15, centre_reward: float = 150.0,
                   miss_penalty: float = -10.0) -> float:
    """DartBot's reward for a landing `distance_m` from the target centre on a board of `radius_m`.

    The paper (DartBot, §III "Rewards"): the target is a disc of radius 15 cm; the centre is worth 150; the
    reward is "computed based on the linear distance" from the centre, read off the Kinect's difference images;
    a landing outside the 15 cm circle (or nothing on the board) gets the penalty −10. The paper does not print
    the slope; we take the linear fall that reaches 0 at the rim: 150 · (1 − d / r), i.e. 10 points per cm on
    the 15 cm board (its early-stop rule "reward ≥ 135" is then "within 1.5 cm"). No landing seen → −10.
    """
    if distance_m is None or distance_m > radius_m:
        return float(miss_penalty)
    return float(centre_reward * (1.0 - distance_m / radius_m))


def plane_axes(normal) -> np.ndarray:
    """3×3 world ← target rotation: the shortest rotation turning +z onto `normal` (the cell's `quat_z_to`)."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    c = float(n[2])
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])          # half a turn about x
    w, x, y, z = 1.0 + c, -n[1], n[0], 0.0          # q = (1 + c, z × n), then normalised
    s = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / s, x / s, y / s, z / s
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class ObjectShape:
    """The thrown object as the detector needs it: how high its centre rests above the plane (the height
    correction) and how large it looks from the camera (the blob size limits)."""

    kind: str = "ball"                                  # "ball", or "box" lying flat on its largest face
    radius: float = 0.033                               # ball, m
    edges: tuple[float, float, float] = (0.07, 0.045, 0.012)   # box, m, longest first

    @classmethod
    def ball(cls, radius: float) -> "ObjectShape":
        return cls("ball", radius=float(radius))

    @classmethod
    def box(cls, edges) -> "ObjectShape":
        a, b, c = sorted((float(e) for e in edges), reverse=True)
        return cls("box", edges=(a, b, c))

    @classmethod
    def of(cls, obj) -> "ObjectShape":
        """A ball's radius (a number), an ObjectShape, or anything shaped like the rig's [projectile] section
        (`shape`, `radius_m`, `size_m`)."""
        if isinstance(obj, ObjectShape):
            return obj
        if isinstance(obj, (int, float, np.floating, np.integer)):
            return cls.ball(float(obj))
        kind = getattr(obj, "shape", None)
        if kind == "ball":
            return cls.ball(obj.radius_m)
        if kind == "box":
            return cls.box(obj.size_m)
        raise ValueError(f"unknown object {obj!r}: give a ball's radius, an ObjectShape or a [projectile] section")

    @property
    def height(self) -> float:
        """The centre's height above the plane at rest."""
        return self.radius if self.kind == "ball" else self.edges[2] / 2

    def projected_area(self, cos_view: float) -> float:
        """Area of the object's silhouette (m², orthographic) seen from `cos_view` = cos(angle between the view
        direction and the plane normal). A flat box: its top face × cos plus its sides × sin, a side of edge e
        and thickness t showing e·t·|sin · cos(yaw)|, whose mean over the yaw is 2/π."""
        if self.kind == "ball":
            return math.pi * self.radius ** 2
        a, b, c = self.edges
        cos_view = min(max(abs(cos_view), 0.0), 1.0)
        sin_view = math.sqrt(1.0 - cos_view * cos_view)
        return a * b * cos_view + (2.0 / math.pi) * sin_view * c * (a + b)


@dataclass(frozen=True)
class DetectorParams:
    scale: int = 3                      # work at 1/scale resolution for the whole watched area
    k: float = 8.0                      # offset in ln(x + k): keeps dark pixels' noise out of the ratios
    chroma_threshold: float = 0.35      # spread of the per-channel log ratios that means "the colour changed"
    brighter_threshold: float = 0.45    # mean log ratio above this: brighter than any lamp change (×1.57)
    darker_threshold: float = -1.0      # mean log ratio below this: darker than any shadow (×0.37)
    min_area_ratio: float = 0.2         # of the object's expected image area
    max_area_ratio: float = 4.0
    min_area_px: float = 12.0           # full-resolution pixels, whatever the expectation
    stable_px: float = 1.5              # a landed object moves less than this between frames (full-res px) …
    stable_fraction: float = 0.15       # … or this fraction of its image radius, whichever is larger
    min_stable_frames: int = 2
    refine_margin_px: int = 6           # full-resolution window round a blob for the centroid refinement


@dataclass(frozen=True)
class Blob:
    pixel: tuple[float, float]          # full-resolution centroid (u, v)
    area_px: float                      # full-resolution pixels
    expected_area_px: float
    contrast: float                     # mean chroma spread over the blob
    plane_xy: tuple[float, float]       # height-corrected target-plane point


@dataclass(frozen=True)
class LandingDetection:
    found: bool
    reason: str | None                                  # why nothing was found (None when found)
    point_plane: np.ndarray | None = None               # (x, y) in the target plane, m (height-corrected)
    point_world: np.ndarray | None = None               # (3,) m, on the target plane
    pixel: tuple[float, float] | None = None            # centroid in the last frame used, px
    distance_m: float | None = None                     # from the target centre, in the plane
    hit: bool = False                                   # within the target radius
    reward: float = -10.0                               # DartBot's reward
    confidence: float = 0.0
    t: float | None = None                              # device time of the last frame used
    area_px: float | None = None
    expected_area_px: float | None = None
    shift_px: float | None = None                       # centroid motion over the stable frames
    candidates: int = 0                                 # blobs in the last frame
    frames: int = 0                                     # after-frames examined
    uncorrected_plane: np.ndarray | None = None         # the homography's point, no height correction
    calibration_rms_px: float | None = None
    timing_ms: dict = field(default_factory=dict)
    method: str = "rest"                                # "rest": where it lies still; "impact": its touch-down
    impact: dict | None = None                          # the touch-down fit (perception.impact), or why none

    def to_dict(self) -> dict:
        def arr(a):
            return None if a is None else [float(x) for x in np.asarray(a).ravel()]
        return {"found": self.found, "reason": self.reason, "point_plane": arr(self.point_plane),
                "point_world": arr(self.point_world), "pixel": arr(self.pixel), "distance_m": self.distance_m,
                "hit": self.hit, "reward": self.reward, "confidence": self.confidence, "t": self.t,
                "area_px": self.area_px, "expected_area_px": self.expected_area_px, "shift_px": self.shift_px,
                "candidates": self.candidates, "frames": self.frames,
                "uncorrected_plane": arr(self.uncorrected_plane), "calibration_rms_px": self.calibration_rms_px,
                "timing_ms": self.timing_ms, "method": self.method, "impact": self.impact}


@dataclass(frozen=True)
class TargetPlane:
    """Where the target is in the world (the session's `Target` has the same attributes)."""

    position: np.ndarray
    normal: np.ndarray
    radius: float


# --------------------------------------------------------------------------------------------- detector
class LandingDetector:
    """Holds one reference frame's preprocessing; `observe(frame)` per after-frame; `decide()` at the end."""

    def __init__(self, reference: np.ndarray, calibration: CameraCalibration, *,
                 object_radius: "float | ObjectShape", object_height: float | None = None,
                 params: DetectorParams = DetectorParams(), watch_px: np.ndarray | None = None):
        """`object_radius`: a ball's radius, or the object's shape (`ObjectShape.of`); `object_height` overrides
        the shape's resting height; `watch_px`: the watched area as a convex polygon of pixels (default: the
        layout's watched square of the plane)."""
        if reference.ndim != 3 or reference.shape[2] != 3 or reference.dtype != np.uint8:
            raise ValueError("reference must be a BGR uint8 image (H, W, 3)")
        self.cal, self.p = calibration, params
        self.object = ObjectShape.of(object_radius)
        self.height = float(self.object.height if object_height is None else object_height)
        self.shape = reference.shape[:2]
        h, w = self.shape
        s = params.scale
        self._lut = np.log(np.arange(256, dtype=np.float32) + np.float32(params.k)).astype(np.float32)
        poly = (calibration.plane_polygon_px(calibration.layout.watch_half_size) if watch_px is None
                else np.asarray(watch_px, float).reshape(-1, 2))
        x0, y0 = np.floor(poly.min(axis=0)).astype(int)
        x1, y1 = np.ceil(poly.max(axis=0)).astype(int)
        x0, y0 = max(0, x0 - x0 % s), max(0, y0 - y0 % s)
        x1, y1 = min(w, x1 + (-x1) % s), min(h, y1 + (-y1) % s)
        if x1 - x0 < 4 * s or y1 - y0 < 4 * s:
            raise CalibrationError("the watched area of the target is not in the image")
        self.box = (x0, y0, x1, y1)                               # full-resolution crop, multiples of scale
        self._small = ((x1 - x0) // s, (y1 - y0) // s)
        mask = np.zeros((self._small[1], self._small[0]), np.uint8)
        cv2.fillConvexPoly(mask, np.round((poly - (x0, y0)) / s * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        self.mask = mask
        self._ref_full = reference
        self._ref_logs = self._logs(self._shrink(reference))
        ys, xs = np.nonzero(mask[::6, ::6])
        self._grid = (ys * 6, xs * 6)                              # sparse samples for the global gain
        self.history: list[tuple[float | None, list[Blob]]] = []
        self.removed: list[int] = []                               # per frame: blobs of objects that left
        self.timing_ms: list[float] = []

    # ------------------------------------------------------------------ pixels
    def _shrink(self, image: np.ndarray) -> np.ndarray:
        x0, y0, x1, y1 = self.box
        crop = image[y0:y1, x0:x1]
        if self.p.scale == 1:
            return crop
        return cv2.resize(crop, self._small, interpolation=cv2.INTER_AREA)

    def _logs(self, image: np.ndarray) -> list[np.ndarray]:
        """ln(channel + k) of each colour channel, float32 (a lookup table: no per-pixel log)."""
        return [cv2.LUT(c, self._lut) for c in cv2.split(image)]

    def _changed(self, cur: list[np.ndarray], ref: list[np.ndarray], gain=None):
        """(changed mask uint8 0/255, chroma spread, gain) for per-channel log images of the same window."""
        d = [cv2.subtract(c, r) for c, r in zip(cur, ref)]
        if gain is None:
            gy, gx = self._grid
            gain = [float(np.median(di[gy, gx])) if len(gy) else 0.0 for di in d]
        d = [cv2.subtract(di, g) for di, g in zip(d, gain)]
        hi = cv2.max(cv2.max(d[0], d[1]), d[2])
        lo = cv2.min(cv2.min(d[0], d[1]), d[2])
        spread = cv2.subtract(hi, lo)
        total = cv2.add(cv2.add(d[0], d[1]), d[2])               # 3 × the mean log ratio
        p = self.p
        changed = cv2.bitwise_or(cv2.compare(spread, p.chroma_threshold, cv2.CMP_GT),
                                 cv2.bitwise_or(cv2.compare(total, 3 * p.brighter_threshold, cv2.CMP_GT),
                                                cv2.compare(total, 3 * p.darker_threshold, cv2.CMP_LT)))
        return changed, spread, gain

    # ------------------------------------------------------------------ per frame
    def observe(self, frame: Frame | np.ndarray) -> list[Blob]:
        """Find the candidate objects in one after-frame (kept for `decide`)."""
        t0 = time.perf_counter()
        image = frame.color if isinstance(frame, Frame) else frame
        if image.shape[:2] != self.shape:
            raise ValueError(f"frame is {image.shape[1]}×{image.shape[0]}, reference {self.shape[1]}×{self.shape[0]}")
        changed, spread, gain = self._changed(self._logs(self._shrink(image)), self._ref_logs)
        changed = cv2.bitwise_and(changed, self.mask)
        blobs: list[Blob] = []
        removed = 0
        self.removed.append(0)
        if cv2.countNonZero(changed) == 0:
            self.history.append((frame.t if isinstance(frame, Frame) else None, blobs))
            self.timing_ms.append((time.perf_counter() - t0) * 1e3)
            return blobs
        kernel = np.ones((3, 3), np.uint8)
        changed = cv2.morphologyEx(changed, cv2.MORPH_OPEN, kernel)
        changed = cv2.morphologyEx(changed, cv2.MORPH_CLOSE, kernel)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(changed, connectivity=8)
        s = self.p.scale
        x0, y0 = self.box[:2]
        fx = self.cal.intrinsics.fx
        for i in range(1, n):
            area = stats[i, cv2.CC_STAT_AREA] * s * s
            if area < self.p.min_area_px:
                continue
            u = x0 + (cents[i, 0] + 0.5) * s - 0.5
            v = y0 + (cents[i, 1] + 0.5) * s - 0.5
            expected = self._expected_area(u, v, fx)
            if not (self.p.min_area_ratio * expected <= area <= self.p.max_area_ratio * expected):
                continue
            bx, by, bw, bh = stats[i, :4]
            refined = self._refine(image, bx, by, bw, bh, gain)
            if refined is None:
                continue
            (u, v), area, appeared = refined
            if not appeared:
                removed += 1
                continue
            contrast = float(spread[by:by + bh, bx:bx + bw][labels[by:by + bh, bx:bx + bw] == i].mean())
            xy = self.cal.pixel_to_plane([[u, v]], self.height)[0]
            blobs.append(Blob(pixel=(u, v), area_px=area, expected_area_px=expected, contrast=contrast,
                              plane_xy=(float(xy[0]), float(xy[1]))))
        self.removed[-1] = removed
        self.history.append((frame.t if isinstance(frame, Frame) else None, blobs))
        self.timing_ms.append((time.perf_counter() - t0) * 1e3)
        return blobs

    def _expected_area(self, u: float, v: float, fx: float) -> float:
        xy = self.cal.pixel_to_plane([[u, v]], self.height)[0]
        view = self.cal.camera_centre - np.array([xy[0], xy[1], self.height])
        dist = max(float(np.linalg.norm(view)), 1e-6)
        return self.object.projected_area(float(view[2]) / dist) * (fx / dist) ** 2

    def _refine(self, image, bx, by, bw, bh, gain):
        """Full-resolution (centroid, area, appeared) of the blob in its window, or None if it vanished.

        `appeared`: the blob stands out from the ring round it more in this frame than in the reference — a new
        object. The opposite is an object that was there before and has gone (picked up, rolled away), whose
        difference blob looks the same to the threshold."""
        s, m = self.p.scale, self.p.refine_margin_px
        x0, y0 = self.box[:2]
        h, w = self.shape
        u0, v0 = max(0, x0 + bx * s - m), max(0, y0 + by * s - m)
        u1, v1 = min(w, x0 + (bx + bw) * s + m), min(h, y0 + (by + bh) * s + m)
        cur, ref = image[v0:v1, u0:u1], self._ref_full[v0:v1, u0:u1]
        changed, _, _ = self._changed(self._logs(cur), self._logs(ref), gain)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(changed, connectivity=8)
        if n <= 1:
            return None
        i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        blob = (labels == i).astype(np.uint8)
        mom = cv2.moments(blob, binaryImage=True)
        if mom["m00"] <= 0:
            return None
        ring = cv2.subtract(cv2.dilate(blob, np.ones((7, 7), np.uint8)), blob)
        appeared = True
        if cv2.countNonZero(ring):
            def contrast(img):
                inside, around = np.array(cv2.mean(img, blob)[:3]), np.array(cv2.mean(img, ring)[:3])
                return np.linalg.norm(inside - around) / (np.linalg.norm(around) + 10.0)
            appeared = contrast(cur) >= contrast(ref)
        return (u0 + mom["m10"] / mom["m00"], v0 + mom["m01"] / mom["m00"]), float(mom["m00"]), appeared

    # ------------------------------------------------------------------ decision
    def decide(self, target: TargetPlane | None = None) -> LandingDetection:
        """The landed object from the frames observed so far."""
        p = self.p
        frames = len(self.history)
        timing = {"per_frame_ms": [round(t, 3) for t in self.timing_ms]}
        if frames < p.min_stable_frames:
            return LandingDetection(False, f"need {p.min_stable_frames} frames after landing, got {frames}",
                                    frames=frames, timing_ms=timing)
        recent = self.history[-p.min_stable_frames:]
        last_t, last = recent[-1]
        if not last:
            moving = any(b for _, b in self.history)
            if moving:
                reason = "an object was seen but is gone from the last frame (still moving, or left the target)"
            elif self.removed[-1]:
                reason = ("no new object on the target: an object that was in the reference frame has gone "
                          "(picked up or moved away), nothing new landed")
            else:
                reason = ("no new object on the target: nothing changed in the watched area between the "
                          "reference and the frames after landing")
            return LandingDetection(False, reason, frames=frames, candidates=0, timing_ms=timing)
        stable: list[tuple[Blob, float]] = []
        for b in last:
            r_px = math.sqrt(b.expected_area_px / math.pi)
            tol = max(p.stable_px, p.stable_fraction * r_px)
            shift, ok = 0.0, True
            for _, earlier in recent[:-1]:
                best = min(earlier, key=lambda e: math.dist(e.pixel, b.pixel), default=None)
                if best is None:
                    ok = False
                    break
                d = math.dist(best.pixel, b.pixel)
                if d > tol or not 0.6 <= best.area_px / b.area_px <= 1.67:
                    ok = False
                    break
                shift = max(shift, d)
            if ok:
                stable.append((b, shift / tol))
        if not stable:
            return LandingDetection(False, f"object still moving: {len(last)} candidate(s) in the last frame, none "
                                           f"at the same place in the {p.min_stable_frames} latest frames",
                                    frames=frames, candidates=len(last), t=last_t, timing_ms=timing)

        def size_score(b: Blob) -> float:
            return math.exp(-abs(math.log(b.area_px / b.expected_area_px)))

        best, rel_shift = max(stable, key=lambda bs: size_score(bs[0]))
        conf = (size_score(best) * (1.0 - 0.5 * min(rel_shift, 1.0))
                * min(1.0, best.contrast / (2.0 * p.chroma_threshold)) / len(stable))
        xy = np.array(best.plane_xy)
        world = dist = None
        hit = False
        reward = dartbot_reward(None)
        if target is not None:
            world = np.asarray(target.position, float) + plane_axes(target.normal)[:, :2] @ xy
            dist = float(np.linalg.norm(xy))
            hit = dist <= float(target.radius)
            reward = dartbot_reward(dist, float(target.radius))
        r_px = math.sqrt(best.expected_area_px / math.pi)
        tol = max(p.stable_px, p.stable_fraction * r_px)
        return LandingDetection(
            True, None, point_plane=xy, point_world=world, pixel=best.pixel, distance_m=dist, hit=hit,
            reward=reward, confidence=round(float(conf), 4), t=last_t, area_px=best.area_px,
            expected_area_px=best.expected_area_px, shift_px=rel_shift * tol, candidates=len(last), frames=frames,
            uncorrected_plane=self.cal.pixel_to_plane([best.pixel], 0.0)[0],
            calibration_rms_px=self.cal.reprojection_rms_px, timing_ms=timing)


def detect_landing(reference: Frame | np.ndarray, after: list, calibration: CameraCalibration, *,
                   object_radius: "float | ObjectShape", object_height: float | None = None,
                   target: TargetPlane | None = None,
                   params: DetectorParams = DetectorParams()) -> LandingDetection:
    """One reference frame (before release) and the frames after landing → the landing."""
    ref = reference.color if isinstance(reference, Frame) else reference
    det = LandingDetector(ref, calibration, object_radius=object_radius, object_height=object_height, params=params)
    for f in after:
        det.observe(f)
    return det.decide(target)


def detect_landing_for_throw(camera, reference_frame: Frame, after_frames: list[Frame],
                             calibration: CameraCalibration | None, target, object_radius: "float | ObjectShape", *,
                             object_height: float | None = None, layout=None,
                             params: DetectorParams = DetectorParams()) -> tuple[LandingDetection,
                                                                                 CameraCalibration | None]:
    """What `Session.throw` calls: calibrate on the reference frame when no calibration is given (the target may
    have moved since the last one), then detect. Never raises for a scene problem: a calibration failure is a
    not-found detection whose `reason` says which markers were seen. Returns (detection, calibration used)."""
    if calibration is None:
        from drivers.camera.markers import DEFAULT_LAYOUT
        try:
            calibration = calibrate(reference_frame, camera.intrinsics, layout or DEFAULT_LAYOUT)
        except CalibrationError as e:
            return LandingDetection(False, f"camera calibration failed: {e}"), None
    tp = TargetPlane(position=np.asarray(target.position, float), normal=np.asarray(target.normal, float),
                     radius=float(target.radius))
    try:
        det = detect_landing(reference_frame, after_frames, calibration, object_radius=object_radius,
                             object_height=object_height, target=tp, params=params)
    except CalibrationError as e:
        return LandingDetection(False, f"camera calibration unusable: {e}"), calibration
    return det, calibration
