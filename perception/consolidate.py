"""One fit per physical thing: fits checked against the parts they stand for, overlaps removed.

Real objects are rarely one clean primitive, so the fits are checked against the connected parts
of the points seen from above (:func:`consolidate`): a part keeps its fits only when they
explain it, and otherwise becomes one conservative box. Touching objects come out of ICP
overlapping by its error, which :func:`separate` shrinks away (or merges, for stacked things).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .clusters import inside, part_of
from .geometry import rectangle, yaw_matrix
from .primitives import Fit

#: Fits of one part stay apart when together they hold this share of its points.
EXPLAINED = 0.85
TOUCH_TOLERANCE = 0.012  # an object's lowest points lie within this of the table [m]
STACKED = 0.004  # an object's base this far into the top it stands on is the fits' error [m]


def _box_around(xy: np.ndarray, base: float, top: float, points: int) -> Fit:
    """The upright box around ``xy`` from ``base`` to ``top``, not fitted (confidence 0)."""
    (cx, cy), (w, h), yaw = rectangle(xy)
    centre = np.array([cx, cy, (base + top) / 2])
    return Fit("box", centre, yaw, (w, h, top - base), float("nan"), 0.0, points, "envelope")


def obstacle(points: np.ndarray, table_z: float) -> Fit:
    """The upright box around ``points``, from the table to their top (confidence 0)."""
    return _box_around(points[:, :2], table_z, float(points[:, 2].max()), len(points))


def consolidate(
    fits: list[Fit],
    points: np.ndarray,
    pieces: np.ndarray,
    labels: np.ndarray,
    on_table: Callable[[np.ndarray], np.ndarray],
    table_z: float,
    min_fitness: float,
    min_points: int,
    margin: float = 0.005,
    refit: Callable[[np.ndarray], Fit | None] | None = None,
) -> list[Fit]:
    """One fit per physical thing: each connected footprint of the points above the table.

    A real object is rarely one clean primitive: a box's top breaks into patches where the
    depth drops out, an open bowl shows a floor and a rim, a toy has wings. Fits that share
    one connected part stay as they are only when every one of them converged and together
    they hold EXPLAINED of its points (touching boxes); otherwise the part becomes one
    conservative obstacle, the upright box around all its points, as does a part standing on
    the table that no fit claimed (a cable, a toy): pieces of it reach the table, and it lies
    within the table's edges. Other parts (the robot's hand and what it holds, the robot's
    body or a wall at the table's edge) and fits of no part are left as they are.

    Parts are connected in the table plane, not in space: seen from one side, the faces of
    one object are apart in depth wherever one hides another (a wing over a fuselage, the
    near and far wall of a bowl whose floor is as low as the table's noise), but from above
    they overlap (:func:`parts`).
    """
    reaching = pieces[points[:, 2] - table_z <= TOUCH_TOLERANCE]  # pieces on the table
    standing = np.isin(pieces, reaching) & (pieces >= 0)
    covers = [
        inside(points, f.center[:2], f.yaw, f.size[:2], margin)
        & (points[:, 2] <= f.center[2] + f.size[2] / 2 + margin)
        for f in fits
    ]
    owner = [part_of(labels[m]) for m in covers]
    out = [f for i, f in enumerate(fits) if owner[i] < 0]
    # Per part at once: how many points, how many on pieces reaching the table, within its edges.
    n, ok = labels.max(initial=-1) + 1, labels >= 0
    size = np.bincount(labels[ok], minlength=n)
    reach = np.bincount(labels[ok & standing], minlength=n)
    within_edges = np.bincount(labels[ok], on_table(points[ok]).astype(float), minlength=n)
    unclaimed = (reach >= min_points) & (within_edges >= 0.98 * size)
    for part in range(n):
        mine = [i for i in range(len(fits)) if owner[i] == part]
        if not mine and not unclaimed[part]:
            continue  # the robot's hand, or a body or a wall at the table's edge
        member = labels == part
        if mine and all(fits[i].confidence >= min_fitness for i in mine):
            covered = np.any([covers[i] for i in mine], axis=0)
            if covered[member].mean() >= EXPLAINED:
                out += [fits[i] for i in mine]
                continue
        whole = refit(member) if refit is not None else None
        out.append(whole if whole is not None else obstacle(points[member], table_z))
    return out


def _extents(f: Fit) -> tuple[float, float]:
    """A fit's footprint extents; a cylinder's square inscribed in its disc."""
    if f.kind == "cylinder":
        side = f.size[0] / math.sqrt(2)
        return side, side
    return f.size[0], f.size[1]


def _support(f: Fit, d: np.ndarray) -> float:
    """How far the footprint of ``f`` reaches from its centre along unit direction ``d``."""
    if f.kind == "cylinder":
        return f.size[0] / 2
    R = yaw_matrix(f.yaw)[:2, :2]
    return f.size[0] / 2 * abs(d @ R[:, 0]) + f.size[1] / 2 * abs(d @ R[:, 1])


def _shrink(f: Fit, d: np.ndarray, amount: float) -> Fit:
    if f.kind == "cylinder":
        r = f.size[0] / 2 - amount
        return f._replace(size=(2 * r, 2 * r, f.size[2]))
    R = yaw_matrix(f.yaw)[:2, :2]
    axis = 0 if abs(d @ R[:, 0]) >= abs(d @ R[:, 1]) else 1
    size = list(f.size)
    size[axis] -= 2 * amount
    return f._replace(size=tuple(size))


def _outline_xy(f: Fit) -> np.ndarray:
    """Points of a fit's footprint outline in the table plane (corners, or a 32-gon)."""
    if f.kind == "cylinder":
        a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        return f.center[:2] + f.size[0] / 2 * np.column_stack([np.cos(a), np.sin(a)])
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * np.asarray(f.size[:2]) / 2
    return f.center[:2] + corners @ yaw_matrix(f.yaw)[:2, :2].T


def _merge(a: Fit, b: Fit) -> Fit:
    """One box around two fits that overlap too deeply to be neighbours.

    They are stacked, or one object seen as two: the minimum-area rectangle of both
    footprints, from the lower base to the higher top. It was not fitted to points, so its
    confidence is 0.
    """
    base = min(a.center[2] - a.size[2] / 2, b.center[2] - b.size[2] / 2)
    top = max(a.center[2] + a.size[2] / 2, b.center[2] + b.size[2] / 2)
    return _box_around(np.vstack([_outline_xy(a), _outline_xy(b)]), base, top, a.points + b.points)


def _settle(a: Fit, b: Fit, clearance: float, keep: float) -> tuple[Fit, Fit] | Fit | None:
    """Two fits as neighbours (each shrunk by its half), as one box, or None: they do not touch.

    Footprints that overlap with one fit standing on the other (its base at the other's top,
    within ``clearance`` plus the fitting error STACKED) are a stack: left as they are when
    the upper one's centre lies over the lower one's footprint, one box when it overhangs the
    edge (it would topple in the twin's physics).
    """
    gap = b.center[:2] - a.center[:2]
    dist = float(np.linalg.norm(gap))
    d = gap / dist if dist > 1e-6 else np.array([1.0, 0.0])
    overlap = _support(a, d) + _support(b, -d) - dist
    if overlap <= -clearance:
        return None
    a_lo, a_hi = a.center[2] - a.size[2] / 2, a.center[2] + a.size[2] / 2
    b_lo, b_hi = b.center[2] - b.size[2] / 2, b.center[2] + b.size[2] / 2
    if min(a_hi - b_lo, b_hi - a_lo) <= clearance + STACKED:
        upper, lower = (a, b) if a_lo > b_lo else (b, a)
        over = inside(upper.center[None], lower.center[:2], lower.yaw, _extents(lower), 0.0)[0]
        return None if over else _merge(a, b)
    if dist <= 1e-6:  # one right inside the other: no line between them to part along
        return _merge(a, b)
    half = overlap / 2 + clearance
    shrunk = (_shrink(a, d, half), _shrink(b, -d, half))
    if any(min(np.divide(s.size, f.size)) < keep for s, f in zip(shrunk, (a, b), strict=True)):
        return _merge(a, b)
    return shrunk


def separate(fits: list[Fit], clearance: float = 0.0005, keep: float = 0.5) -> list[Fit]:
    """Shrink fitted footprints that overlap along the line between their centres.

    Touching objects come out of the fit overlapping by the fitting error (a few mm), which
    a simulator would read as interpenetration; each of the pair gives up half the overlap
    (plus ``clearance``) on its side facing the other. A pair that would have to give up more
    than ``1 - keep`` of an extent is not a pair of neighbours (objects stacked on each other,
    clutter): it becomes one enveloping box (:func:`_merge`), and the search starts again.
    """
    out = list(fits)
    i = 0
    while i < len(out):
        for j in range(i + 1, len(out)):
            settled = _settle(out[i], out[j], clearance, keep)
            if isinstance(settled, Fit):
                out[i] = settled
                del out[j]
                break
            if settled is not None:
                out[i], out[j] = settled
        else:
            i += 1
            continue
        i = 0  # a merged box may now overlap fits already passed
    return out
