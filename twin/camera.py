"""The virtual wrist camera: fast offscreen renders and the pinhole model that matches them.

Rendering runs on Mesa's llvmpipe through EGL; shadows and multisampling are off, which makes
a VGA frame about ten times cheaper on llvmpipe and changes nothing the
networks need. Every renderer of a thread draws in one GL context: on llvmpipe a fresh
context's first render costs over ten times a later one's in the same context, and a data set,
an evaluation or a capture makes one renderer per scene.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import mujoco
import numpy as np

from .choices import Preset
from .errors import OptionError

#: MuJoCo cameras look along -z with y up; OpenCV's look along +z with y down.
MJ_TO_CV = np.diag([1.0, -1.0, -1.0])

#: Image sizes (width, height) of the named presets.
PRESETS: dict[str, tuple[int, int]] = {Preset.cpu: (128, 96), Preset.paper: (640, 480)}


class Intrinsics(NamedTuple):
    """Pinhole intrinsics in pixels, OpenCV convention (pixel centres at integers)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


def intrinsics(model: mujoco.MjModel, camera_id: int, width: int, height: int) -> Intrinsics:
    """Intrinsics of a MuJoCo camera rendered at ``width`` x ``height``.

    MuJoCo's fovy is vertical and pixels are square, so fx = fy = (H/2)/tan(fovy/2); the
    principal point is the image centre in pixel-centre coordinates, (W-1)/2 and (H-1)/2.
    """
    f = (height / 2) / np.tan(np.radians(model.cam_fovy[camera_id]) / 2)
    return Intrinsics(width, height, float(f), float(f), (width - 1) / 2, (height - 1) / 2)


def project(points_world: np.ndarray, world_T_cam: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Pixel coordinates (u right, v down) of world points seen by a MuJoCo-convention camera.

    Args:
        points_world: (N, 3) points [m].
        world_T_cam: 4x4 camera pose, MuJoCo convention.
        k: intrinsics.

    Returns:
        (N, 3): u [px], v [px] and the depth along the optical axis [m].
    """
    p = np.atleast_2d(points_world) - world_T_cam[:3, 3]
    cv = p @ world_T_cam[:3, :3] @ MJ_TO_CV  # rows: (R^T p) then flip y and z
    z = cv[:, 2]
    return np.stack([k.fx * cv[:, 0] / z + k.cx, k.fy * cv[:, 1] / z + k.cy, z], axis=1)


_THREAD = threading.local()


def _thread_context() -> mujoco.GLContext:
    """This thread's GL context, made on first use and kept for the process's life.

    Per thread because a context is current in one thread at a time.
    """
    if getattr(_THREAD, "gl", None) is None:
        _THREAD.gl = mujoco.GLContext(1, 1)  # draws into MuJoCo's offscreen buffer, any size
    return _THREAD.gl


class SharedRenderer(mujoco.Renderer):
    """``mujoco.Renderer`` on the thread's GL context, its scene sized to the model.

    Sets what ``Renderer.__init__`` sets (mujoco is pinned; tests/test_camera.py holds its
    images to a plain ``mujoco.Renderer``'s), but takes the shared context instead of creating
    one, and allocates room for the model's geoms, not 10,000 (which costs each renderer time).
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int) -> None:
        self._gl_context, self._mjr_context = None, None  # close() is safe if this raises
        self._width, self._height, self._model = width, height, model
        self._scene = mujoco.MjvScene(model=model, maxgeom=max(500, 4 * model.ngeom))
        self._scene_option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._depth_rendering = self._segmentation_rendering = False
        context = _thread_context()
        context.make_current()
        self._mjr_context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        self._gl_context = context
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def render(self, *, out: np.ndarray | None = None) -> np.ndarray:
        """Bind this renderer's offscreen buffer (the context's last renderer bound its own)."""
        if self._mjr_context is not None and self._gl_context is not None:
            self._gl_context.make_current()
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        return super().render(out=out)

    def close(self) -> None:
        """Free this renderer's MuJoCo render context; the thread's GL context stays."""
        if self._mjr_context is not None and self._gl_context is not None:
            with self._gl_context.as_current():
                self._mjr_context.free()
        self._mjr_context = self._gl_context = None


class CameraRenderer:
    """Colour and depth images from one camera of a compiled model.

    Create a new renderer after recompiling a model: an old one silently misses new geoms.

    Args:
        model: the compiled twin.
        camera: camera name.
        width: image width [px].
        height: image height [px].
    """

    def __init__(self, model: mujoco.MjModel, camera: str, width: int, height: int) -> None:
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise OptionError(
                f"{width}x{height} exceeds the offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.model = model
        self.camera_id = model.camera(camera).id
        self.intrinsics = intrinsics(model, self.camera_id, width, height)
        self._renderer = SharedRenderer(model, height=height, width=width)

    def _update(self, data: mujoco.MjData) -> None:
        self._renderer.update_scene(data, camera=self.camera_id)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def rgb(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W, 3) uint8 colour image, top row first."""
        self._update(data)
        return self._renderer.render()

    def depth(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W) float32 depth along the optical axis [m]; the far plane where nothing is."""
        self._renderer.enable_depth_rendering()
        try:
            self._update(data)
            return self._renderer.render()
        finally:
            self._renderer.disable_depth_rendering()

    def close(self) -> None:
        """Free the render context (the thread's GL context is kept for the next renderer)."""
        self._renderer.close()

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
