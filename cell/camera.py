"""The cell's RGB-D camera: a D400-class sensor at the world's fixed pose, in the cell's own world.

Depth as an active stereo camera reports it: the error grows with the square of the range,
sigma = z^2 s / (f B) (subpixel s = 0.08 px, baseline B = 50 mm, f the focal length in pixels),
quantised to 1 mm; no reading where the depth jumps (the far side of an edge, where the left
imager or the emitter is shadowed) and a share of flying pixels between the two sides of an
edge. Colour with an exposure gain, a white balance and sensor noise. The frame is written as a
scene folder (``color.png``, ``depth.png``, ``camera.json``) the way a recording of a camera on
another host arrives; its pose is not in ``camera.json`` unless asked for.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np
from PIL import Image

from perception.files import staged_folder, write_json

from .world import CAMERA, Cell, WorldSpec, build

FOVY = 42.5  # [deg]: a D435's colour imager at 640x480


class Noise(NamedTuple):
    """The sensor's imperfections."""

    subpixel: float = 0.08  # [px]
    baseline: float = 0.05  # [m]
    quantum: float = 0.001  # [m]
    edge_jump: float = 0.02  # a jump this deep between neighbours is an edge [m]
    flying: float = 0.3  # share of edge pixels that report a depth between the two sides
    exposure: tuple[float, float] = (0.85, 1.15)  # gain drawn per frame
    white_balance: float = 0.05  # per-channel gain spread
    colour_noise: float = 3.0  # [of 255]


def look_at(position, target) -> np.ndarray:
    """4x4 pose in MuJoCo camera axes (looks along -z, up +y) at ``position``, on ``target``."""
    p, t = np.asarray(position, float), np.asarray(target, float)
    back = (p - t) / np.linalg.norm(p - t)
    right = np.cross((0.0, 0.0, 1.0), back)
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, np.cross(back, right), back])
    T[:3, 3] = p
    return T


def placed(world: WorldSpec) -> np.ndarray:
    """The world's camera pose (MuJoCo axes) in WAIST, from its placement."""
    return look_at(world.camera.position, world.camera.look_at)


def opencv(pose: np.ndarray) -> np.ndarray:
    """A camera pose in OpenCV axes (as camera.json and a calibration hold it)."""
    out = pose.copy()
    out[:3, 1:3] *= -1  # MuJoCo's camera looks along -z with +y up; OpenCV's along +z, +y down
    return out


def focal(height: int, fovy: float = FOVY) -> float:
    """The focal length [px] of an image ``height`` pixels high."""
    return (height / 2) / math.tan(math.radians(fovy) / 2)


class View:
    """The cell's world as its RGB-D camera sees it: a model with the camera, and a renderer.

    Built once per camera; :meth:`render` then sets the world's state and renders.

    Args:
        world: the cell's world.
        pose: the camera's 4x4 pose (MuJoCo axes) in WAIST.
        width, height: the image [px].
    """

    def __init__(self, world: WorldSpec, pose: np.ndarray, width: int, height: int) -> None:
        self.model, _ = build(world, camera=(pose, FOVY, width, height))
        self.data = mujoco.MjData(self.model)
        self.width, self.height = width, height
        self._renderer = mujoco.Renderer(self.model, height, width)

    def render(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colour and true planar depth [m] of the world at joint positions ``qpos``."""
        self.data.qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)
        r = self._renderer
        r.disable_depth_rendering()
        r.update_scene(self.data, camera=CAMERA)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=CAMERA)
        return rgb, r.render().copy()

    def close(self) -> None:
        """Free the renderer's GL context."""
        self._renderer.close()


def camera_json(width: int, height: int) -> dict:
    """The intrinsics and depth scale of an image of the cell's camera (no distortion)."""
    f = focal(height)
    return {
        "width": width, "height": height, "fx": f, "fy": f,
        "cx": (width - 1) / 2, "cy": (height - 1) / 2, "depth_scale": 1000.0,
    }  # fmt: skip


def sensor_depth(depth: np.ndarray, f: float, rng: np.random.Generator, n: Noise) -> np.ndarray:
    """True planar depth [m] as the sensor reports it: uint16 millimetres, 0 = no reading.

    In float32 throughout: a 1280x720 frame then takes a few tens of milliseconds.
    """
    z = depth.astype(np.float32)
    sigma = z * z * np.float32(n.subpixel / (f * n.baseline))
    noisy = z + rng.standard_normal(z.shape, dtype=np.float32) * sigma
    jump = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        for shift in (1, -1):
            jump |= z - np.roll(z, shift, axis=axis) > n.edge_jump  # the far side of an edge
    edge = np.flatnonzero(jump)
    fly = edge[rng.random(edge.size) < n.flying]
    near = np.minimum(z, np.minimum(np.roll(z, 1, axis=1), np.roll(z, -1, axis=1))).ravel()[fly]
    flat = noisy.ravel()
    flat[fly] = near + rng.random(fly.size, dtype=np.float32) * (z.ravel()[fly] - near)
    out = np.rint(noisy / np.float32(n.quantum)) * np.float32(n.quantum * 1000.0)
    hole = jump.copy()
    hole.ravel()[fly] = False
    out[hole | (z <= 0) | (z > 6.0)] = 0
    return np.clip(out, 0, 65535).astype(np.uint16)


def sensor_colour(rgb: np.ndarray, rng: np.random.Generator, n: Noise) -> np.ndarray:
    """The rendered colour through an exposure, a white balance and sensor noise."""
    gain = rng.uniform(*n.exposure) * (1.0 + rng.uniform(-1, 1, 3) * n.white_balance)
    noise = rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(n.colour_noise)
    img = rgb.astype(np.float32) * gain.astype(np.float32) + noise
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def snapshot(
    cell: Cell,
    out: Path,
    width: int = 1280,
    height: int = 720,
    pose: np.ndarray | None = None,
    seed: int = 0,
    tell_pose: bool = False,
    noise: Noise | None = None,
) -> np.ndarray:
    """Write one frame of the cell's camera as a scene folder; returns the camera's true pose.

    ``camera.json`` holds the intrinsics and the depth scale, and the pose (OpenCV axes) only
    with ``tell_pose``: a stack that must calibrate is not told.
    """
    pose = placed(cell.spec) if pose is None else pose
    noise = noise or Noise()
    rng = np.random.default_rng(seed)
    view = View(cell.spec, pose, width, height)
    try:
        rgb, depth = view.render(cell.data.qpos)
    finally:
        view.close()
    camera = camera_json(width, height)
    seen = opencv(pose)
    if tell_pose:
        camera["T_world_camera"] = seen.tolist()
    with staged_folder(out, whole=True) as stage:
        Image.fromarray(sensor_colour(rgb, rng, noise)).save(stage / "color.png")
        Image.fromarray(sensor_depth(depth, camera["fx"], rng, noise)).save(stage / "depth.png")
        write_json(stage / "camera.json", camera)
    return seen
