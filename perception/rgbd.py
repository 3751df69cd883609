"""RGB-D frames and the scene folders they are stored in: loading and validation.

A frame is colour, depth in metres, the camera (intrinsics, distortion, the depth image's
units, optionally its pose in WAIST), where it came from and when. Every source (a folder, a
live RealSense, a recording: :mod:`perception.realsense`) makes frames through
:func:`validate_frame`, so the checks are the same whichever way a frame arrives.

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
from .scene import CameraInfo, format_error


class FrameError(PerceptionError):
    """An RGBD folder or one of its files is missing or unusable."""


class CameraJson(CameraInfo):
    """``camera.json``: the camera of scene.json plus the depth image's units."""

    depth_scale: float = Field(gt=0, description="depth units per metre (1000: millimetres)")
    distortion: list[float] | None = Field(
        default=None,
        min_length=4,
        max_length=14,
        description="OpenCV distortion coefficients k1 k2 p1 p2 [k3 ...] (None: none)",
    )


class RGBDFrame(NamedTuple):
    """One colour + depth frame with its camera."""

    color: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 [m], NaN where there is no reading
    camera: CameraJson
    source: str  # the colour file, or the recording or camera and the frame's index
    timestamp: float = 0.0  # [s], the sensor's clock (0: unknown)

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
        raise FrameError(format_error(str(path), err)) from None


def validate_frame(
    color: np.ndarray,
    raw_depth: np.ndarray,
    cam: CameraJson,
    origin: str,
    timestamp: float = 0.0,
    depth_name: str | None = None,
    camera_name: str | None = None,
) -> RGBDFrame:
    """A checked frame from 8-bit RGB and 16-bit depth in ``cam.depth_scale`` units (0: none).

    Args:
        color: (H, W, 3) uint8.
        raw_depth: (H, W) uint16 (or int32) depth units.
        cam: the camera, ``depth_scale`` in units per metre.
        origin: the frame's name in messages (a colour file, ``recording.db3#3``).
        timestamp: [s].
        depth_name: what to call the depth image in messages (default ``origin: depth``).
        camera_name: what to call the intrinsics in messages (default ``origin: camera``).

    Raises:
        FrameError: wrong types or sizes, intrinsics that do not fit, no valid depth.
    """
    depth_at = depth_name or f"{origin}: depth"
    camera_at = camera_name or f"{origin}: camera"
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise FrameError(f"{origin}: expected 8-bit RGB, got {color.dtype} {color.shape}")
    if raw_depth.ndim != 2 or raw_depth.dtype not in (np.uint16, np.int32):
        raise FrameError(
            f"{depth_at}: expected 16-bit single-channel depth, got {raw_depth.dtype} "
            f"{raw_depth.shape}"
        )
    if raw_depth.shape != color.shape[:2]:
        raise FrameError(
            f"{depth_at}: {raw_depth.shape[1]}x{raw_depth.shape[0]} but "
            f"{Path(origin).name} is {color.shape[1]}x{color.shape[0]}"
        )
    if (cam.width, cam.height) != (color.shape[1], color.shape[0]):
        raise FrameError(
            f"{camera_at}: intrinsics are for {cam.width}x{cam.height} but the images are "
            f"{color.shape[1]}x{color.shape[0]}"
        )
    depth = raw_depth.astype(np.float32) / cam.depth_scale
    depth[raw_depth <= 0] = np.nan
    if not np.isfinite(depth).any():
        raise FrameError(f"{depth_at}: no valid depth (all zero)")
    return RGBDFrame(color, depth, cam, origin, timestamp)


def _frame(color_path: Path, depth_path: Path, cam: CameraJson) -> RGBDFrame:
    color = _read_png(color_path)
    if color.ndim == 3 and color.shape[2] == 4:
        color = color[..., :3]
    return validate_frame(
        color,
        _read_png(depth_path),
        cam,
        str(color_path),
        depth_name=str(depth_path),
        camera_name=str(color_path.parent / "camera.json"),
    )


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
