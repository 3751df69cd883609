"""Primitive fitting, piece by piece, against the geometry the points were made from."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.primitives import (
    MAX_TEMPLATE_POINTS,
    _side_circle,
    best,
    circle,
    kinds,
    moments,
    open_footprints,
    pcd,
    template,
)

TABLE_Z = -0.12


def _ring(centre, r, n=200, z=0.0, rng=None, noise=0.0):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    xy = np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)])
    if rng is not None:
        xy += rng.normal(0, noise, xy.shape)
    return xy, a


def test_the_circle_fit_finds_a_ring_despite_a_handle() -> None:
    """A 30 mm ring (0.3 mm noise) with a handle's points 15 mm out: centre and radius 0.3 mm."""
    rng = np.random.default_rng(0)
    xy, _ = _ring((0.1, 0.2), 0.03, 300, rng=rng, noise=0.0003)
    handle = np.column_stack([np.full(40, 0.145), np.linspace(0.19, 0.21, 40)])
    centre, r = circle(np.vstack([xy, handle]))
    assert np.linalg.norm(centre - (0.1, 0.2)) < 3e-4 and r == pytest.approx(0.03, abs=3e-4)
    plain, _ = circle(np.vstack([xy, handle]), trims=0)
    assert np.linalg.norm(plain - (0.1, 0.2)) > 1e-3  # the trimming is what removes the handle


@pytest.mark.parametrize(
    ("xy", "expected"),
    [
        ("square", ("box",)),  # fills its rectangle: no disc
        ("long", ("box",)),  # 3:1, no disc's top
        ("disc", ("box", "cylinder")),
        ("cut disc", ("box", "cylinder")),  # a partly hidden disc still may be one
        ("half disc", ("box",)),  # 2:1
    ],
)
def test_which_primitives_a_top_face_may_be(xy: str, expected: tuple) -> None:
    """A face that fills its rectangle, or is longer than 1.6:1, is no cylinder's top."""
    g = np.arange(-0.03, 0.03 + 1e-9, 0.002)
    xx, yy = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    faces = {
        "square": np.column_stack([xx, yy]),
        "long": np.column_stack([xx, yy / 3]),
        "disc": np.column_stack([xx, yy])[np.hypot(xx, yy) <= 0.03],
        "cut disc": np.column_stack([xx, yy])[(np.hypot(xx, yy) <= 0.03) & (yy >= -0.015)],
        "half disc": np.column_stack([xx, yy])[(np.hypot(xx, yy) <= 0.03) & (yy >= 0)],
    }
    assert kinds(faces[xy]) == expected


def test_a_box_template_lies_on_its_faces_with_outward_normals() -> None:
    """Seen from above, in front and left: only the top, front and left faces, points on them."""
    size = (0.06, 0.04, 0.05)
    pts, nrm = template("box", size, 0.005, view=np.array([0.2, -0.3, 0.5]))
    half = np.asarray(size) / 2
    assert np.all(np.abs(pts) <= half + 1e-12)
    on = np.abs(np.abs(pts) - half) < 1e-12  # which face planes each point lies on
    axis = np.argmax(np.abs(nrm), axis=1)
    assert np.all(on[np.arange(len(pts)), axis])  # on the face its normal points out of
    np.testing.assert_allclose(np.sign(pts[np.arange(len(pts)), axis]), nrm.sum(axis=1))
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert {tuple(n) for n in nrm} == {(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)}
    _, every = template("box", size, 0.005)
    assert len({tuple(n) for n in every}) == 6  # without a view, every face


