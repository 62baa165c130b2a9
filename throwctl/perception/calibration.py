"""Camera ↔ target calibration from the ArUco markers on the target (pure: an image in, a dataclass out).

`calibrate(frame, intrinsics, layout)` finds the layout's markers (`cv2.aruco.ArucoDetector`, sub-pixel corners),
fits the homography image → target plane (`cv2.findHomography` on the undistorted corners) and the camera pose
relative to the target (`cv2.solvePnP`, IPPE for planar points, then Levenberg–Marquardt refinement), and
reports the reprojection error. The homography maps image points onto the target plane; the pose gives the
camera centre in the target frame, which corrects a landing point for the object's height above the plane.

Frames: target frame as in `drivers.camera.markers` (z = the plane normal, towards the camera); camera frame
OpenCV's (x right, y down, z forward). `rvec, tvec`: p_camera = R(rvec) @ p_target + tvec.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from drivers.base import CameraPose, Frame, Intrinsics
from drivers.camera.markers import DEFAULT_LAYOUT, MarkerLayout, aruco_dictionary

MIN_MARKERS = 3            # fewer markers than this and the calibration refuses (say which ids it saw)
MAX_REPROJECTION_PX = 2.0  # markers that disagree by more than this are not trusted


class CalibrationError(RuntimeError):
    """The markers could not be used (covered, out of view, inconsistent); the message says which ids were seen."""

    def __init__(self, message: str, seen_ids=(), expected_ids=()):
        super().__init__(message)
        self.seen_ids = tuple(seen_ids)
        self.expected_ids = tuple(expected_ids)


@lru_cache(maxsize=8)
def _detector(dictionary: str):
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    return cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)


def detect_markers(image: np.ndarray, layout: MarkerLayout = DEFAULT_LAYOUT) -> tuple[dict[int, np.ndarray], list[int]]:
    """({layout id: (4, 2) corner pixels, ArUco order}, [ids seen that are not in the layout])."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = _detector(layout.dictionary).detectMarkers(gray)
    found: dict[int, np.ndarray] = {}
    foreign: list[int] = []
    if ids is None:
        return found, foreign
    known = set(layout.ids)
    for c, i in zip(corners, ids.ravel().tolist()):
        if i in known and i not in found:
            found[i] = c.reshape(4, 2).astype(np.float64)
        elif i not in known:
            foreign.append(i)
    return found, foreign


@dataclass(frozen=True)
class CameraCalibration:
    intrinsics: Intrinsics
    layout: MarkerLayout
    ids: tuple[int, ...]                 # markers used
    image_to_plane: np.ndarray           # 3×3: undistorted pixel (u, v, 1) → target plane (x, y, 1)
    rvec: np.ndarray                     # target → camera
    tvec: np.ndarray
    reprojection_rms_px: float           # PnP pose, all corners
    reprojection_max_px: float
    homography_rms_px: float             # the homography's own fit (plane → image), all corners
    t: float | None = None               # device time of the frame it came from
    camera_pose: CameraPose | None = None  # world ← camera at that frame, when the camera knew it
    corners_px: dict = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ geometry
    @property
    def rotation(self) -> np.ndarray:
        """camera ← target rotation."""
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def camera_centre(self) -> np.ndarray:
        """The camera centre in the target frame (z > 0: in front of the plane), m."""
        return -self.rotation.T @ self.tvec

    @property
    def plane_to_image(self) -> np.ndarray:
        return np.linalg.inv(self.image_to_plane)

    @property
    def world_from_target(self) -> np.ndarray | None:
        """4×4 world ← target from the camera's own pose and the marker pose (None without a camera pose)."""
        if self.camera_pose is None:
            return None
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.tvec
        return self.camera_pose.matrix @ m

    def undistort(self, pixels) -> np.ndarray:
        p = np.asarray(pixels, np.float64).reshape(-1, 1, 2)
        if not np.any(self.intrinsics.dist):
            return p.reshape(-1, 2)
        k = self.intrinsics.matrix
        return cv2.undistortPoints(p, k, self.intrinsics.dist, P=k).reshape(-1, 2)

    def pixel_to_plane(self, pixels, height: float = 0.0) -> np.ndarray:
        """Target-plane (x, y) of the point seen at `pixels` that lies `height` above the plane: the viewing ray
        meets the plane at the homography's point; the point at `height` on that ray is moved towards the camera
        centre by height / (camera height), then dropped onto the plane along the normal."""
        uv = self.undistort(pixels)
        h = np.c_[uv, np.ones(len(uv))] @ self.image_to_plane.T
        xy = h[:, :2] / h[:, 2:3]
        if height:
            c = self.camera_centre
            xy = xy + (c[:2] - xy) * (height / c[2])
        return xy

    def project(self, points_target) -> np.ndarray:
        """Pixels of target-frame points (through the PnP pose and the lens model)."""
        p = np.asarray(points_target, np.float64).reshape(-1, 3)
        uv, _ = cv2.projectPoints(p, self.rvec, self.tvec, self.intrinsics.matrix, self.intrinsics.dist)
        return uv.reshape(-1, 2)

    def plane_polygon_px(self, half_size: float) -> np.ndarray:
        """The square |x|, |y| ≤ half_size of the target plane in (distorted) pixels."""
        s = half_size
        return self.project([[s, s, 0], [-s, s, 0], [-s, -s, 0], [s, -s, 0]])

    # ------------------------------------------------------------------ records
    def to_dict(self) -> dict:
        d = {
            "intrinsics": self.intrinsics.to_dict(), "layout": self.layout.to_dict(), "ids": list(self.ids),
            "image_to_plane": self.image_to_plane.tolist(), "rvec": self.rvec.ravel().tolist(),
            "tvec": self.tvec.ravel().tolist(), "camera_centre_target_m": self.camera_centre.tolist(),
            "reprojection_rms_px": self.reprojection_rms_px, "reprojection_max_px": self.reprojection_max_px,
            "homography_rms_px": self.homography_rms_px, "t": self.t,
            "camera_pose_world": None if self.camera_pose is None else self.camera_pose.to_dict(),
        }
        wt = self.world_from_target
        d["target_origin_world_m"] = None if wt is None else wt[:3, 3].tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CameraCalibration":
        pose = d.get("camera_pose_world")
        return cls(intrinsics=Intrinsics.from_dict(d["intrinsics"]), layout=MarkerLayout.from_dict(d["layout"]),
                   ids=tuple(d["ids"]), image_to_plane=np.array(d["image_to_plane"], float),
                   rvec=np.array(d["rvec"], float), tvec=np.array(d["tvec"], float),
                   reprojection_rms_px=float(d["reprojection_rms_px"]),
                   reprojection_max_px=float(d["reprojection_max_px"]),
                   homography_rms_px=float(d["homography_rms_px"]), t=d.get("t"),
                   camera_pose=None if pose is None else CameraPose(np.array(pose["rotation"], float),
                                                                    np.array(pose["translation"], float)))


