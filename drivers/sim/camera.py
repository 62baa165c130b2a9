"""`kinect.sim`: the cell's landing camera rendered offscreen by MuJoCo, one frame per `capture()`.

Nothing renders unless asked: a 1280×720 frame costs ~60–110 ms on these machines (software EGL), so the
session captures one reference frame before release and a few after landing, not a stream. One render pass
gives both colour and depth (depth read from the same depth buffer, converted to metric z along the optical
axis, then to uint16 mm). The frame is stamped with the simulation time and carries the camera pose.

Headless GL: MuJoCo picks its GL backend when `mujoco` is first imported, from MUJOCO_GL. When MUJOCO_GL is
not set this module sets it to "egl" (for anything imported later) and opens an EGL context itself, so the
camera renders headless whatever imported mujoco first. An explicit MUJOCO_GL (osmesa, glfw, egl) is obeyed.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass

_GL_FROM_ENV = bool(os.environ.get("MUJOCO_GL"))
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from drivers.base import BackendUnavailable, DeviceError  # noqa: E402
from drivers.base import Camera, CameraPose, Frame, Intrinsics  # noqa: E402

# MuJoCo camera axes (x right, y up, looking along -z) → OpenCV's (x right, y down, z forward)
MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def _gl_context_class():
    if _GL_FROM_ENV:
        from mujoco.rendering.classic import gl_context
        cls = getattr(gl_context, "GLContext", None)
    else:
        try:
            from mujoco.egl import GLContext as cls
        except Exception as e:  # ImportError, or a missing libEGL (OSError/AttributeError)
            raise BackendUnavailable(f"kinect.sim needs headless OpenGL (EGL): {e}. Install Mesa's libEGL, or set "
                                     f"MUJOCO_GL=osmesa after `apt-get install -y libosmesa6`") from e
    if cls is None:
        raise BackendUnavailable("kinect.sim: MuJoCo has no usable OpenGL backend (MUJOCO_GL="
                                 f"{os.environ.get('MUJOCO_GL')!r}); use MUJOCO_GL=egl or osmesa")
    return cls


@dataclass(frozen=True)
class OverlayBox:
    """A visual-only box drawn into the rendered scene, nowhere in the physics (e.g. a test covering markers)."""

    position: tuple[float, float, float]          # world, m
    half_size: tuple[float, float, float]
    rotation: tuple[float, ...] = (1, 0, 0, 0, 1, 0, 0, 0, 1)   # world ← box, row-major 3×3
    rgba: tuple[float, float, float, float] = (0.35, 0.3, 0.25, 1.0)


class OffscreenRenderer:
    """A fixed model camera rendered into MuJoCo's offscreen buffer: colour and depth from one pass."""

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise DeviceError(f"{width}×{height} is larger than the model's offscreen buffer "
                              f"({model.vis.global_.offwidth}×{model.vis.global_.offheight})")
        self.model, self.width, self.height = model, width, height
        self._gl = _gl_context_class()(width, height)
        self._gl.make_current()
        self.scene = mujoco.MjvScene(model, maxgeom=2000)
        self._option = mujoco.MjvOption()
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        self._mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = camera_id
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)

    def render(self, data: mujoco.MjData, depth: bool, overlays=()) -> tuple[np.ndarray, np.ndarray | None]:
        """(BGR uint8 image, z depth in metres or None), top row first."""
        if self._mjr is None:
            raise DeviceError("render after close")
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)
        for box in overlays:
            if self.scene.ngeom >= self.scene.maxgeom:
                break
            g = self.scene.geoms[self.scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX.value, np.asarray(box.half_size, float),
                                np.asarray(box.position, float), np.asarray(box.rotation, float),
                                np.asarray(box.rgba, np.float32))
            self.scene.ngeom += 1
        mujoco.mjr_render(self._rect, self.scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb, self._depth if depth else None, self._rect, self._mjr)
        bgr = cv2.flip(cv2.cvtColor(self._rgb, cv2.COLOR_RGB2BGR), 0)     # GL rows are bottom-up
        if not depth:
            return bgr, None
        return bgr, self._metric_depth(cv2.flip(self._depth, 0))

    def _metric_depth(self, buf: np.ndarray) -> np.ndarray:
        """Reverse-Z depth buffer (1 at the near plane, 0 at the far plane) → z along the optical axis, m."""
        extent = self.model.stat.extent
        near = float(np.float32(self.model.vis.map.znear * extent))
        far = float(np.float32(self.model.vis.map.zfar * extent))
        c = -(far + near) / (far - near)
        d = -(2.0 * far * near) / (far - near)
        c, d = -0.5 * c - 0.5, -0.5 * d
        z = d / (buf.astype(np.float64) + c)
        z[buf <= 0.0] = np.inf                                # nothing drawn: the far plane
        return z

    def close(self) -> None:
        if self._mjr is not None:
            try:
                self._gl.make_current()
                self._mjr.free()
            finally:
                self._mjr = None
                self._gl.free()


