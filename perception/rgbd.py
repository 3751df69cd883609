"""RGBD scene folders (DESIGN.md §3): loading and validation.

A folder holds ``color.png`` (8-bit RGB), ``depth.png`` (16-bit, 0 = no reading) and
``camera.json``; a sequence holds ``color_000.png``, ``depth_000.png``, ... beside one
``camera.json``. Every problem is one line naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image, UnidentifiedImageError
from pydantic import Field, ValidationError

from .errors import PerceptionError
from .scene import CameraInfo


class FrameError(PerceptionError):
    """An RGBD folder or one of its files is missing or unusable."""


class CameraJson(CameraInfo):
    """``camera.json``: the camera of scene.json plus the depth image's units."""

    depth_scale: float = Field(gt=0, description="depth units per metre (1000: millimetres)")


class RGBDFrame(NamedTuple):
    """One colour + depth frame with its camera."""

    color: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 [m], NaN where there is no reading
    camera: CameraJson
    source: Path  # the colour file

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the camera matrix's usual name
        """3x3 camera matrix."""
        c = self.camera
        return np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1.0]])


def _read_png(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FrameError(f"{path}: missing")
    try:
        with Image.open(path) as img:
            img.load()
            return np.asarray(img)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as err:
        raise FrameError(f"{path}: not a readable PNG ({err})") from None


def _camera(folder: Path) -> CameraJson:
    path = folder / "camera.json"
    if not path.is_file():
        raise FrameError(f"{path}: missing")
    try:
        return CameraJson.model_validate(json.loads(path.read_text()))
    except json.JSONDecodeError as err:
        raise FrameError(f"{path}: not valid JSON: {err.msg} at line {err.lineno}") from None
    except ValidationError as err:
        e = err.errors()[0]
        loc = ".".join(str(p) for p in e["loc"])
        raise FrameError(f"{path}: {loc}: {e['msg']}") from None


def _frame(color_path: Path, depth_path: Path, cam: CameraJson) -> RGBDFrame:
    color = _read_png(color_path)
    if color.ndim == 3 and color.shape[2] == 4:
        color = color[..., :3]
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise FrameError(f"{color_path}: expected 8-bit RGB, got {color.dtype} {color.shape}")
    raw = _read_png(depth_path)
    if raw.ndim != 2 or raw.dtype not in (np.uint16, np.int32, np.uint8):
        raise FrameError(
            f"{depth_path}: expected a 16-bit single-channel PNG, got {raw.dtype} {raw.shape}"
        )
    if raw.shape != color.shape[:2]:
        raise FrameError(
            f"{depth_path}: {raw.shape[1]}x{raw.shape[0]} but {color_path.name} is "
            f"{color.shape[1]}x{color.shape[0]}"
        )
    if (cam.width, cam.height) != (color.shape[1], color.shape[0]):
        raise FrameError(
            f"{color_path.parent / 'camera.json'}: intrinsics are for "
            f"{cam.width}x{cam.height} but the images are "
            f"{color.shape[1]}x{color.shape[0]}"
        )
    if not (0 <= cam.cx < cam.width and 0 <= cam.cy < cam.height):
        raise FrameError(
            f"{color_path.parent / 'camera.json'}: principal point ({cam.cx}, "
            f"{cam.cy}) lies outside the {cam.width}x{cam.height} image"
        )
    depth = raw.astype(np.float32) / cam.depth_scale
    depth[raw == 0] = np.nan
    if not np.isfinite(depth).any():
        raise FrameError(f"{depth_path}: no valid depth (all zero)")
    return RGBDFrame(color, depth, cam, color_path)


def load_folder(folder: Path) -> list[RGBDFrame]:
    """All frames of a scene folder, in order (one for a single frame).

    Raises:
        FrameError: the folder, a file or a value is unusable; the message names the file.
    """
    if not folder.is_dir():
        raise FrameError(f"{folder}: not a folder")
    cam = _camera(folder)
    if (folder / "color.png").exists() or (folder / "depth.png").exists():
        return [_frame(folder / "color.png", folder / "depth.png", cam)]
    colors = sorted(folder.glob("color_[0-9][0-9][0-9].png"))
    if not colors:
        raise FrameError(f"{folder}: no color.png (or color_000.png, ...)")
    return [_frame(c, c.with_name(c.name.replace("color_", "depth_")), cam) for c in colors]


def is_scene_folder(folder: Path) -> bool:
    """Whether ``folder`` looks like one scene (it has a camera.json)."""
    return (folder / "camera.json").is_file()
