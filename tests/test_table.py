"""The table plane against the plane the points were sampled on: normal, height, extent, frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.table import NoTableError, find_table


def _table_cloud(rng, centre=(0.4, 0.1), size=(0.5, 0.8), yaw=0.2, height=-0.12, noise=0.001):
    """Points on the table top (in WAIST), plus a box standing on it and a few far points."""
    u = rng.uniform(-0.5, 0.5, (20000, 2)) * size
    c, s = math.cos(yaw), math.sin(yaw)
    xy = u @ np.array([[c, s], [-s, c]]) + centre
    top = np.column_stack([xy, np.full(len(xy), height) + rng.normal(0, noise, len(xy))])
    box = rng.uniform((0.35, 0.05, height + 0.01), (0.45, 0.12, height + 0.08), (3000, 3))
    return np.vstack([top, box]), len(top)


def _to_camera(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    Ti = np.linalg.inv(T)
    return p @ Ti[:3, :3].T + Ti[:3, 3]


@pytest.fixture(
    params=[(50, 0), (65, 25), (40, -30), (75, 60)], ids=lambda p: f"tilt{p[0]}-pan{p[1]}"
)
def pose(request) -> np.ndarray:
    """Cameras 0.6 m from the table's centre, tilted and panned.

    Between them the eigenvectors' signs, which the normal is oriented against, come out
    either way.
    """
    tilt, pan = (math.radians(v) for v in request.param)
    T = np.eye(4)
    z = np.array([math.cos(tilt) * math.cos(pan), math.cos(tilt) * math.sin(pan), -math.sin(tilt)])
    x = np.cross(z, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = np.array([0.4, 0.1, -0.12]) - 0.6 * z  # 0.6 m from the table's centre
    return T


def test_the_plane_and_extent_are_those_the_points_lie_on(pose) -> None:
    """Height within 0.5 mm, normal within 0.1 deg, centre and size within 5 mm, yaw 0.5 deg."""
    rng = np.random.default_rng(0)
    world, n_top = _table_cloud(rng)
    t = find_table(_to_camera(pose, world), pose, (0.4, 0.1), -0.12)
    assert not t.derived and t.height == pytest.approx(-0.12, abs=5e-4)
    normal_world = pose[:3, :3] @ t.normal_cam
    assert math.degrees(math.acos(normal_world[2])) < 0.1  # up, towards the camera
    assert t.normal_cam @ -_to_camera(pose, world[:1])[0] > 0  # the camera's side
    assert t.offset > 0 and np.linalg.norm(t.normal_cam) == pytest.approx(1.0, abs=1e-12)
    assert np.all(t.inliers < n_top) and len(t.inliers) > 0.95 * n_top  # not the box
    np.testing.assert_allclose(t.center, (0.4, 0.1), atol=5e-3)
    w, h = t.size
    (w, h), yaw = ((w, h), t.yaw) if w < h else ((h, w), t.yaw + math.pi / 2)
    assert (w, h) == pytest.approx((0.5, 0.8), abs=5e-3)
    assert abs(math.remainder(yaw - 0.2, math.pi)) < math.radians(0.5)


def test_without_a_camera_pose_the_table_defines_the_frame(pose) -> None:
    """The table defines the frame: z its normal, x back along the view, its centre nominal."""
    rng = np.random.default_rng(1)
    world, _ = _table_cloud(rng, yaw=0.0)
    t = find_table(_to_camera(pose, world), None, (0.4, 0.1), -0.12)
    assert t.derived
    T = t.world_T_camera
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ t.normal_cam, (0, 0, 1), atol=1e-9)
    view = T[:3, :3] @ (0.0, 0.0, 1.0)  # the optical axis in the derived frame
    assert view[0] < 0 and abs(view[1]) < 1e-9  # looking back at the robot along -x
    assert t.height == pytest.approx(-0.12, abs=5e-4)
    np.testing.assert_allclose(t.center, (0.4, 0.1), atol=1e-9)
    # the same table as with the true pose, up to the frame: its extent
    assert sorted(t.size) == pytest.approx([0.5, 0.8], abs=5e-3)


def test_too_few_points_or_no_dominant_plane_is_no_table(pose) -> None:
    """Fewer than 100 points, or a cloud no plane holds 15 % of: NoTableError, with numbers."""
    rng = np.random.default_rng(2)
    with pytest.raises(NoTableError, match="only 50 valid depth points"):
        find_table(rng.normal(0, 1, (50, 3)), pose, (0.4, 0.1), -0.12)
    scattered = rng.uniform(-0.5, 0.5, (5000, 3)) + (0, 0, 1.0)
    with pytest.raises(NoTableError, match=r"the largest plane holds \d+ of 5000 points"):
        find_table(scattered, pose, (0.4, 0.1), -0.12)