def test_a_cylinder_template_lies_on_its_side_and_discs() -> None:
    """Side points at the radius with radial normals; disc points within it, normals along z."""
    pts, nrm = template("cylinder", (0.06, 0.06, 0.08), 0.004)
    side = nrm[:, 2] == 0
    np.testing.assert_allclose(np.hypot(pts[side, 0], pts[side, 1]), 0.03, atol=1e-12)
    np.testing.assert_allclose(nrm[side, :2], pts[side, :2] / 0.03, atol=1e-12)
    assert np.all(np.abs(pts[side, 2]) <= 0.04 + 1e-12)
    disc = ~side
    assert np.all(np.hypot(pts[disc, 0], pts[disc, 1]) <= 0.03 + 1e-12)
    np.testing.assert_allclose(np.abs(pts[disc, 2]), 0.04)
    np.testing.assert_allclose(nrm[disc, 2], np.sign(pts[disc, 2]))
    assert {1.0, -1.0} <= set(nrm[disc, 2])


@pytest.mark.parametrize("kind", ["box", "cylinder"])
def test_a_large_template_is_sampled_coarser_not_larger(kind: str) -> None:
    """A 40 cm primitive at 3 mm spacing would hold tens of thousands of points: about 1000."""
    pts, nrm = template(kind, (0.4, 0.4, 0.3), 0.003)
    assert 0.5 * MAX_TEMPLATE_POINTS < len(pts) <= 1.3 * MAX_TEMPLATE_POINTS
    # the spacing spreads MAX_TEMPLATE_POINTS over the true surface area (side rows' heights)
    area = 2 * (0.16 + 0.12 + 0.12) if kind == "box" else math.pi * 0.4 * 0.3 + 2 * math.pi * 0.04
    rows = np.unique(np.round(pts[nrm[:, 2] == 0, 2], 9))
    assert np.diff(rows).max() == pytest.approx(math.sqrt(area / MAX_TEMPLATE_POINTS), rel=1e-6)
    small, _ = template(kind, (0.03, 0.03, 0.03))  # 3 mm by default
    spacing = np.sort(np.linalg.norm(small[1:] - small[:-1], axis=1))[len(small) // 2]
    assert spacing == pytest.approx(0.003, rel=0.05)  # small ones keep the asked spacing


def _can(centre, r, h, camera, step=0.002):
    """The visible side (facing ``camera``) and top of an upright can standing on the table."""
    a = np.arange(0, 2 * np.pi, step / r)
    z = np.arange(TABLE_Z + step, TABLE_Z + h, step)
    aa, zz = (v.ravel() for v in np.meshgrid(a, z, indexing="ij"))
    side = np.column_stack([centre[0] + r * np.cos(aa), centre[1] + r * np.sin(aa), zz])
    side_n = np.column_stack([np.cos(aa), np.sin(aa), np.zeros(len(aa))])
    seen = np.sum(side_n * (camera - side), axis=1) > 0
    g = np.arange(-r, r + 1e-9, step)
    xx, yy = (v.ravel() for v in np.meshgrid(g, g, indexing="ij"))
    keep = np.hypot(xx, yy) <= r
    top = np.column_stack(
        [xx[keep] + centre[0], yy[keep] + centre[1], np.full(keep.sum(), TABLE_Z + h)]
    )
    top_n = np.tile([0.0, 0.0, 1.0], (len(top), 1))
    return np.vstack([side[seen], top]), np.vstack([side_n[seen], top_n])


def test_a_can_is_fitted_as_a_cylinder_from_its_side() -> None:
    """Its top face looks 4 mm small (a recessed lid): the side's circle gives the true radius.

    Of the box and the cylinder tried from the footprint, the cylinder fits better.
    """
    camera = np.array([0.1, -0.1, 0.45])
    centre, r, h = np.array([0.42, 0.1]), 0.033, 0.1
    pts, nrm = _can(centre, r, h, camera)
    footprints = {
        "box": (centre + 0.002, 0.0, (2 * r - 0.008, 2 * r - 0.008)),
        "cylinder": (centre + 0.002, 0.0, (2 * r - 0.008, 2 * r - 0.008)),
    }
    f = best(pcd(pts, nrm), footprints, TABLE_Z + h, TABLE_Z, camera, 0.5)
    assert f.kind == "cylinder" and f.confidence > 0.8
    assert np.linalg.norm(f.center[:2] - centre) < 5e-4
    assert f.size[0] == f.size[1] == pytest.approx(2 * r, abs=1e-3)
    assert f.center[2] == pytest.approx(TABLE_Z + h / 2) and f.size[2] == pytest.approx(h)
    side = _side_circle(pcd(pts, nrm), TABLE_Z, TABLE_Z + h, centre, r - 0.004)
    assert side is not None and side[1] == pytest.approx(r, abs=3e-4)
    assert _side_circle(pcd(pts, nrm), TABLE_Z, TABLE_Z + h, centre, 2 * r) is None  # too small


def test_points_nothing_locks_onto_give_the_initial_box_flagged() -> None:
    """Points far from every template: the footprint's box, confidence 0, residual NaN."""
    rng = np.random.default_rng(3)
    pts = rng.uniform((0.6, 0.3, TABLE_Z), (0.7, 0.4, TABLE_Z + 0.05), (500, 3))
    footprints = {"box": (np.array([0.3, 0.0]), 0.2, (0.05, 0.04))}
    f = best(
        pcd(pts, np.tile([0, 0, 1.0], (500, 1))),
        footprints,
        TABLE_Z + 0.04,
        TABLE_Z,
        np.zeros(3),
        0.5,
    )
    assert f.kind == "box" and f.confidence == 0.0 and math.isnan(f.residual)
    np.testing.assert_allclose(f.center, (0.3, 0.0, TABLE_Z + 0.02))
    assert f.yaw == 0.2 and f.size == pytest.approx((0.05, 0.04, 0.04)) and f.points == 500


def test_an_open_mug_gets_its_footprint_from_its_rim() -> None:
    """A mug's rim (the top 5 mm) gives the circle; the box footprint is all its points' box."""
    rng = np.random.default_rng(4)
    rim_xy, _ = _ring((0.3, 0.05), 0.04, 120)
    rim = np.column_stack([rim_xy, np.full(120, TABLE_Z + 0.09) + rng.uniform(-0.004, 0, 120)])
    wall_xy, _ = _ring((0.3, 0.05), 0.04, 60)
    wall = np.column_stack([wall_xy, np.full(60, TABLE_Z + 0.04)])
    handle = np.array([[0.355, 0.05, TABLE_Z + 0.05], [0.355, 0.052, TABLE_Z + 0.06]])
    fp = open_footprints(np.vstack([rim, wall, handle]), TABLE_Z + 0.09)
    centre, yaw, (d1, d2) = fp["cylinder"]
    assert np.linalg.norm(centre - (0.3, 0.05)) < 1e-4 and d1 == d2 == pytest.approx(0.08, abs=2e-4)
    # the box's: the least rectangle holding every point, the handle's too
    box_centre, box_yaw, box_size = fp["box"]
    all_xy = np.vstack([rim, wall, handle])[:, :2]
    c, s = math.cos(box_yaw), math.sin(box_yaw)
    local = (all_xy - box_centre) @ np.array([[c, -s], [s, c]])
    assert np.all(np.abs(local) <= np.asarray(box_size) / 2 + 1e-6)
    span = all_xy.max(axis=0) - all_xy.min(axis=0)
    assert box_size[0] * box_size[1] <= span[0] * span[1] + 1e-9 and yaw == 0.0


def test_a_face_over_the_visible_table_floats() -> None:
    """The table (or a top 1 cm lower) seen inside a face's outline: the face hovers.

    Seen only within the outline's 5 mm margin, or fewer than 10 points of it: it stands.
    """
    from perception.objects import _floats

    g = np.arange(-0.03, 0.03 + 1e-9, 0.002)
    face = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2) + (0.4, 0.1)
    t = np.linspace(-0.028, 0.028, 100)
    edge = np.full(100, 0.028)
    ring = np.vstack([np.column_stack(v) for v in ((t, edge), (t, -edge), (edge, t), (-edge, t))])
    ring += (0.4, 0.1)  # the table seen at the face's rim, 2 mm inside its edges
    assert not _floats(face, -0.05, ring, [])  # the table just around it
    under = face[np.hypot(*(face - (0.4, 0.1)).T) < 0.01]  # the table seen through it
    assert _floats(face, -0.05, np.vstack([ring, under]), [])
    assert not _floats(face, -0.05, np.vstack([ring, under[:9]]), [])  # 9 points: noise
    assert _floats(face, -0.05, ring, [(under, -0.07)])  # a top 2 cm lower shows through
    assert not _floats(face, -0.05, ring, [(under, -0.055)])  # 5 mm lower: the same object


