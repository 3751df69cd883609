"""The table plane against the plane the points were sampled on: normal, height, extent, frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.table import NoTableError, _least_squares, _refined, find_table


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
    """Cameras 0.6 m from the table's centre, tilted and panned."""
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


def _plane_points(rng, normal, offset, count=2000, noise=0.0005):
    """Points scattered over the plane normal . p + offset = 0, 0.3 m about its foot."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    u = np.cross(n, (1.0, 0.0, 0.0))
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a, b = rng.uniform(-0.3, 0.3, (2, count, 1))
    return -offset * n + a * u + b * v + rng.normal(0, noise, (count, 1)) * n


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_the_least_squares_normal_is_on_the_side_asked(side) -> None:
    """The plane's own normal, oriented on the side of the one given, whichever way it points.

    The eigenvector comes out with one sign for a given scatter; asking for both sides makes
    one of the two cases flip it.
    """
    true = np.array([0.1, -0.6, -0.8]) / np.linalg.norm((0.1, -0.6, -0.8))
    p = _plane_points(np.random.default_rng(4), true, 0.55)
    m, d = _least_squares(p, side * (true + (0.2, 0.0, 0.0)))
    assert m @ (side * true) > 1 - 1e-6
    assert d == pytest.approx(side * 0.55, abs=1e-4)


def test_refinement_pulls_a_tilted_plane_onto_the_points() -> None:
    """From RANSAC's plane tilted 0.3 deg the refinement ends within 0.01 deg and 0.1 mm."""
    rng = np.random.default_rng(5)
    true = np.array([0.0, -0.6, -0.8])
    p = _plane_points(rng, true, 0.55)
    tilt = math.radians(0.3)
    start = np.array([math.sin(tilt), -0.6 * math.cos(tilt), -0.8 * math.cos(tilt)])
    n, d = _refined(p, start, 0.55, 0.006)
    assert math.degrees(math.acos(min(1.0, n @ true))) < 0.01
    assert d == pytest.approx(0.55, abs=1e-4)


def test_refinement_keeps_a_plane_no_point_lies_near() -> None:
    """A plane 0.1 m from every point has no inliers to refit: it comes back unchanged."""
    p = _plane_points(np.random.default_rng(6), (0.0, 0.0, -1.0), 0.6)
    n, d = _refined(p, np.array([0.0, 0.0, -1.0]), 0.5, 0.006)
    np.testing.assert_array_equal(n, (0.0, 0.0, -1.0))
    assert d == 0.5


def test_100_points_are_enough_for_a_table_and_99_are_not(pose) -> None:
    """The smallest cloud searched for a plane holds 100 points."""
    rng = np.random.default_rng(7)
    world, n_top = _table_cloud(rng)
    cam = _to_camera(pose, world[:n_top])
    t = find_table(cam[:100], pose, (0.4, 0.1), -0.12)
    assert t.height == pytest.approx(-0.12, abs=3e-3) and len(t.inliers) > 90
    with pytest.raises(NoTableError, match="only 99 valid depth points"):
        find_table(cam[:99], pose, (0.4, 0.1), -0.12)


def test_refinement_drops_what_a_tilted_start_took_in() -> None:
    """A low mat 9 mm over one end of the plane: RANSAC's plane, 1 deg off, takes it in.

    The first least-squares fit leans towards the mat; the next rounds drop it and end on the
    plane within 0.01 deg and 0.1 mm.
    """
    rng = np.random.default_rng(9)
    true = np.array([0.0, 0.0, -1.0])
    p = _plane_points(rng, true, 0.6, count=4000)
    mat = p[p[:, 0] > 0.2] + (0.0, 0.0, -0.009)  # towards the camera, at the far x end
    cloud = np.vstack([p, mat])
    tilt = math.radians(-1.0)  # the tilted plane reaches 5 mm towards the mat at x = 0.3
    start = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])
    first, _ = _least_squares(cloud[np.abs(cloud @ start + 0.6) < 0.006], start)
    assert math.degrees(math.acos(min(1.0, first @ true))) > 0.3  # one round is not enough
    n, d = _refined(cloud, start, 0.6, 0.006)
    assert math.degrees(math.acos(min(1.0, n @ true))) < 0.01
    assert d == pytest.approx(0.6, abs=1e-4)
