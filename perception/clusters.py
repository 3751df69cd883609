"""Clusters of the points above the table: DBSCAN over one neighbour search, and parts.

Points are clustered three times at one radius (top faces, pieces, what no fit claims), so the
pairs within it are found once (:class:`Neighbours`). Pieces whose footprints touch seen from
above form parts (:func:`parts`): one part is one physical thing, whatever hides what in depth.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .geometry import in_frame, within


class Neighbours:
    """The pairs of points within ``eps`` of each other, found once for every clustering.

    The objects stage clusters three subsets of the points above the table at one radius (top
    faces, pieces, what no fit claims): one KD-tree query (scipy) serves all three, where each
    of open3d's DBSCANs searched the neighbours anew (about a tenth of an HD frame's time).
    """

    def __init__(self, points: np.ndarray, eps: float) -> None:
        # unbalanced: the same pairs, from a tree built in 60 % of the time
        tree = cKDTree(points.reshape(-1, 3), balanced_tree=False, compact_nodes=False)
        pairs = tree.query_pairs(eps, output_type="ndarray")
        n = len(points)
        pairs = pairs[np.argsort(pairs[:, 0])]  # CSR's rows (a row's columns in any order)
        self.a, self.b, self.n = pairs[:, 0], pairs[:, 1], n

    def dbscan(self, mask: np.ndarray, min_points: int) -> np.ndarray:
        """DBSCAN labels (-1: noise) of the points ``mask`` selects, in their order.

        Numbered as open3d's ``cluster_dbscan`` numbers them (tested equal): a core point has
        ``min_points`` neighbours in the subset, itself included; connected core points form
        a cluster, numbered in the order of its first point; a border point joins the
        lowest-numbered cluster whose core it touches.
        """
        if not mask.any():
            return np.zeros(0, dtype=int)
        keep = mask[self.a] & mask[self.b]
        a, b, n = self.a[keep], self.b[keep], self.n
        core = mask & (np.bincount(a, minlength=n) + np.bincount(b, minlength=n) + 1 >= min_points)
        both = core[a] & core[b]
        rows = np.concatenate([[0], np.cumsum(np.bincount(a[both], minlength=n))])
        graph = csr_matrix((np.ones(both.sum(), np.int8), b[both], rows), shape=(n, n))
        comp = connected_components(graph, directed=False)[1]
        found, first = np.unique(comp[core], return_index=True)  # each cluster's first point
        rank = np.empty(len(comp), dtype=int)
        rank[found[np.argsort(first)]] = np.arange(len(found))
        labels = np.full(n, np.iinfo(np.int64).max)
        labels[core] = rank[comp[core]]
        for s, t in ((a, b), (b, a)):
            edge = core[s] & ~core[t]
            np.minimum.at(labels, t[edge], labels[s[edge]])
        labels[labels == np.iinfo(np.int64).max] = -1
        return labels[mask]


def parts(
    points: np.ndarray, near: Neighbours, cell: float, gap: float
) -> tuple[np.ndarray, np.ndarray]:
    """Piece and part labels (-1: noise) of the things that ``points`` form, seen from above.

    DBSCAN pieces (the neighbours ``near`` of ``points``) are joined when their footprints on
    a ``cell`` grid touch and their height ranges are less than ``gap`` apart: a wing over a
    fuselage joins, a box held well above the table by the robot stays apart.
    """
    pieces = near.dbscan(np.ones(len(points), dtype=bool), 3)
    n = pieces.max(initial=-1) + 1
    if n == 0:
        return pieces, pieces
    ok = pieces >= 0
    k = pieces[ok]
    ij = np.floor((points[ok, :2] - points[ok, :2].min(axis=0)) / cell).astype(int) + 1
    width = int(ij[:, 1].max()) + 2
    shape = (n, (int(ij[:, 0].max()) + 2) * width)
    pair = np.unique(k * shape[1] + ij[:, 0] * width + ij[:, 1])  # each piece's cells, once
    owner, cells = pair // shape[1], pair % shape[1]
    occupied = csr_matrix((np.ones(len(pair)), (owner, cells)), shape=shape)
    around = np.concatenate([cells + a * width + b for a in (-1, 0, 1) for b in (-1, 0, 1)])
    grown = csr_matrix((np.ones(len(around)), (np.tile(owner, 9), around)), shape=shape)
    touch = (grown @ occupied.T).tocoo()  # pieces in the same or a neighbouring cell
    a, b = touch.row, touch.col
    lo = np.full(n, np.inf)
    hi = np.full(n, -np.inf)
    np.minimum.at(lo, k, points[ok, 2])
    np.maximum.at(hi, k, points[ok, 2])
    joined = np.maximum(lo[a], lo[b]) - np.minimum(hi[a], hi[b]) < gap
    graph = coo_matrix((np.ones(joined.sum()), (a[joined], b[joined])), shape=(n, n))
    _, group = connected_components(graph, directed=False)
    return pieces, np.where(ok, group[np.maximum(pieces, 0)], -1)


def part_of(labels: np.ndarray) -> int:
    """The part most of these points belong to (-1: none)."""
    hit = labels[labels >= 0]
    return int(np.bincount(hit).argmax()) if hit.size else -1


def share(part: np.ndarray, members: list[np.ndarray]) -> float:
    """The fraction of a part's points inside any of ``members``."""
    return float(np.any(members, axis=0)[part].mean()) if members else 0.0


def inside(
    p: np.ndarray, centre: np.ndarray, yaw: float, extents: tuple[float, float], margin: float
) -> np.ndarray:
    """Which points lie inside a footprint grown by ``margin`` (any height)."""
    return within(np.abs(in_frame(p, centre, yaw)), 0.0, np.asarray(extents) / 2 + margin)