def test_templates_reach_the_edges_and_round_the_whole_side() -> None:
    """A box's faces run edge to edge; a cylinder's side goes round once, base to top.

    Its discs reach the radius.
    """
    size = (0.06, 0.04, 0.05)
    pts, _ = template("box", size, 0.005)
    np.testing.assert_allclose(pts.min(axis=0), -np.asarray(size) / 2, atol=1e-12)
    np.testing.assert_allclose(pts.max(axis=0), np.asarray(size) / 2, atol=1e-12)
    pts, nrm = template("cylinder", (0.03, 0.03, 0.04), 0.004)  # small: not coarsened
    side = nrm[:, 2] == 0
    row = side & (pts[:, 2] == pts[0, 2])
    a = np.sort(np.arctan2(pts[row, 1], pts[row, 0]))
    gaps = np.diff(np.concatenate([a, [a[0] + 2 * math.pi]]))
    assert gaps.max() <= 0.004 / 0.015 + 1e-9 and gaps.min() > 0.5 * 0.004 / 0.015  # once round
    assert pts[side, 2].min() == pytest.approx(-0.02) and pts[side, 2].max() == pytest.approx(0.02)
    disc = ~side
    assert 0.015 - 0.004 < np.hypot(pts[disc, 0], pts[disc, 1]).max() <= 0.015 + 1e-12


