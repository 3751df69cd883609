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

from .world import CAMERA, Cell, build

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


def focal(height: int, fovy: float = FOVY) -> float:
    """The focal length [px] of an image ``height`` pixels high."""
    return (height / 2) / math.tan(math.radians(fovy) / 2)


def render(cell: Cell, pose: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Colour and true planar depth [m] from a camera at ``pose`` (MuJoCo axes) in ``cell``.

    The cell's world is built again with the camera in it and set to the cell's state now.
    """
    model, _ = build(cell.spec, camera=(pose, FOVY, width, height))
    data = mujoco.MjData(model)
    data.qpos[:] = cell.data.qpos
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height, width) as r:
        r.update_scene(data, camera=CAMERA)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(data, camera=CAMERA)
        depth = r.render().copy()
    return rgb, depth


def sensor_depth(depth: np.ndarray, f: float, rng: np.random.Generator, n: Noise) -> np.ndarray:
    """True planar depth [m] as the sensor reports it: uint16 millimetres, 0 = no reading."""
    z = depth.astype(np.float64)
    noisy = z + rng.normal(0.0, 1.0, z.shape) * z * z * n.subpixel / (f * n.baseline)
    near = np.minimum(z, np.minimum(np.roll(z, 1, axis=1), np.roll(z, -1, axis=1)))
    jump = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        for shift in (1, -1):
            jump |= z - np.roll(z, shift, axis=axis) > n.edge_jump  # the far side of an edge
    fly = jump & (rng.random(z.shape) < n.flying)
    noisy[fly] = near[fly] + rng.random(int(fly.sum())) * (z[fly] - near[fly])
    out = np.round(noisy / n.quantum) * n.quantum * 1000.0
    out[(jump & ~fly) | (z <= 0) | (z > 6.0)] = 0
    return np.clip(out, 0, 65535).astype(np.uint16)


def sensor_colour(rgb: np.ndarray, rng: np.random.Generator, n: Noise) -> np.ndarray:
    """The rendered colour through an exposure, a white balance and sensor noise."""
    gain = rng.uniform(*n.exposure) * (1.0 + rng.uniform(-1, 1, 3) * n.white_balance)
    img = rgb.astype(float) * gain + rng.normal(0.0, n.colour_noise, rgb.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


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
    placed = cell.spec.camera
    pose = look_at(placed.position, placed.look_at) if pose is None else pose
    noise = noise or Noise()
    rng = np.random.default_rng(seed)
    rgb, depth = render(cell, pose, width, height)
    f = focal(height)
    camera = {
        "width": width, "height": height, "fx": f, "fy": f,
        "cx": (width - 1) / 2, "cy": (height - 1) / 2, "depth_scale": 1000.0,
    }  # fmt: skip
    opencv = pose.copy()
    opencv[:3, 1:3] *= -1  # MuJoCo's camera looks along -z with +y up; OpenCV's along +z, +y down
    if tell_pose:
        camera["T_world_camera"] = opencv.tolist()
    with staged_folder(out, whole=True) as stage:
        Image.fromarray(sensor_colour(rgb, rng, noise)).save(stage / "color.png")
        Image.fromarray(sensor_depth(depth, f, rng, noise)).save(stage / "depth.png")
        write_json(stage / "camera.json", camera)
    return opencv
