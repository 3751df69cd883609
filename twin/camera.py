"""The virtual wrist camera: fast offscreen renders and the pinhole model that matches them.

Rendering runs on Mesa's llvmpipe through EGL; shadows and multisampling are off, which makes
a VGA frame about ten times cheaper on llvmpipe and changes nothing the
networks need.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from .choices import Preset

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
            raise ValueError(
                f"{width}x{height} exceeds the offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self.model = model
        self.camera_id = model.camera(camera).id
        self.intrinsics = intrinsics(model, self.camera_id, width, height)
        self._renderer = mujoco.Renderer(model, height=height, width=width)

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
        """Free the GL context."""
        self._renderer.close()

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