def calibrate(frame: Frame | np.ndarray, intrinsics: Intrinsics, layout: MarkerLayout = DEFAULT_LAYOUT, *,
              min_markers: int = MIN_MARKERS, max_reprojection_px: float = MAX_REPROJECTION_PX) -> CameraCalibration:
    """Calibrate the camera against the target's markers in one frame; `CalibrationError` says what went wrong."""
    image = frame.color if isinstance(frame, Frame) else frame
    h, w = image.shape[:2]
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise CalibrationError(f"frame is {w}×{h} but the intrinsics are for {intrinsics.width}×{intrinsics.height}")
    found, foreign = detect_markers(image, layout)
    expected = layout.ids
    seen = sorted(found)
    need = min(min_markers, len(expected))
    if len(found) < need:
        missing = [i for i in expected if i not in found]
        extra = f"; other ids in view: {sorted(foreign)}" if foreign else ""
        raise CalibrationError(
            f"camera calibration needs at least {need} of the target's markers ({layout.dictionary} ids "
            f"{list(expected)}) but sees {len(found)}: ids seen {seen}, missing {missing}{extra}. Are they "
            f"covered, out of the camera's view, or too small/blurred? Uncover the target or re-aim the camera.",
            seen_ids=seen, expected_ids=expected)
    obj = np.concatenate([layout.corners(i) for i in seen])
    img = np.concatenate([found[i] for i in seen])
    k, dist = intrinsics.matrix, intrinsics.dist
    und = img if not np.any(dist) else cv2.undistortPoints(img.reshape(-1, 1, 2), k, dist, P=k).reshape(-1, 2)
    plane_to_image, _ = cv2.findHomography(obj[:, :2], und, 0)
    if plane_to_image is None:
        raise CalibrationError(f"markers {seen} found but no homography fits them", seen, expected)
    proj = np.c_[obj[:, :2], np.ones(len(obj))] @ plane_to_image.T
    h_err = np.linalg.norm(proj[:, :2] / proj[:, 2:3] - und, axis=1)
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError(f"markers {seen} found but solvePnP failed", seen, expected)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec)
    uv, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    err = np.linalg.norm(uv.reshape(-1, 2) - img, axis=1)
    rms, worst = float(np.sqrt(np.mean(err ** 2))), float(err.max())
    if rms > max_reprojection_px:
        raise CalibrationError(
            f"markers {seen} found but they do not fit one plane seen by these intrinsics: reprojection RMS "
            f"{rms:.2f} px > {max_reprojection_px} px (wrong intrinsics or layout, or a bent/mis-printed board)",
            seen, expected)
    cal = CameraCalibration(
        intrinsics=intrinsics, layout=layout, ids=tuple(seen), image_to_plane=np.linalg.inv(plane_to_image),
        rvec=rvec.ravel(), tvec=tvec.ravel(), reprojection_rms_px=rms, reprojection_max_px=worst,
        homography_rms_px=float(np.sqrt(np.mean(h_err ** 2))),
        t=frame.t if isinstance(frame, Frame) else None,
        camera_pose=frame.pose if isinstance(frame, Frame) else None,
        corners_px={i: found[i].tolist() for i in seen})
    if cal.camera_centre[2] <= 0:
        raise CalibrationError(f"markers {seen} seen from behind the target plane (mirrored print?)", seen, expected)
    return cal
