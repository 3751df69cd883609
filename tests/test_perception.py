"""Perception on our RGBD fixtures: every object found, sized and placed within tolerance."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception.cloud import transform
from perception.motion import register_sequence
from perception.pipeline import PerceptionConfig, _keep, _stride, perceive
from perception.rgbd import load_folder

from .conftest import ROOT

FIXTURES = ROOT / "fixtures" / "rgbd"
NAMES = sorted(p.name for p in FIXTURES.iterdir() if (p / "camera.json").is_file())


@pytest.fixture(scope="module", params=NAMES)
def result(request):
    folder = FIXTURES / request.param
    truth = json.loads((folder / "truth.json").read_text())
    return request.param, perceive(folder), truth


def _yaw(q) -> float:
    w, _, _, z = q
    return 2 * math.atan2(z, w)


def _footprint(o: dict) -> tuple[float, float]:
    return tuple(o["size"][:2]) if o["kind"] == "box" else (2 * o["radius"],) * 2


def _match(fitted, true_objects):
    """Pair every true object with the nearest fitted one (by centre)."""
    pairs = []
    for t in true_objects:
        d = [np.linalg.norm(np.subtract(f.position[:2], t["position"][:2])) for f in fitted]
        pairs.append((fitted[int(np.argmin(d))], t))
    return pairs


def test_fixtures_are_all_here() -> None:
    """The five scene kinds of the issue are bundled, small enough to ship."""
    assert set(NAMES) == {
        "single_box",
        "single_cylinder",
        "target_obstacles",
        "touching",
        "bump_sequence",
    }
    total = sum(f.stat().st_size for f in FIXTURES.rglob("*") if f.is_file())
    assert total <= 5 * 1024 * 1024


def test_table_normal_within_1_degree(result) -> None:
    """The table plane's normal, in WAIST, is vertical to 1 deg; its height to 2 mm."""
    _, p, truth = result
    n = p.table.world_T_camera[:3, :3] @ p.table.normal_cam
    assert math.degrees(math.acos(min(1.0, n @ truth["table_normal"]))) < 1.0
    assert abs(p.table.height - truth["scene"]["table"]["height"]) < 0.002


def test_objects_count_kind_size_pose(result) -> None:
    """Exact count and kinds; size and position within 5 mm; yaw within 3 deg mod symmetry."""
    name, p, truth = result
    objects = truth["scene"]["objects"]
    assert len(p.scene.objects) == len(objects)
    derived = p.table.derived
    for f, t in _match(p.scene.objects, objects):
        assert f.kind == t["kind"], (name, t["id"])
        assert f.role == t["role"], (name, t["id"])
        height = t["size"][2] if t["kind"] == "box" else t["height"]
        got, want = f.extents, (*_footprint(t), height)
        swap = f.kind == "box" and abs(got[0] - want[1]) < abs(got[0] - want[0])
        got_xy = (got[1], got[0]) if swap else (got[0], got[1])
        assert np.allclose(got_xy, want[:2], atol=0.005), (name, t["id"], got, want)
        assert abs(got[2] - want[2]) < 0.005, (name, t["id"])
        if not derived:  # without the camera pose the WAIST position is only nominal
            assert np.allclose(f.position, t["position"], atol=0.005), (name, t["id"])
        if f.kind == "box":  # a box is symmetric under a half turn, a square one a quarter
            period = 90.0 if abs(want[0] - want[1]) < 0.005 else 180.0
            err = math.degrees(f.yaw + (math.pi / 2 if swap else 0.0) - _yaw(t["quaternion"]))
            err = (err + period / 2) % period - period / 2
            assert abs(err) < 3.0, (name, t["id"], err)


def test_frame_without_a_camera_pose_says_so() -> None:
    """single_cylinder has no T_world_camera: the output says how the frame was placed."""
    p = perceive(FIXTURES / "single_cylinder")
    assert p.table.derived and any("nominal table centre" in n for n in p.notes)
    assert "nominal table centre" in (p.scene.source or "")


