"""Has the camera moved? kiss-icp registers each frame to a reference map of the scene.

A fixed tabletop camera that gets bumped silently corrupts every pose the twin uses, so a
sequence is checked: every frame is aligned to a voxel map of the first one (kiss-icp's robust
point-to-point ICP), the motion is reported, and the frames are fused into the first frame's
coordinates (moved ones compensated) for a denser cloud.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from kiss_icp.mapping import VoxelHashMap
from kiss_icp.registration import Registration
from kiss_icp.voxelization import voxel_down_sample

from .cloud import transform


class CameraMotion(NamedTuple):
    """Pose of one frame's camera relative to the reference frame's."""

    frame: int
    T_ref_frame: np.ndarray  # 4x4: points of this frame -> reference camera coordinates
    translation_mm: float
    rotation_deg: float
    moved: bool


def register_sequence(
    clouds: list[np.ndarray],
    map_voxel: float = 0.005,
    frame_voxel: float = 0.02,
    kernel: float = 0.01,
    threshold_mm: float = 2.0,
    threshold_deg: float = 0.2,
) -> list[CameraMotion]:
    """Motion of every frame's camera against frame 0 (camera-frame clouds [m]).

    Each frame starts from the pose of the one before: a bumped camera stays where the bump
    left it, so the frames after a bump converge in a few iterations, not again from the
    unmoved pose, and a camera knocked further at every frame is followed rather than lost.
    Each frame is downsampled to 20 mm against the 5 mm map: coarse frames on a fine map keep
    the registration fast (``bench/perception.py`` times the bump fixture's sequence).
    """
    voxel_map = VoxelHashMap(map_voxel, 3.0, 20)
    voxel_map.add_points(voxel_down_sample(clouds[0], map_voxel))
    reg = Registration(500, 1e-5, 2)
    out = [CameraMotion(0, np.eye(4), 0.0, 0.0, False)]
    T = np.eye(4)
    for i, cloud in enumerate(clouds[1:], start=1):
        T = reg.align_points_to_map(
            voxel_down_sample(cloud, frame_voxel), voxel_map, T, 3 * kernel, kernel
        )
        t = float(np.linalg.norm(T[:3, 3]) * 1000)
        a = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))
        out.append(CameraMotion(i, T, t, a, t > threshold_mm or a > threshold_deg))
    return out


def fuse(clouds: list[np.ndarray], motions: list[CameraMotion]) -> np.ndarray:
    """All clouds in the reference camera's coordinates (the reference frame's as it is)."""
    moved = [
        c if np.array_equal(m.T_ref_frame, np.eye(4)) else transform(m.T_ref_frame, c)
        for c, m in zip(clouds, motions, strict=True)
    ]
    return moved[0] if len(moved) == 1 else np.concatenate(moved)
