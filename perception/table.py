"""The table: a RANSAC plane, its frame in the robot's WAIST frame, and its extent.

With ``T_world_camera`` known, the plane is found in camera coordinates and expressed in WAIST.
Without it the table itself defines the frame: z along the plane normal (towards the camera),
x along the camera's viewing direction projected on the table and flipped to point at the
robot, and the inliers' centre put at the configured nominal table pose.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import open3d as o3d

from .cloud import transform
from .errors import PerceptionError
from .geometry import rectangle


class NoTableError(PerceptionError):
    """No plane large enough to be the table."""


class TablePlane(NamedTuple):
    """The table seen by the camera."""

    normal_cam: np.ndarray  # unit normal in the camera frame, towards the camera
    offset: float  # plane: normal . p + offset = 0 (camera frame)
    inliers: np.ndarray  # indices into the cloud given to find_table
    world_T_camera: np.ndarray  # 4x4 (given, or derived from the table)
    derived: bool  # True when world_T_camera came from the nominal table pose
    height: float  # z of the top in WAIST [m]
    center: tuple[float, float]  # x, y of the top's centre in WAIST [m]
    size: tuple[float, float]  # x, y extents in WAIST [m]
    yaw: float  # rotation of the top's rectangle about z [rad]


#: Least-squares refinements of the RANSAC plane at most (each re-selects the inliers).
REFINE_ROUNDS = 8
#: Points RANSAC draws from: the table holds most of a frame, a few thousand samples find it.
RANSAC_POINTS = 4000
#: Largest tilt of the table's plane from WAIST's horizontal under a given camera pose [deg]:
#: a calibrated pose puts a real table within a fraction of a degree of it; beyond this the
#: pose is not this frame's (an image turned over, another camera's calibration).
MAX_TILT_DEG = 5.0


class PoseMismatchError(PerceptionError):
    """The camera pose given puts the table where no table is: tilted, or above the camera."""


def _check_pose(n: np.ndarray, world_T_camera: np.ndarray) -> None:
    """Refuse a pose under which the table (normal ``n`` towards the camera) is not level."""
    up = world_T_camera[:3, :3] @ n
    tilt = float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))
    if tilt > 90.0:
        raise PoseMismatchError(
            f"T_world_camera: under this pose the camera is below the table (its plane faces "
            f"down, {tilt:.1f} deg from level): the frame is upside down or the pose is "
            "another camera's"
        )
    if tilt > MAX_TILT_DEG:
        raise PoseMismatchError(
            f"T_world_camera: under this pose the table tilts {tilt:.1f} deg from level "
            f"(at most {MAX_TILT_DEG:.0f}): the pose does not match this frame"
        )


def _least_squares(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, float]:
    """The least-squares plane of ``p``, its normal on the side of ``n``."""
    centroid = p.mean(axis=0)
    d = p - centroid
    _, vectors = np.linalg.eigh(d.T @ d)  # the scatter's least axis: the SVD's, 5x cheaper
    m = vectors[:, 0] if vectors[:, 0] @ n > 0 else -vectors[:, 0]
    return m, float(-m @ centroid)


def _refined(p: np.ndarray, n: np.ndarray, d: float, distance: float) -> tuple[np.ndarray, float]:
    """Refit the plane to its inliers among ``p`` until they stop changing."""
    inliers = np.flatnonzero(np.abs(p @ n + d) < distance)
    for _ in range(REFINE_ROUNDS):
        if len(inliers) < 3:
            break
        n, d = _least_squares(p[inliers], n)
        again = np.flatnonzero(np.abs(p @ n + d) < distance)
        if np.array_equal(again, inliers):
            break
        inliers = again
    return n, d


def find_table(
    points_cam: np.ndarray,
    world_T_camera: np.ndarray | None,
    nominal_center: tuple[float, float],
    nominal_height: float,
    distance: float = 0.006,
    min_fraction: float = 0.15,
) -> TablePlane:
    """RANSAC the dominant plane and express the table in WAIST.

    Raises:
        NoTableError: the largest plane holds less than ``min_fraction`` of the points.
        PoseMismatchError: ``world_T_camera`` puts the plane far from level, or above the camera.
    """
    if len(points_cam) < 100:
        raise NoTableError(f"no table: only {len(points_cam)} valid depth points")
    # RANSAC on every k-th point (about RANSAC_POINTS of them), then refined on all inliers.
    sample = points_cam[:: max(1, len(points_cam) // RANSAC_POINTS)]
    coarse = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample))
    o3d.utility.random.seed(0)  # the same frame gives the same plane, run after run
    plane, _ = coarse.segment_plane(
        distance_threshold=distance, ransac_n=3, num_iterations=300, probability=0.9999
    )
    n = np.asarray(plane[:3], dtype=float)
    d = float(plane[3])
    if d < 0:  # the camera (origin) must be on the positive side: n . 0 + d > 0
        n, d = -n, -d
    norm = np.linalg.norm(n)
    n, d = n / norm, d / norm
    # Refine with the inliers' least-squares plane until they stop changing, on the sample
    # (cheap), then once on all points: open3d's RANSAC runs in parallel and, seeded or
    # not, can return a slightly different plane each run; the refinement's fixed point is the
    # same one.
    n, d = _refined(sample, n, d, distance)
    inliers = np.flatnonzero(np.abs(points_cam @ n + d) < distance)
    if len(inliers) >= 3:
        n, d = _least_squares(points_cam[inliers], n)
        inliers = np.flatnonzero(np.abs(points_cam @ n + d) < distance)
    if len(inliers) < min_fraction * len(points_cam):
        raise NoTableError(
            f"no table found: the largest plane holds {len(inliers)} of {len(points_cam)} points"
        )
    p = points_cam[inliers]
    centroid = p.mean(axis=0)
    derived = world_T_camera is None
    if not derived:
        _check_pose(n, world_T_camera)
    if derived:
        z = n
        view = np.array([0.0, 0.0, 1.0])  # the optical axis, camera frame
        x = -(view - (view @ z) * z)  # towards the camera's side, flipped: at the robot
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R_wc = np.stack([x, y, z], axis=0)  # rows: world axes in camera coordinates
        T = np.eye(4)
        T[:3, :3] = R_wc
        t_centroid = R_wc @ centroid
        T[:3, 3] = np.array([nominal_center[0], nominal_center[1], nominal_height]) - t_centroid
        world_T_camera = T
    world = transform(world_T_camera, p)
    centre, size, yaw = rectangle(world[:, :2])
    if derived:  # move the table's rectangle centre, not the visible inliers' mean, to nominal
        shift = np.array([*nominal_center]) - centre
        world_T_camera[:2, 3] += shift
        centre = centre + shift
    height = float(np.median(world[:, 2]))
    return TablePlane(
        n,
        d,
        inliers,
        world_T_camera,
        derived,
        height,
        (float(centre[0]), float(centre[1])),
        size,
        yaw,
    )
