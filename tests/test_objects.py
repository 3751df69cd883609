"""The objects stage on scanned shapes: what it finds, fits or boxes, against how they were made."""

from __future__ import annotations

import numpy as np
import pytest

import perception.objects as objects
from perception.objects import MAX_HEIGHT, fit_objects

from .test_perception import _box_surface, _open_cup

#: The table's height: off zero, as HIRO's is (about -0.12 m in WAIST), so a sign slip shows.
TABLE_Z = -0.12
CAMERA = np.array([0.0, -0.5, 0.6 + TABLE_Z])
FOCAL = 600.0


def _table(points: np.ndarray, half: float = 0.3) -> np.ndarray:
    """The table's points (at z = 0) the camera sees: none under what stands on it."""
    g = np.arange(-half, half + 1e-9, 0.004)
    table = np.column_stack([*(c.ravel() for c in np.meshgrid(g, g)), np.zeros(g.size**2)])
    low = points[points[:, 2] < 0.02, :2]
    lo, hi = low.min(axis=0) - 0.002, low.max(axis=0) + 0.002
    return table[~np.all((table[:, :2] > lo) & (table[:, :2] < hi), axis=1)]


def _fit(points: np.ndarray, monkeypatch, under: np.ndarray | None = None) -> tuple[list, list]:
    """fit_objects on a 0.6 m table, and the ICPs it ran (their footprints' kinds).

    ``points`` are built on a table at z = 0 and lowered to TABLE_Z; the fits come back
    raised to z = 0 again. The table is hidden under ``under`` (default: ``points``).
    """
    runs: list = []
    real = objects.best

    def counted(obj, footprints, *args):
        runs.append(tuple(footprints))
        return real(obj, footprints, *args)

    monkeypatch.setattr(objects, "best", counted)
    down = (0.0, 0.0, TABLE_Z)
    table = _table(points if under is None else under) + down
    fits = fit_objects(points + down, table, TABLE_Z, (0.0, 0.0), (0.6, 0.6), 0.0, CAMERA, FOCAL)
    return [f._replace(center=f.center - down) for f in fits], runs


def test_a_post_taller_than_the_ceiling_is_one_obstacle_up_to_it(monkeypatch) -> None:
    """A 40 cm post is cut at 35 cm: no template of the seen height fits it, so none is tried.

    It becomes the box around its points from the table to the cut, not a fitted primitive.
    """
    post = _box_surface((-0.02, -0.02, 0.0), (0.02, 0.02, 0.40))
    fits, runs = _fit(post, monkeypatch)
    assert runs == []
    (f,) = fits
    assert f.confidence == 0.0 and f.made == "envelope"
    assert f.center[2] - f.size[2] / 2 == pytest.approx(0.0)
    assert MAX_HEIGHT - 0.01 < f.center[2] + f.size[2] / 2 < MAX_HEIGHT
    assert sorted(f.size[:2]) == pytest.approx([0.04, 0.04], abs=2e-3)


def test_touching_boxes_are_found_apart_by_their_tops(monkeypatch) -> None:
    """A 50 mm and an 80 mm box side by side, touching: one connected cloud, two top faces.

    Each is found by its own top and fitted as a box within 3 mm of its size and 4 mm of its
    centre (the two fits, overlapping by ICP's error, are shrunk apart), by its top's ICP; a
    third box 15 cm away is fitted on its own.
    """
    low = _box_surface((-0.06, -0.02, 0.0), (0.0, 0.02, 0.05))
    tall = _box_surface((0.0, -0.025, 0.0), (0.05, 0.025, 0.08))
    low = low[low[:, 0] < -1e-9]  # the shared wall is hidden between them
    tall = tall[(tall[:, 0] > 1e-9) | (tall[:, 2] > 0.05) | (np.abs(tall[:, 1]) > 0.02)]
    far = _box_surface((-0.02, 0.13, 0.0), (0.02, 0.17, 0.03))
    fits, runs = _fit(np.concatenate([low, tall, far]), monkeypatch)
    assert len(fits) == 3 and all(f.kind == "box" and f.confidence > 0.5 for f in fits)
    assert all(f.made == "primitive" for f in fits)
    a, b = sorted((f for f in fits if f.center[1] < 0.1), key=lambda f: f.center[0])
    np.testing.assert_allclose(a.center, (-0.03, 0.0, 0.025), atol=4e-3)
    np.testing.assert_allclose(b.center, (0.025, 0.0, 0.04), atol=4e-3)
    assert sorted(a.size[:2]) == pytest.approx([0.04, 0.06], abs=3e-3)
    assert sorted(b.size[:2]) == pytest.approx([0.05, 0.05], abs=3e-3)
    assert (a.size[2], b.size[2]) == pytest.approx((0.05, 0.08), abs=1e-3)
    (c,) = (f for f in fits if f.center[1] > 0.1)
    np.testing.assert_allclose(c.center, (0.0, 0.15, 0.015), atol=3e-3)
    assert len(runs) == 3  # one ICP per top face