def test_frame_without_a_camera_pose_is_placed_on_the_nominal_table() -> None:
    """Without T_world_camera the derived camera still looks at the table as the real one did.

    single_cylinder's camera stands across the table from the robot and looks back at it: the
    derived pose must turn the same way (within 1 deg), put the object where the camera sees it
    (3 mm in the camera frame) and on the table top (2 mm); in WAIST what stands on the table
    is centred on the nominal table centre (the cylinder alone: its centre there), whatever the
    table's own extent.
    """
    folder = FIXTURES / "single_cylinder"
    p = perceive(folder)
    truth = json.loads((folder / "truth.json").read_text())
    true_T, derived_T = np.array(truth["T_world_camera"]), p.table.world_T_camera
    turn = derived_T[:3, :3].T @ true_T[:3, :3]
    assert math.degrees(math.acos(min(1.0, (np.trace(turn) - 1) / 2))) < 1.0
    (obj,), (want,) = p.scene.objects, truth["scene"]["objects"]

    def in_camera(T: np.ndarray, xyz) -> np.ndarray:
        return T[:3, :3].T @ (np.asarray(xyz) - T[:3, 3])

    seen, true_seen = in_camera(derived_T, obj.position), in_camera(true_T, want["position"])
    assert np.linalg.norm(seen - true_seen) < 0.003
    above = obj.position[2] - p.table.height
    true_above = want["position"][2] - truth["scene"]["table"]["height"]
    assert abs(above - true_above) < 0.002
    assert obj.position[:2] == pytest.approx((0.40, 0.10), abs=1e-6)


def test_camera_bump_is_detected_and_estimated() -> None:
    """The 1 cm / 1 deg bump is reported from frame 2 on, within 2 mm and 0.2 deg."""
    folder = FIXTURES / "bump_sequence"
    bump = json.loads((folder / "truth.json").read_text())["bump"]
    p = perceive(folder)
    for m in p.motions:
        if m.frame < bump["from_frame"]:
            assert not m.moved and m.translation_mm < 1.0
        else:
            assert m.moved
            assert abs(m.translation_mm - 1000 * bump["translation_m"]) < 2.0
            assert abs(m.rotation_deg - bump["rotation_deg"]) < 0.2
    assert any("camera moved" in n for n in p.notes)


def test_a_camera_knocked_further_frame_by_frame_is_followed() -> None:
    """10 mm and 1° more at every frame, to 40 mm / 4°: each within 1 mm and 0.1°.

    Registered from the unmoved pose, the fourth frame (40 mm) fell into a wrong minimum
    (10 mm): each frame starts from the pose of the one before.
    """
    frames = load_folder(FIXTURES / "bump_sequence")[:2]
    cfg = PerceptionConfig()
    reference, seen = (_keep(f, _stride(f, cfg), cfg, None, None) for f in frames)
    moves = []
    for k in range(1, 5):
        move = np.eye(4)
        move[:3, :3] = Rotation.from_euler("y", k, degrees=True).as_matrix()
        move[:3, 3] = [0.01 * k, 0.0, 0.0]
        moves.append(move)
    motions = register_sequence([reference, *(transform(np.linalg.inv(m), seen) for m in moves)])
    for m, move in zip(motions[1:], moves, strict=True):
        assert m.moved
        assert np.linalg.norm(m.T_ref_frame[:3, 3] - move[:3, 3]) < 0.001
        rest = Rotation.from_matrix(move[:3, :3].T @ m.T_ref_frame[:3, :3]).magnitude()
        assert math.degrees(rest) < 0.1


def _open_cup(centre, radius: float, height: float, camera: np.ndarray) -> np.ndarray:
    """Points a camera sees of an open cylinder on a table at z 0: outer wall, far inner wall."""
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 240), np.linspace(0.002, height, 60))
    ring = np.column_stack([np.cos(a.ravel()), np.sin(a.ravel())])
    outer = np.column_stack([centre + radius * ring, z.ravel()])
    inner = np.column_stack([centre + (radius - 0.004) * ring, z.ravel()])
    to_cam = camera[:2] - centre
    faces = ring @ to_cam
    upper = z.ravel() > height / 2  # the inner wall's lower part hides behind the near rim
    return np.concatenate([outer[faces > 0], inner[(faces < 0) & upper]])