def test_a_face_the_camera_is_behind_is_left_out() -> None:
    """A camera level with the box's x slab (x = 25 mm of 30) sees neither x face."""
    _, nrm = template("box", (0.06, 0.04, 0.05), 0.005, view=np.array([0.025, -0.3, 0.5]))
    assert {tuple(n) for n in nrm} == {(0.0, 0.0, 1.0), (0.0, -1.0, 0.0)}
    pts, nrm = template("box", (0.06, 0.04, 0.05), 0.005, view=np.zeros(3))  # from inside
    assert pts.shape == (0, 3) and nrm.shape == (0, 3)


def test_a_disc_footprint_is_centred_with_its_radius_and_no_yaw() -> None:
    """A 30 mm disc's points away from the origin: its centre, radius plus the rim, yaw 0."""
    g = np.arange(-0.03, 0.03 + 1e-9, 0.001)
    xx, yy = (v.ravel() for v in np.meshgrid(g, g, indexing="ij"))
    disc = np.column_stack([xx, yy])[np.hypot(xx, yy) <= 0.03] + (0.4, 0.1)
    centre, yaw, (d1, d2) = moments(disc, "cylinder", 0.002)
    np.testing.assert_allclose(centre, (0.4, 0.1), atol=1e-4)
    assert yaw == 0.0 and d1 == d2 == pytest.approx(2 * (0.03 + 0.002), abs=2e-4)


def test_a_circle_through_scattered_points_is_still_a_circle() -> None:
    """Points 10 mm off a 40 mm ring, fewer than 3 within 3 mm of any fit: the first fit stays."""
    rng = np.random.default_rng(8)
    xy, _ = _ring((0.2, 0.1), 0.04, 30, rng=rng, noise=0.01)
    centre, r = circle(xy)
    assert np.linalg.norm(centre - (0.2, 0.1)) < 0.01 and r == pytest.approx(0.04, abs=0.01)


