"""Rotations and footprints, one way each: SciPy's ``Rotation`` in the project's conventions.

Quaternions are MuJoCo's and the scene's (w, x, y, z); a yaw is a rotation about WAIST's z
axis. Every package converts through here (or through SciPy directly for batches), so no
module writes its own cos/sin matrix or quaternion formula.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from scipy.spatial.transform import Rotation


def yaw_matrix(yaw: float) -> np.ndarray:
    """3x3 rotation by ``yaw`` [rad] about z, read-only.

    Cached: perception asks for the same few yaws hundreds of times a frame, and SciPy takes
    tens of microseconds per rotation.
    """
    return _yaw_matrix(float(yaw))


@lru_cache(maxsize=1024)
def _yaw_matrix(yaw: float) -> np.ndarray:
    m = Rotation.from_euler("z", yaw).as_matrix()
    m.flags.writeable = False
    return m


def in_frame(points: np.ndarray, centre: np.ndarray, yaw: float) -> np.ndarray:
    """(N, 2) x, y of ``points`` (N, 2 or 3) in the frame at ``centre`` (x, y) turned by ``yaw``.

    OpenCV's per-point loop: numpy's (N, 2) @ (2, 2) goes through BLAS, ten times the cost on
    a frame's points.
    """
    pts = np.asarray(points, dtype=float)
    k = pts.shape[-1]
    Rt = yaw_matrix(yaw)[:2, :2].T
    M = np.zeros((2, k + 1))
    M[:, :2], M[:, k] = Rt, -Rt @ np.asarray(centre, dtype=float)
    return cv2.transform(pts.reshape(-1, 1, k), M).reshape(-1, 2)


def yaw_quaternion(yaw: float) -> list[float]:
    """(w, x, y, z) of a rotation by ``yaw`` [rad] about z."""
    return Rotation.from_euler("z", yaw).as_quat(scalar_first=True).tolist()


def quaternion(R: np.ndarray) -> list[float]:
    """(w, x, y, z) of the rotation matrix ``R`` (MuJoCo's order)."""
    return Rotation.from_matrix(R).as_quat(scalar_first=True).tolist()


def yaw_of(q: tuple[float, float, float, float]) -> float:
    """The rotation about z [rad] of a (w, x, y, z) quaternion that turns about z only."""
    return float(Rotation.from_quat(q, scalar_first=True).as_rotvec()[2])


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis x angle [rad]) of ``R``: SO(3)'s log."""
    return Rotation.from_matrix(R).as_rotvec()


def from_rotvec(v: np.ndarray) -> np.ndarray:
    """3x3 rotation of the rotation vector ``v``: SO(3)'s exp."""
    return Rotation.from_rotvec(v).as_matrix()


def rectangle(xy: np.ndarray) -> tuple[np.ndarray, tuple[float, float], float]:
    """The minimum-area rectangle around the points (OpenCV's ``minAreaRect``).

    Returns:
        centre (x, y), extents (long side first) and the long side's yaw in [-pi/2, pi/2).
    """
    xy = np.asarray(xy, np.float32)
    (cx, cy), (w, h), angle = cv2.minAreaRect(_hull_candidates(xy) if len(xy) > 2000 else xy)
    yaw = float(np.radians(angle))
    if w < h:
        w, h, yaw = h, w, yaw + np.pi / 2
    yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
    return np.array([cx, cy]), (float(w), float(h)), yaw


def _hull_candidates(xy: np.ndarray) -> np.ndarray:
    """The points of ``xy`` that can be convex-hull vertices (Akl and Toussaint's filter).

    The extreme points in eight directions span an octagon inside the hull; no point strictly
    inside it is a vertex. On a table's 45,000 inliers this leaves a few hundred and makes
    OpenCV's hull, and so ``minAreaRect``, 3x faster with the same result.
    """
    x, y = xy[:, 0], xy[:, 1]
    ext = xy[[int(np.argmax(p)) for p in (x, x + y, y, y - x, -x, -x - y, -y, x - y)]]
    keep = np.zeros(len(xy), dtype=bool)
    for a, b in zip(ext, np.roll(ext, -1, axis=0), strict=True):  # counter-clockwise edges
        keep |= (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]) <= 1e-7
    return xy[keep]


def within(values: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """Rows of ``values`` (N, k) with every column between ``lo`` and ``hi`` (inclusive).

    Column by column: ``np.all(..., axis=1)`` over a short last axis reduces row by row, some
    forty times slower on a table's tens of thousands of points.
    """
    lo = np.broadcast_to(lo, values.shape[1:])
    hi = np.broadcast_to(hi, values.shape[1:])
    keep = (values[:, 0] >= lo[0]) & (values[:, 0] <= hi[0])
    for a in range(1, values.shape[1]):
        keep &= (values[:, a] >= lo[a]) & (values[:, a] <= hi[a])
    return keep