def test_open_cylinder_is_found_by_the_second_pass() -> None:
    """A cup without a flat top is fitted by its rim and sides; a floating one is not an object."""
    from perception.objects import fit_objects

    camera = np.array([0.0, -0.45, 0.40])
    g = np.linspace(-0.25, 0.25, 120)
    table = np.column_stack([*(c.ravel() for c in np.meshgrid(g, g)), np.zeros(g.size**2)])
    cup = _open_cup(np.array([0.05, 0.02]), 0.04, 0.10, camera)
    floating = _open_cup(np.array([-0.12, 0.0]), 0.03, 0.05, camera) + (0, 0, 0.06)
    fits = fit_objects(
        np.concatenate([cup, floating]), table, 0.0, (0.0, 0.0), (0.5, 0.5), 0.0, camera, 600.0
    )
    assert len(fits) == 1
    f = fits[0]
    assert f.kind == "cylinder"
    assert np.linalg.norm(f.center[:2] - (0.05, 0.02)) < 0.003
    assert abs(f.size[0] / 2 - 0.04) < 0.003
    assert abs(f.size[2] - 0.10) < 0.005


def test_deeply_overlapping_fits_merge_into_one_envelope() -> None:
    """Touching fits are shrunk apart; a fit sunk 20 mm into another becomes one box."""
    from perception.consolidate import separate
    from perception.primitives import Fit

    def box(x: float, y: float, size, z0: float = 0.0) -> Fit:
        return Fit("box", np.array([x, y, z0 + size[2] / 2]), 0.0, size, 0.001, 0.9, 100)

    touching = separate([box(0.0, 0.0, (0.06, 0.04, 0.05)), box(0.062, 0.0, (0.07, 0.04, 0.08))])
    assert len(touching) == 2
    gap = touching[1].center[0] - touching[0].center[0]
    assert touching[0].size[0] / 2 + touching[1].size[0] / 2 <= gap
    assert touching[0].size[0] > 0.05 and touching[1].size[0] > 0.06

    base, top = box(0.0, 0.0, (0.10, 0.08, 0.05)), box(0.01, 0.0, (0.06, 0.06, 0.04), z0=0.03)
    merged = separate([base, top, box(0.3, 0.0, (0.05, 0.05, 0.05))])
    assert len(merged) == 2
    env = merged[0]
    assert env.kind == "box" and env.confidence == 0.0
    assert env.size[2] == pytest.approx(0.07) and env.center[2] == pytest.approx(0.035)
    assert sorted(env.size[:2]) == pytest.approx([0.08, 0.10], abs=1e-6)
    assert merged[1].size == (0.05, 0.05, 0.05)  # the far one is untouched