def _mug(centre, r_out, r_in, h, camera, step=0.002):
    """A mug's visible outer wall, inner wall and floor, with their normals."""
    out_pts, out_n = _can(centre, r_out, h, camera, step)
    walls = out_n[:, 2] == 0
    a = np.arange(0, 2 * np.pi, step / r_in)
    z = np.arange(TABLE_Z + 0.01, TABLE_Z + h, step)
    aa, zz = (v.ravel() for v in np.meshgrid(a, z, indexing="ij"))
    inner = np.column_stack([centre[0] + r_in * np.cos(aa), centre[1] + r_in * np.sin(aa), zz])
    inner_n = -np.column_stack([np.cos(aa), np.sin(aa), np.zeros(len(aa))])  # towards the axis
    seen = np.sum(inner_n * (camera - inner), axis=1) > 0
    g = np.arange(-r_in, r_in, step)
    xx, yy = (v.ravel() for v in np.meshgrid(g, g, indexing="ij"))
    keep = np.hypot(xx, yy) < r_in
    floor = np.column_stack(
        [xx[keep] + centre[0], yy[keep] + centre[1], np.full(keep.sum(), TABLE_Z + 0.012)]
    )
    pts = np.vstack([out_pts[walls], inner[seen], floor])
    nrm = np.vstack([out_n[walls], inner_n[seen], np.tile([0.0, 0.0, 1.0], (len(floor), 1))])
    return pts, nrm


def test_a_mugs_side_circle_is_its_outer_wall() -> None:
    """Its inner wall faces the axis and its floor faces up: neither is the outside's circle.

    Too large a circle (more than 1.5 times the one expected) is no side circle either.
    """
    camera = np.array([0.2, -0.2, 0.4])
    centre = np.array([0.4, 0.1])
    pts, nrm = _mug(centre, 0.04, 0.035, 0.09, camera)
    side = _side_circle(pcd(pts, nrm), TABLE_Z, TABLE_Z + 0.09, centre + 0.003, 0.035)
    assert side is not None and np.linalg.norm(side[0] - centre) < 3e-4
    assert side[1] == pytest.approx(0.04, abs=3e-4)
    assert _side_circle(pcd(pts, nrm), TABLE_Z, TABLE_Z + 0.09, centre, 0.02) is None


def test_of_two_fits_that_both_lock_on_the_closer_one_wins() -> None:
    """Seen from straight above, a can's top disc also holds a box template (fitness 0.9).

    Both converge; the cylinder wins by its residual, and the fit counts the can's points.
    """
    centre, r, h = np.array([0.42, 0.1]), 0.033, 0.1
    camera = np.array([0.42, 0.1, 0.6])
    pts, nrm = _can(centre, r, h, camera)
    fp = (centre, 0.0, (2 * r, 2 * r))
    f = best(pcd(pts, nrm), {"box": fp, "cylinder": fp}, TABLE_Z + h, TABLE_Z, camera, 0.5)
    assert f.kind == "cylinder" and f.points == len(pts)


def test_a_tapered_mug_takes_its_footprint_from_the_rim_not_the_body() -> None:
    """A rim of 40 mm over a body narrowing to 30 mm: the rim's circle, not all points'.

    With fewer than 20 rim points, all the points' circle.
    """
    rim_xy, _ = _ring((0.3, 0.05), 0.04, 60)
    rim = np.column_stack([rim_xy, np.full(60, TABLE_Z + 0.09)])
    body = np.vstack(
        [
            np.column_stack([_ring((0.3, 0.05), r, 60)[0], np.full(60, TABLE_Z + z)])
            for r, z in ((0.03, 0.01), (0.033, 0.03), (0.036, 0.05), (0.038, 0.07))
        ]
    )
    centre, _, (d, _) = open_footprints(np.vstack([rim, body]), TABLE_Z + 0.09)["cylinder"]
    assert np.linalg.norm(centre - (0.3, 0.05)) < 1e-6 and d == pytest.approx(0.08, abs=1e-6)
    sparse = np.vstack([rim[::5], body[:60]])  # 12 rim points over a 30 mm ring
    _, _, (d, _) = open_footprints(sparse, TABLE_Z + 0.09)["cylinder"]
    all_d = 2 * circle(sparse[:, :2])[1]
    assert d == pytest.approx(all_d, abs=1e-9) and d < 0.075