def test_a_hand_over_a_box_is_not_an_object(monkeypatch) -> None:
    """A box held 50 mm over a box on the table: the lower top shows inside the upper one's.

    The upper one floats (the robot's hand and what it holds): only the lower box is an object.
    """
    below = _box_surface((-0.03, -0.03, 0.0), (0.03, 0.03, 0.04))
    held = _box_surface((-0.02, -0.02, 0.09), (0.02, 0.02, 0.12))
    fits, _ = _fit(np.concatenate([below, held]), monkeypatch)
    (f,) = fits
    np.testing.assert_allclose(f.center, (0.0, 0.0, 0.02), atol=3e-3)
    assert f.size[2] == pytest.approx(0.04, abs=1e-3)


def test_the_table_area_holds_what_lies_within_its_edges_less_the_margin() -> None:
    """A 0.4 x 0.2 m table turned 90 deg at (0.5, 0.1): by default 1 cm inside its edges count."""
    from perception.objects import TableArea

    area = TableArea((0.5, 0.1), (0.4, 0.2), np.pi / 2, 0.0)
    xy = np.array([[0.5, 0.1 + 0.185], [0.5, 0.1 + 0.195], [0.5 + 0.085, 0.1], [0.5 + 0.095, 0.1]])
    assert list(area.holds(xy)) == [True, False, True, False]
    assert list(area.holds(xy, 0.0)) == [True, True, True, True]
    grid = np.zeros((2, 3, 3)) + (0.5, 0.1, 0.0)  # any leading shape, 3-D points too
    assert area.holds(grid).shape == (2, 3) and area.holds(grid).all()


def test_a_triangular_top_floats_only_over_what_shows_inside_it() -> None:
    """The table seen in the bounding box of a triangular face but outside it: it stands.

    Ten table points inside its outline (5 mm in from its edges) are enough to float it.
    """
    from perception.objects import _floats

    g = np.arange(0.0, 0.06 + 1e-9, 0.002)
    xx, yy = (v.ravel() for v in np.meshgrid(g, g, indexing="ij"))
    triangle = np.column_stack([xx, yy])[xx + yy <= 0.06]
    corner = np.column_stack([xx, yy])[(xx > 0.04) & (yy > 0.04)]  # in its box, not in it
    assert len(corner) >= 10 and not _floats(triangle, 0.05, corner, [])
    inside = np.column_stack([np.linspace(0.008, 0.02, 10), np.full(10, 0.01)])
    assert _floats(triangle, 0.05, inside, [])
    assert not _floats(triangle, 0.05, inside[:9], [])


def test_an_open_cup_is_fitted_after_a_floating_one_is_passed_over(monkeypatch) -> None:
    """Two cups without a flat top: the one held 6 cm up is passed over, the one standing fitted.

    The held cup's points come first, so it is the first cluster the second pass meets.
    """
    cam = CAMERA[:2]
    floating = _open_cup(np.array([-0.12, 0.0]), 0.03, 0.05, np.append(cam, 0.6)) + (0, 0, 0.06)
    cup = _open_cup(np.array([0.05, 0.02]), 0.04, 0.10, np.append(cam, 0.6))
    fits, runs = _fit(np.concatenate([floating, cup]), monkeypatch)
    (f,) = fits
    assert f.kind == "cylinder" and f.confidence > 0.5 and runs == [("cylinder", "box")]
    assert np.linalg.norm(f.center[:2] - (0.05, 0.02)) < 0.003
    assert f.size[0] / 2 == pytest.approx(0.04, abs=3e-3)
    assert f.size[2] == pytest.approx(0.10, abs=5e-3)


def _seen(points: np.ndarray) -> np.ndarray:
    """What CAMERA sees of an axis-aligned box's faces: its front (-y) face and a corner of its top.

    A 4 x 2 cm patch of the top at one front corner: a tall box seen from its side.
    """
    lo = points.min(axis=0)
    front = points[:, 1] <= lo[1] + 1e-9
    top = points[:, 2] >= points[:, 2].max() - 1e-9
    patch = top & (points[:, 1] <= lo[1] + 0.02) & (points[:, 0] <= lo[0] + 0.04)
    return points[(front & ~top) | patch]


def test_a_tall_box_seen_from_its_side_is_fitted_from_all_its_points(monkeypatch) -> None:
    """160 x 60 x 200 mm, its front face and a corner of its top: no top face explains it.

    Fitted from all its points it is a box, its width (160 mm), height (200 mm) and front
    face's position within 3 mm; without the whole-part fit it is an envelope.
    """
    whole = _box_surface((-0.08, 0.0, 0.0), (0.08, 0.06, 0.20))
    box = _seen(whole)
    fits, _ = _fit(box, monkeypatch, whole)
    (f,) = fits
    assert (f.made, f.kind) == ("primitive", "box")
    across = f.size[0] if abs(np.cos(f.yaw)) > 0.7 else f.size[1]
    deep = f.size[1] if abs(np.cos(f.yaw)) > 0.7 else f.size[0]
    assert across == pytest.approx(0.16, abs=3e-3)
    assert f.size[2] == pytest.approx(0.20, abs=3e-3)
    assert f.center[1] - deep / 2 == pytest.approx(0.0, abs=3e-3)  # its front face
    monkeypatch.setattr(objects, "WHOLE", 1.01)
    (g,) = _fit(box, monkeypatch, whole)[0]
    assert g.made == "envelope"
