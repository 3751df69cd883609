"""Pieces and parts of the points above the table, against how the blocks were laid out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.clusters import Neighbours, inside, part_of, parts, share


def _block(lo, hi, step=0.004) -> np.ndarray:
    g = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)


def _labelled(*blocks):
    points = np.vstack(blocks)
    truth = np.concatenate([np.full(len(b), k) for k, b in enumerate(blocks)])
    return points, truth


def _same_partition(labels: np.ndarray, groups: list[list[int]], truth: np.ndarray) -> None:
    """Blocks in one group share one label, different groups different ones."""
    ids = [{int(v) for v in labels[np.isin(truth, g)]} for g in groups]
    assert all(len(i) == 1 for i in ids), ids
    assert len(set.union(*ids)) == len(groups)


def test_a_wing_over_a_fuselage_is_one_part_a_held_box_is_another() -> None:
    """Pieces apart in depth but overlapping from above, heights within 3 cm: one thing.

    A fuselage on the table and a wing 12 mm over it (no point between) join; a box held 6 cm
    above the fuselage's footprint stays apart, as does a block 5 cm away on the table.
    """
    fuselage = _block((0.30, 0.00, 0.00), (0.40, 0.03, 0.03))
    wing = _block((0.33, -0.06, 0.042), (0.36, 0.09, 0.05))
    held = _block((0.30, 0.00, 0.11), (0.34, 0.03, 0.14))
    far = _block((0.45, 0.00, 0.00), (0.48, 0.03, 0.03))
    points, truth = _labelled(fuselage, wing, held, far)
    pieces, labels = parts(points, Neighbours(points, 0.0075), 0.01, 0.03)
    _same_partition(pieces, [[0], [1], [2], [3]], truth)  # four DBSCAN pieces
    _same_partition(labels, [[0, 1], [2], [3]], truth)


@pytest.mark.parametrize("across", [0.02, 0.006], ids=["wide", "one-cell-thin"])
@pytest.mark.parametrize("along", [0, 1], ids=["along-x", "along-y"])
def test_footprints_one_cell_apart_touch_two_cells_apart_do_not(across, along) -> None:
    """On a 1 cm grid, footprints in neighbouring cells join; an empty cell between, apart.

    Blocks one cell thin across the row they lie in touch only through that row's cells.
    """

    def block(start: float, end: float) -> np.ndarray:
        lo, hi = [0.0, 0.002, 0.0], [across, 0.002 + across, 0.02]
        lo[along], hi[along] = start, end
        return _block(lo, hi, step=0.002)

    a = block(0.000, 0.018)
    near_b = block(0.026, 0.04)  # cell 2, a ends in 1
    far_c = block(0.075, 0.09)  # cell 7
    points, truth = _labelled(a, near_b, far_c)
    pieces, labels = parts(points, Neighbours(points, 0.003), 0.01, 0.03)
    _same_partition(pieces, [[0], [1], [2]], truth)
    _same_partition(labels, [[0, 1], [2]], truth)


def test_lone_points_are_noise_and_no_points_are_no_parts() -> None:
    """Points with fewer than 3 neighbours (themselves counted) belong to no piece and no part.

    Three points within reach of each other are the smallest piece.
    """
    block = _block((0.0, 0.0, 0.0), (0.02, 0.02, 0.02))
    triple = np.array([[0.3, 0.3, 0.0], [0.302, 0.3, 0.0], [0.301, 0.302, 0.0]])
    stray = np.array([[0.2, 0.2, 0.0], [0.5, 0.5, 0.1]])
    points = np.vstack([block, triple, stray])
    pieces, labels = parts(points, Neighbours(points, 0.006), 0.01, 0.03)
    assert list(pieces[-2:]) == [-1, -1] and list(labels[-2:]) == [-1, -1]
    assert set(labels[:-5]) == {0} and set(labels[-5:-2]) == {1}
    empty = np.zeros((0, 3))
    p, lab = parts(empty, Neighbours(empty, 0.006), 0.01, 0.03)
    assert p.size == 0 and lab.size == 0


def test_the_part_most_points_belong_to() -> None:
    """The majority label, noise not counted; none at all: -1."""
    assert part_of(np.array([2, 2, 1, -1, -1, -1, 2])) == 2
    assert part_of(np.array([-1, -1])) == -1
    assert part_of(np.array([], dtype=int)) == -1


def test_share_counts_a_parts_points_inside_any_member() -> None:
    """Of a part's 4 points, 3 lie in one member or the other: 0.75; no members: 0."""
    part = np.array([True, True, True, True, False])
    members = [
        np.array([True, False, False, False, True]),
        np.array([False, True, True, False, True]),
    ]
    assert share(part, members) == 0.75
    assert share(part, []) == 0.0


def test_inside_a_turned_footprint_with_its_margin() -> None:
    """A 40 x 20 mm footprint turned 90 deg holds (0, 19 mm) and, with 2 mm margin, (11, 0)."""
    pts = np.array([[0.0, 0.019, 5.0], [0.011, 0.0, -1.0], [0.013, 0.0, 0.0], [0.0, 0.023, 0.0]])
    got = inside(pts, np.array([0.0, 0.0]), math.pi / 2, (0.04, 0.02), 0.0)
    assert list(got) == [True, False, False, False]
    grown = inside(pts, np.array([0.0, 0.0]), math.pi / 2, (0.04, 0.02), 0.002)
    assert list(grown) == [True, True, False, False]
    assert inside(pts + (1.0, 2.0, 0.0), np.array([1.0, 2.0]), math.pi / 2, (0.04, 0.02), 0.0)[0]


@pytest.mark.parametrize("min_points", [1, 3, 8])
def test_dbscan_of_an_empty_mask_is_empty(min_points: int) -> None:
    """No point selected: no labels (not an error)."""
    pts = _block((0, 0, 0), (0.02, 0.02, 0.02))
    assert Neighbours(pts, 0.005).dbscan(np.zeros(len(pts), dtype=bool), min_points).size == 0
