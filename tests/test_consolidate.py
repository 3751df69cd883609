"""One fit per thing: overlaps shrunk or merged, parts kept, boxed or dropped, by hand geometry.

Every expected number here is worked out from the fits' own dimensions in the test, not read
back from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.consolidate import consolidate, separate
from perception.objects import TableArea
from perception.primitives import Fit

TABLE_Z = -0.12
CLEAR = 0.0005  # separate()'s clearance


def box(x, y, size, z0=TABLE_Z, yaw=0.0, confidence=0.9, points=100) -> Fit:
    return Fit("box", np.array([x, y, z0 + size[2] / 2]), yaw, size, 0.001, confidence, points)


def cylinder(x, y, r, h, z0=TABLE_Z, points=100) -> Fit:
    return Fit("cylinder", np.array([x, y, z0 + h / 2]), 0.0, (2 * r, 2 * r, h), 0.001, 0.9, points)


def test_fits_apart_are_left_exactly_as_they_are() -> None:
    """A gap wider than the clearance: nothing changes."""
    fits = [box(0.0, 0.0, (0.06, 0.04, 0.05)), cylinder(0.05, 0.0, 0.019, 0.05)]
    out = separate(fits)
    assert len(out) == 2
    for a, b in zip(out, fits, strict=True):
        assert a.size == b.size and np.array_equal(a.center, b.center) and a.yaw == b.yaw


def test_touching_boxes_each_give_up_half_the_overlap_and_the_clearance() -> None:
    """60 and 70 mm boxes 62 mm apart overlap 3 mm: each loses 2 x 2 mm along x, not y."""
    a, b = separate([box(0.0, 0.0, (0.06, 0.04, 0.05)), box(0.062, 0.0, (0.07, 0.05, 0.08))])
    half = 0.003 / 2 + CLEAR
    assert a.size == pytest.approx((0.06 - 2 * half, 0.04, 0.05), abs=1e-12)
    assert b.size == pytest.approx((0.07 - 2 * half, 0.05, 0.08), abs=1e-12)
    np.testing.assert_array_equal(a.center, (0.0, 0.0, TABLE_Z + 0.025))
    gap = 0.062 - a.size[0] / 2 - b.size[0] / 2
    assert gap == pytest.approx(2 * CLEAR, abs=1e-12)


def test_a_turned_box_and_a_cylinder_shrink_along_the_line_between_them() -> None:
    """A box turned 30 deg reaches 36 mm along x; with a 30 mm can 64 mm away they overlap.

    The box gives up its share on its x side (the one facing the can), the can on its radius.
    """
    yaw = math.pi / 6
    reach = 0.03 * math.cos(yaw) + 0.02 * math.sin(yaw)  # the box's half-extent along x
    overlap = reach + 0.03 - 0.064
    a, c = separate([box(0.0, 0.0, (0.06, 0.04, 0.05), yaw=yaw), cylinder(0.064, 0.0, 0.03, 0.05)])
    half = overlap / 2 + CLEAR
    assert a.size == pytest.approx((0.06 - 2 * half, 0.04, 0.05), abs=1e-12)
    assert c.size == pytest.approx((0.06 - 2 * half, 0.06 - 2 * half, 0.05), abs=1e-12)
    assert c.kind == "cylinder" and a.yaw == yaw
    along = a.size[0] / 2 * math.cos(yaw) + a.size[1] / 2 * math.sin(yaw)
    assert 0.064 - along - c.size[0] / 2 > 0  # apart now


def test_a_box_along_y_shrinks_its_y_side() -> None:
    """Neighbours along y: the y extent gives, the x extent stays."""
    a, b = separate([box(0.0, 0.0, (0.04, 0.06, 0.05)), box(0.0, -0.058, (0.04, 0.06, 0.05))])
    half = 0.002 / 2 + CLEAR
    assert a.size == pytest.approx((0.04, 0.06 - 2 * half, 0.05), abs=1e-12)
    assert b.size == pytest.approx((0.04, 0.06 - 2 * half, 0.05), abs=1e-12)


def test_fits_standing_on_each_other_stay_as_they_are() -> None:
    """A lid on a box, a can on a box 5 mm short of its edge: stacked, not overlapping.

    Each upper fit's base is the lower one's top and its centre lies over the lower one's
    footprint: the twin stands one on the other, and nothing changes.
    """
    base = box(0.0, 0.0, (0.10, 0.08, 0.05), points=300)
    lid = box(0.0, 0.0, (0.04, 0.04, 0.02), z0=TABLE_Z + 0.05)
    can = cylinder(0.045, 0.0, 0.02, 0.04, z0=TABLE_Z + 0.05)
    for upper in (lid, can):
        out = separate([base, upper])
        assert len(out) == 2 and out[0] is base and out[1] is upper


def test_stacked_fits_merge_into_the_box_around_both() -> None:
    """A can on a box, its centre 15 mm past the box's edge: one box from the table to its top.

    It would topple in the twin's physics. The footprint is the rectangle around both
    outlines (the can's reaches x = 85 mm), its confidence 0 (not fitted to points), its
    points both fits' points.
    """
    base = box(0.0, 0.0, (0.10, 0.08, 0.05), points=300)
    can = cylinder(0.065, 0.0, 0.02, 0.04, z0=TABLE_Z + 0.05, points=50)
    far = box(0.3, 0.0, (0.05, 0.05, 0.05))
    env, other = separate([base, can, far])
    assert env.kind == "box" and env.confidence == 0.0 and math.isnan(env.residual)
    assert env.points == 350
    lo, hi = TABLE_Z, TABLE_Z + 0.09
    assert env.center[2] == pytest.approx((lo + hi) / 2) and env.size[2] == pytest.approx(0.09)
    extents = sorted(env.size[:2])
    assert extents == pytest.approx([0.08, 0.135], abs=1e-4)
    np.testing.assert_allclose(env.center[:2], (0.0175, 0.0), atol=1e-4)
    assert other is far


def test_a_merge_is_checked_again_against_the_fits_before_it() -> None:
    """Merging two boxes, one sunk 20 mm into the other, makes a wider box overlapping a neighbour.

    The merged box shrinks.

    The envelope spans x -50..70 mm, the neighbour 60..160 mm: 10 mm overlap, 5.5 mm each.
    """
    a = box(0.0, 0.0, (0.1, 0.1, 0.05))
    b = box(0.11, 0.0, (0.1, 0.1, 0.05))
    top = box(0.02, 0.0, (0.1, 0.1, 0.03), z0=TABLE_Z + 0.03)
    env, nb = separate([a, b, top])
    half = 0.01 / 2 + CLEAR
    assert env.confidence == 0.0 and sorted(env.size[:2]) == pytest.approx(
        sorted([0.12 - 2 * half, 0.1]),
        abs=1e-6,  # minAreaRect works in float32
    )
    assert nb.size == pytest.approx((0.1 - 2 * half, 0.1, 0.05), abs=1e-6)


def _grid(x0, x1, y0, y1, z0, z1, step=0.005) -> np.ndarray:
    g = [np.arange(a, b + 1e-9, step) for a, b in ((x0, x1), (y0, y1), (z0, z1))]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)


AREA = TableArea((0.4, 0.1), (0.5, 0.8), 0.0, -0.12)


def _parts(*clouds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    points = np.vstack(clouds)
    labels = np.concatenate([np.full(len(c), k) for k, c in enumerate(clouds)])
    return points, labels


def test_each_part_keeps_its_fit_becomes_one_box_or_is_left_out() -> None:
    """Four parts: a fitted box, a poorly fitted thing, a cable nothing fitted, a held box.

    The fitted box stays as fitted; the poor fit and the cable each become the box around their
    points, from the table up; the held box (it does not reach the table) gives nothing.
    """
    z = TABLE_Z
    fitted = _grid(0.30, 0.36, 0.00, 0.04, z + 0.005, z + 0.05)
    poor = _grid(0.45, 0.55, 0.20, 0.26, z + 0.005, z + 0.03)
    cable = _grid(0.30, 0.50, -0.15, -0.14, z + 0.002, z + 0.01)
    held = _grid(0.50, 0.55, -0.05, 0.0, z + 0.20, z + 0.25)
    points, labels = _parts(fitted, poor, cable, held)
    fits = [box(0.33, 0.02, (0.06, 0.04, 0.05)), box(0.50, 0.23, (0.1, 0.06, 0.03), confidence=0.2)]
    out = consolidate(fits, points, labels, labels, AREA.holds, z, 0.5, 10)
    assert out[0] is fits[0] and len(out) == 3
    for got, cloud in zip(out[1:], (poor, cable), strict=True):
        lo, hi = cloud.min(axis=0), cloud.max(axis=0)
        assert got.kind == "box" and got.confidence == 0.0 and got.points == len(cloud)
        assert sorted(got.size[:2]) == pytest.approx(sorted(hi[:2] - lo[:2]), abs=1e-6)
        np.testing.assert_allclose(got.center[:2], (lo[:2] + hi[:2]) / 2, atol=1e-6)
        assert got.center[2] - got.size[2] / 2 == pytest.approx(z)
        assert got.center[2] + got.size[2] / 2 == pytest.approx(hi[2])


def test_a_part_its_fits_do_not_explain_becomes_one_box() -> None:
    """Two converged fits that hold under 85 % of their part's points: one box around it all."""
    z = TABLE_Z
    part = _grid(0.30, 0.50, 0.00, 0.04, z + 0.005, z + 0.04)
    points, labels = _parts(part)
    fits = [box(0.32, 0.02, (0.04, 0.04, 0.035)), box(0.48, 0.02, (0.04, 0.04, 0.035))]
    out = consolidate(fits, points, labels, labels, AREA.holds, z, 0.5, 10)
    assert len(out) == 1 and out[0].confidence == 0.0
    assert sorted(out[0].size[:2]) == pytest.approx([0.04, 0.2], abs=1e-6)
    explained = [box(0.35, 0.02, (0.1, 0.04, 0.035)), box(0.45, 0.02, (0.1, 0.04, 0.035))]
    kept = consolidate(explained, points, labels, labels, AREA.holds, z, 0.5, 10)
    assert kept == explained  # together they hold it: touching boxes stay two


def test_parts_at_the_table_edge_or_of_no_fit_stay_out_and_fits_of_no_part_stay() -> None:
    """A wall beyond the table's edge gives nothing; a fit over no point is left as it is."""
    z = TABLE_Z
    wall = _grid(0.60, 0.70, -0.1, 0.3, z + 0.002, z + 0.3, step=0.01)  # past x = 0.65
    points, labels = _parts(wall)
    lonely = box(0.2, 0.4, (0.03, 0.03, 0.03))
    out = consolidate([lonely], points, labels, labels, AREA.holds, z, 0.5, 10)
    assert out == [lonely]


def test_each_overlapping_pair_is_found_after_a_fit_that_touches_nothing() -> None:
    """A lone box first, then two boxes overlapping 2 mm: the pair is still separated."""
    lone = box(-0.3, 0.0, (0.04, 0.04, 0.05))
    a, b = box(0.0, 0.0, (0.06, 0.04, 0.05)), box(0.058, 0.0, (0.06, 0.04, 0.05))
    out = separate([lone, a, b])
    assert out[0] is lone and len(out) == 3
    half = 0.002 / 2 + CLEAR
    assert [f.size[0] for f in out[1:]] == pytest.approx([0.06 - 2 * half] * 2, abs=1e-12)


def test_fits_closer_than_the_clearance_end_twice_the_clearance_apart() -> None:
    """Overlapping by 0.3 mm, less than the 0.5 mm clearance: they still part, to 1 mm."""
    a, b = separate([box(0.0, 0.0, (0.06, 0.04, 0.05)), box(0.0597, 0.0, (0.06, 0.04, 0.05))])
    assert 0.0597 - a.size[0] / 2 - b.size[0] / 2 == pytest.approx(2 * CLEAR, abs=1e-12)


def test_a_can_and_a_box_meeting_on_the_diagonal_give_up_along_it() -> None:
    """A 30 mm can and a 40 mm box turned 45 deg, 48 mm apart on the diagonal: 2 mm overlap.

    The can reaches its radius along any direction (30 mm), the turned box half its side
    (20 mm): each gives up 1.5 mm, and they end 1 mm apart.
    """
    u = np.array([1.0, 1.0]) / math.sqrt(2)
    x, y = 0.048 * u
    c, b = separate(
        [cylinder(0.0, 0.0, 0.03, 0.05), box(x, y, (0.04, 0.04, 0.05), yaw=math.pi / 4)]
    )
    half = 0.002 / 2 + CLEAR
    assert c.size[0] / 2 == pytest.approx(0.03 - half, abs=1e-12)
    assert b.size[:2] == pytest.approx((0.04 - 2 * half, 0.04), abs=1e-12)


@pytest.mark.parametrize("lower_first", [True, False])
def test_a_merge_runs_from_the_lower_base_to_the_higher_top(lower_first) -> None:
    """A 30 mm box sunk 10 mm into a 50 mm one, either order: one box from the table to 70 mm."""
    lower = box(0.0, 0.0, (0.08, 0.08, 0.05))
    upper = box(0.01, 0.0, (0.08, 0.06, 0.03), z0=TABLE_Z + 0.04)
    (env,) = separate([lower, upper] if lower_first else [upper, lower])
    assert env.center[2] - env.size[2] / 2 == pytest.approx(TABLE_Z, abs=1e-12)
    assert env.center[2] + env.size[2] / 2 == pytest.approx(TABLE_Z + 0.07, abs=1e-12)


def test_a_merge_with_a_can_follows_its_round_outline() -> None:
    """A 60 mm can under a 200 x 60 mm plank along the diagonal, 20 mm of it past the plank's end.

    The envelope is the band of the plank, 60 mm wide: the can's outline is its circle, and a
    square of its diameter would stick 12 mm out of the band. It holds the whole circle.
    """
    u = np.array([1.0, 1.0]) / math.sqrt(2)
    x, y = 0.09 * u
    can = cylinder(0.0, 0.0, 0.03, 0.04)
    plank = box(x, y, (0.2, 0.06, 0.02), z0=TABLE_Z + 0.04, yaw=math.pi / 4)
    (env,) = separate([can, plank])
    width, length = sorted(env.size[:2])
    assert width == pytest.approx(0.06, abs=5e-4)
    a = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    rim = 0.03 * np.column_stack([np.cos(a), np.sin(a)])
    local = (rim - env.center[:2]) @ np.array(
        [[math.cos(env.yaw), -math.sin(env.yaw)], [math.sin(env.yaw), math.cos(env.yaw)]]
    )
    assert np.all(np.abs(local) <= np.array(env.size[:2]) / 2 + 1e-4)


def test_two_explained_parts_keep_both_their_fits() -> None:
    """Two boxes apart, each fitted: both fits stay, the first as well as the last."""
    z = TABLE_Z
    first = _grid(0.30, 0.36, 0.00, 0.04, z + 0.005, z + 0.05)
    second = _grid(0.45, 0.51, 0.20, 0.24, z + 0.005, z + 0.05)
    points, labels = _parts(first, second)
    fits = [box(0.33, 0.02, (0.06, 0.04, 0.05)), box(0.48, 0.22, (0.06, 0.04, 0.05))]
    assert consolidate(fits, points, labels, labels, AREA.holds, z, 0.5, 10) == fits


def test_the_only_thing_on_the_table_unfitted_becomes_an_obstacle() -> None:
    """One part, piece 0, that no fit claims: the box around it, from the table up."""
    z = TABLE_Z
    toy = _grid(0.30, 0.40, 0.00, 0.05, z + 0.002, z + 0.03)
    points, labels = _parts(toy)
    (got,) = consolidate([], points, labels, labels, AREA.holds, z, 0.5, 10)
    assert got.confidence == 0.0 and got.points == len(toy)
    assert got.center[2] + got.size[2] / 2 == pytest.approx(toy[:, 2].max())


def test_a_fit_lower_than_its_part_does_not_explain_what_stands_above_it() -> None:
    """A box fitted 40 mm tall on a part that reaches 80 mm: the part becomes one 80 mm box."""
    z = TABLE_Z
    part = _grid(0.30, 0.36, 0.00, 0.04, z + 0.005, z + 0.08)
    points, labels = _parts(part)
    short = box(0.33, 0.02, (0.06, 0.04, 0.04))
    (got,) = consolidate([short], points, labels, labels, AREA.holds, z, 0.5, 10)
    assert got.confidence == 0.0
    assert got.center[2] + got.size[2] / 2 == pytest.approx(z + 0.08)


def test_a_fit_centred_right_over_another_merges_with_it() -> None:
    """A lid fitted over a box's centre, sunk 10 mm into it: no line to part along, one box."""
    base = box(0.1, 0.05, (0.08, 0.06, 0.04), points=200)
    lid = box(0.1, 0.05, (0.04, 0.04, 0.02), z0=TABLE_Z + 0.03, points=30)
    (env,) = separate([base, lid])
    assert env.confidence == 0.0 and env.points == 230
    np.testing.assert_allclose(env.center, (0.1, 0.05, TABLE_Z + 0.025), atol=1e-6)
    assert sorted(env.size[:2]) == pytest.approx([0.06, 0.08], abs=1e-6)
    assert env.size[2] == pytest.approx(0.05)
