"""Back-projection of depth images to points, in the camera's OpenCV frame."""

from __future__ import annotations

import cv2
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
    ok = np.isfinite(depth) & (depth > 0)
    rows, cols = np.nonzero(ok)  # row-major, as the mask's own order
    z = depth[rows, cols].astype(np.float64)
    uu, vv = (cols * stride).astype(np.float64), (rows * stride).astype(np.float64)
    uv = np.stack([uu, vv], axis=1)
    if c.distortion and any(c.distortion):  # the ray of each pixel through the lens model
        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), frame.K, np.asarray(c.distortion))
        x, y = xy[:, 0, 0].astype(np.float64), xy[:, 0, 1].astype(np.float64)
    else:
        x, y = (uu - c.cx) / c.fx, (vv - c.cy) / c.fy
    points = np.empty((len(z), 3))
    points[:, 0], points[:, 1], points[:, 2] = x * z, y * z, z
    return points, uv


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points.

    OpenCV's per-point loop: numpy's (N, 3) @ (3, 3) goes through BLAS, an order of magnitude
    slower on a frame's points.
    """
    pts = np.asarray(pts, dtype=float)
    return cv2.transform(pts.reshape(-1, 1, 3), np.asarray(T, dtype=float)[:3]).reshape(-1, 3)
