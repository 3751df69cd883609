"""Converters from public RGBD recordings to our scene-folder layout (fixtures/rgbd/README.md).

Any sensor's recording converts in a few lines; these are the ones our benchmarks read.
"""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from .files import staged_folder, write_json
from .rgbd import CameraJson, RGBDFrame, validate_frame


def graspnet_demo_to_folder(npy: Path, out: Path) -> np.ndarray:
    """Write a 6-DOF GraspNet demo frame (pickled dict, depth in metres) as a scene folder.

    Returns:
        (H, W) bool mask of the pixels of its ``smoothed_object_pc`` (the object's ground truth).
    """
    with warnings.catch_warnings():  # Python 2 pickles name numpy.core, now numpy._core
        warnings.simplefilter("ignore", DeprecationWarning)
        d = np.load(npy, allow_pickle=True, encoding="latin1").item()
    z, K = d["depth"], d["intrinsics_matrix"]
    h, w = z.shape
    camera = {
        "width": w,
        "height": h,
        "fx": K[0, 0],
        "fy": K[1, 1],
        "cx": K[0, 2],
        "cy": K[1, 2],
        "depth_scale": 1000.0,
    }
    mm = np.where(np.isfinite(z), np.round(z * 1000), 0).astype(np.uint16)
    with staged_folder(out, whole=True) as stage:
        Image.fromarray(d["image"]).save(stage / "color.png")
        Image.fromarray(mm).save(stage / "depth.png")
        write_json(stage / "camera.json", camera)
    uvw = d["smoothed_object_pc"] @ K.T
    uv = np.round(uvw[:, :2] / uvw[:, 2:3]).astype(int)
    mask = np.zeros((h, w), dtype=bool)
    mask[uv[:, 1].clip(0, h - 1), uv[:, 0].clip(0, w - 1)] = True
    return mask


#: OSD's Kinect v1 intrinsics are not stated with the frames; these are the usual defaults, and
#: with them the boxes' faces stand 2.3° from perpendicular to the table on average.
KINECT_V1 = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5}


def osd_to_folder(color: Path, depth: Path, out: Path) -> None:
    """Write an OSD frame (8-bit colour, 16-bit depth in mm) as a scene folder."""
    rgb = np.asarray(Image.open(color).convert("RGB"))
    h, w = rgb.shape[:2]
    with staged_folder(out, whole=True) as stage:
        Image.fromarray(rgb).save(stage / "color.png")
        Image.open(depth).save(stage / "depth.png")
        write_json(
            stage / "camera.json", {"width": w, "height": h, **KINECT_V1, "depth_scale": 1000.0}
        )


class CellFrame(NamedTuple):
    """A robot-cell frame of M2T2's real-world set, with what it ships beside the images."""

    frame: RGBDFrame
    world_T_camera: np.ndarray  # 4x4, the set's robot base frame
    workspace: tuple[float, float, float, float, float, float]  # its scene_bounds [m]
    labels: np.ndarray  # (H, W) instance ids, 0 where no object


def m2t2_frame(folder: Path) -> CellFrame:
    """One frame folder of M2T2's real-world set, as a frame and what ships beside it.

    The folder holds ``rgb.png``, ``depth.npy`` [m], ``meta_data.pkl`` (intrinsics, camera pose,
    scene bounds) and ``seg.png``. The pickle is the set's own format: read only folders you
    trust.
    """
    meta = pickle.loads((folder / "meta_data.pkl").read_bytes())
    rgb = np.asarray(Image.open(folder / "rgb.png"))[..., :3].copy()
    depth = np.load(folder / "depth.npy")
    K = np.asarray(meta["intrinsics"])
    cam = CameraJson(
        width=rgb.shape[1],
        height=rgb.shape[0],
        fx=K[0, 0],
        fy=K[1, 1],
        cx=K[0, 2],
        cy=K[1, 2],
        depth_scale=1000.0,
    )
    raw = np.round(np.where(np.isfinite(depth), depth, 0) * 1000).astype(np.uint16)
    return CellFrame(
        validate_frame(rgb, raw, cam, str(folder)),
        np.asarray(meta["camera_pose"]),
        tuple(float(v) for v in meta["scene_bounds"]),
        np.asarray(Image.open(folder / "seg.png")),
    )