def mujoco_camera_pose(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int) -> CameraPose:
    """World ← camera in OpenCV axes from the model camera's frame (call after kinematics)."""
    r = data.cam_xmat[camera_id].reshape(3, 3) @ MJ_TO_CV
    return CameraPose(rotation=r.copy(), translation=data.cam_xpos[camera_id].copy())


class SimCamera(Camera):
    """The `landing_cam` of the simulated cell (or any fixed model camera), as a `Camera`."""

    name = "kinect.sim"

    def __init__(self, world, camera: str = "landing_cam", width: int = 1280, height: int = 720,
                 depth: bool = True):
        self.world = world
        m = world.model
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA.value, camera)
        if cid < 0:
            raise DeviceError(f"kinect.sim: the cell has no camera {camera!r}")
        self.camera_name, self.camera_id = camera, cid
        self.has_depth = bool(depth)
        self.intrinsics = Intrinsics.from_fov(width, height, float(m.cam_fovy[cid]))
        self.overlays: list[OverlayBox] = []   # visual-only boxes added to every render (tests)
        self._renderer: OffscreenRenderer | None = None
        self._count = 0
        self.render_s: list[float] = []        # wall time of each render, for the benchmark
        self.capture_s: list[float] = []       # … and of each whole capture (kinematics, render, depth to mm)

    def connect(self) -> None:
        if self._renderer is None:
            self._renderer = OffscreenRenderer(self.world.model, self.camera_id, self.intrinsics.width,
                                               self.intrinsics.height)

    def disconnect(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _kinematics(self) -> None:
        # After mj_step the positions MuJoCo keeps (xpos, cam_xpos) are those of the state before the step:
        # bring them to the current qpos so the image, the pose and the stamp describe the same instant.
        m, d = self.world.model, self.world.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def pose(self) -> CameraPose:
        self._kinematics()
        return mujoco_camera_pose(self.world.model, self.world.data, self.camera_id)

    def capture(self) -> Frame:
        start = time.perf_counter()
        self.connect()
        self._kinematics()
        d = self.world.data
        t0 = time.perf_counter()
        bgr, z = self._renderer.render(d, self.has_depth, self.overlays)
        self.render_s.append(time.perf_counter() - t0)
        depth = None
        if z is not None:
            mm = np.rint(z * 1000.0)
            mm[~np.isfinite(mm) | (mm > 65535)] = 0
            depth = mm.astype(np.uint16)
        self._count += 1
        frame = Frame(t=float(d.time), color=bgr, depth=depth, index=self._count,
                      pose=mujoco_camera_pose(self.world.model, d, self.camera_id),
                      meta={"source": "sim", "camera": self.camera_name})
        self.capture_s.append(time.perf_counter() - start)
        return frame

    def __enter__(self) -> "SimCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()


def open_camera(config, context) -> SimCamera:
    """Registry factory for `kinect.sim` (drivers.camera.config.CameraConfig; shares the rig's one SimWorld)."""
    from drivers.sim.factories import world_of
    return SimCamera(world_of(context), width=config.width, height=config.height, depth=config.depth)