def _box_surface(lo, hi, step: float = 0.003) -> np.ndarray:
    """Points on the five faces of an axis-aligned box a camera above could see (no bottom)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    faces = []
    for axis in range(3):
        for side in (lo, hi) if axis < 2 else (hi,):
            others = [a for a in range(3) if a != axis]
            g = [np.arange(lo[a], hi[a] + 1e-9, step) for a in others]
            uu, vv = np.meshgrid(*g, indexing="ij")
            face = np.empty((uu.size, 3))
            face[:, others[0]], face[:, others[1]] = uu.ravel(), vv.ravel()
            face[:, axis] = side[axis]
            faces.append(face)
    return np.concatenate(faces)


def test_a_toy_is_one_obstacle_and_what_the_robot_holds_is_none() -> None:
    """A toy is one conservative box; what the robot holds is not an object.

    A block with a plank through it (a toy aeroplane's fuselage and wing) is one upright box
    around both; a box touching nothing, held 0.2 m above the table, gives no fit; a plain
    box beside them is still fitted as a box within 3 mm.
    """
    from perception.objects import fit_objects

    camera = np.array([0.0, -0.5, 0.6])
    g = np.linspace(-0.3, 0.3, 150)
    table = np.column_stack([*(c.ravel() for c in np.meshgrid(g, g)), np.zeros(g.size**2)])
    fuselage = _box_surface((-0.02, -0.02, 0.0), (0.02, 0.06, 0.10))
    wing = _box_surface((-0.10, 0.0, 0.06), (0.10, 0.03, 0.07))
    toy = np.concatenate([fuselage, wing])
    toy = toy[
        ~(
            (np.abs(toy[:, 0]) < 0.02)
            & (toy[:, 1] > 0.0)
            & (toy[:, 1] < 0.03)
            & (toy[:, 2] > 0.06)
            & (toy[:, 2] < 0.07)
        )
    ]
    held = _box_surface((0.15, 0.15, 0.20), (0.20, 0.20, 0.25))
    plain = _box_surface((-0.05, -0.20, 0.0), (0.03, -0.14, 0.05))
    fits = fit_objects(
        np.concatenate([toy, held, plain]),
        table,
        0.0,
        (0.0, 0.0),
        (0.6, 0.6),
        0.0,
        camera,
        600.0,
    )
    assert len(fits) == 2
    toy_fit = min(fits, key=lambda f: np.linalg.norm(f.center[:2] - (0.0, 0.02)))
    lo = toy_fit.center - np.asarray(toy_fit.size) / 2
    hi = toy_fit.center + np.asarray(toy_fit.size) / 2
    assert toy_fit.confidence == 0.0  # a conservative obstacle, not a fitted primitive
    assert np.all(lo <= (-0.10, -0.02, 0.0) + np.full(3, 1e-3))
    assert np.all(hi >= (0.10, 0.06, 0.10) - np.full(3, 1e-3))
    assert np.all(np.asarray(toy_fit.size) < (0.21, 0.09, 0.11))  # tight around it
    box = next(f for f in fits if f is not toy_fit)
    assert box.kind == "box" and box.confidence > 0.5
    assert np.allclose(box.center, (-0.01, -0.17, 0.025), atol=0.003)


def test_shared_neighbours_cluster_as_open3d_does() -> None:
    """Neighbours.dbscan of any subset equals open3d's cluster_dbscan of it, label for label.

    Blobs, thin bridges, sparse noise and border points between two clusters, at the two
    min_points the objects stage uses.
    """
    import open3d as o3d

    from perception.clusters import Neighbours

    rng = np.random.default_rng(4)
    blobs = [rng.normal(c, 0.01, (300, 3)) for c in ((0, 0, 0), (0.06, 0, 0), (0.3, 0.1, 0))]
    bridge = np.column_stack([np.linspace(0.0, 0.06, 12), np.zeros(12), np.zeros(12)])
    points = np.vstack([*blobs, bridge, rng.uniform(-0.1, 0.4, (200, 3))])
    points = points[rng.permutation(len(points))]
    eps = 0.008
    near = Neighbours(points, eps)
    for mask in (np.ones(len(points), dtype=bool), rng.random(len(points)) < 0.6):
        for min_points in (3, 6):
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[mask]))
            expected = np.asarray(cloud.cluster_dbscan(eps=eps, min_points=min_points))
            got = near.dbscan(mask, min_points)
            assert expected.max() >= 2 and (expected == -1).sum() > 50
            np.testing.assert_array_equal(got, expected)


def test_a_template_built_for_a_view_holds_every_point_that_view_sees() -> None:
    """Leaving out the flat faces turned away from the camera drops no visible point."""
    from perception.primitives import _visible, template

    rng = np.random.default_rng(5)
    for kind in ("box", "cylinder"):
        for _ in range(20):
            size = tuple(rng.uniform(0.03, 0.25, 3))
            view = rng.normal(0, 1, 3) * 0.6 + (0, 0, 0.5)
            full, full_n = template(kind, size, 0.005)
            some, some_n = template(kind, size, 0.005, view=view)
            seen, seen_some = _visible(full, full_n, view), _visible(some, some_n, view)
            assert len(some) < len(full)
            np.testing.assert_array_equal(some[seen_some], full[seen])


def _seen_box(centre: np.ndarray, yaw: float, size: tuple, camera: np.ndarray, step: float):
    """Points and normals of an upright box's top and the sides facing ``camera`` (in WAIST)."""
    half = np.asarray(size) / 2
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    faces = []
    for axis, sign in ((2, 1.0), (0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)):
        normal = R[:, axis] * sign
        if axis != 2 and normal @ (camera - centre) <= 0:
            continue  # a side turned away from the camera
        u, v = (a for a in range(3) if a != axis)
        gu = np.arange(-half[u], half[u] + 1e-9, step)
        gv = np.arange(-half[v], half[v] + 1e-9, step)
        uu, vv = np.meshgrid(gu, gv, indexing="ij")
        local = np.zeros((uu.size, 3))
        local[:, u], local[:, v], local[:, axis] = uu.ravel(), vv.ravel(), sign * half[axis]
        faces.append((local @ R.T + centre, np.tile(normal, (len(local), 1))))
    return np.vstack([f[0] for f in faces]), np.vstack([f[1] for f in faces])


@pytest.mark.parametrize("shift", [(0.004, -0.002, 2.0), (-0.003, 0.003, -2.5)])
def test_icp_corrects_a_footprint_that_is_off(shift: tuple) -> None:
    """Started 4-5 mm and 2-2.5 deg off, ICP brings the box within 0.5 mm and 0.3 deg.

    The truth is the box the points were sampled on (top and the sides the camera sees, 2 mm
    apart); without ICP's correction the fit would stay where it started, > 2 mm and > 1 deg
    off, in either direction of yaw.
    """
    from perception.primitives import best, pcd

    table_z, size, yaw = -0.12, (0.06, 0.1, 0.05), 0.4
    centre = np.array([0.42, 0.08, table_z + size[2] / 2])
    camera = np.array([0.3, -0.2, 0.45])  # it sees the -x and -y sides of the turned box
    points, normals = _seen_box(centre, yaw, size, camera, 0.002)
    dx, dy, dyaw = shift
    start = (centre[:2] + (dx, dy), yaw + math.radians(dyaw), size[:2])
    fit = best(pcd(points, normals), {"box": start}, table_z + size[2], table_z, camera, 0.5)
    assert math.hypot(dx, dy) > 0.002 and abs(dyaw) > 1.0  # ICP has something to correct
    assert fit.kind == "box" and fit.confidence > 0.9
    assert np.linalg.norm(fit.center - centre) < 0.0005
    assert abs(math.degrees(fit.yaw - yaw)) < 0.3


def test_footprints_add_back_the_rim_a_sensor_drops() -> None:
    """A top face seen without its 2 mm rim still gives the face's true extents and yaw.

    The points cover the rectangle (or disc) shrunk by the rim on every side, 1 mm apart; the
    moments plus the rim give the full 60 x 100 mm face (80 mm disc) within 0.3 mm.
    """
    from perception.primitives import moments

    rim, yaw = 0.002, 0.4
    g = np.arange(-0.0495, 0.05, 0.001)  # cell centres: no point on a boundary
    xx, yy = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    inner = (np.abs(xx) <= 0.03 - rim) & (np.abs(yy) <= 0.05 - rim)
    c, s = math.cos(yaw), math.sin(yaw)
    face = np.column_stack([xx[inner], yy[inner]]) @ np.array([[c, s], [-s, c]]) + (0.4, 0.1)
    centre, got_yaw, (lx, ly) = moments(face, "box", rim)
    np.testing.assert_allclose(centre, (0.4, 0.1), atol=1e-6)
    assert abs(math.remainder(got_yaw - yaw, math.pi / 2)) < 1e-3
    assert sorted([lx, ly]) == pytest.approx([0.06, 0.1], abs=3e-4)
    disc = np.column_stack([xx, yy])[np.hypot(xx, yy) <= 0.04 - rim]
    _, _, (dx, dy) = moments(disc, "cylinder", rim)
    assert dx == dy == pytest.approx(0.08, abs=3e-4)
