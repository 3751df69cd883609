"""Back-projection of depth images to points, in the camera's OpenCV frame."""

from __future__ import annotations

import numpy as np

from .rgbd import RGBDFrame


def back_project(frame: RGBDFrame, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Points [m] (N, 3) of every valid pixel, and their (N, 2) pixel coordinates (u, v).

    Args:
        frame: the frame.
        stride: use every ``stride``-th row and column (2 quarters the work).
    """
    c = frame.camera
    depth = frame.depth[::stride, ::stride]
    v, u = np.mgrid[0 : frame.depth.shape[0] : stride, 0 : frame.depth.shape[1] : stride]
    ok = np.isfinite(depth) & (depth > 0)
    z = depth[ok].astype(np.float64)
    uu, vv = u[ok].astype(np.float64), v[ok].astype(np.float64)
    pts = np.stack([(uu - c.cx) * z / c.fx, (vv - c.cy) * z / c.fy, z], axis=1)
    return pts, np.stack([uu, vv], axis=1)


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    return pts @ T[:3, :3].T + T[:3, 3]
