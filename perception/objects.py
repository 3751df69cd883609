"""Objects on the table: each one's points found by its top face, then fitted with a primitive.

Objects stand on the table, so each is found by its top face: points well above the table
whose normals point up are clustered (DBSCAN, :mod:`.clusters`), which keeps touching objects
apart as long as their tops differ. The top face gives the footprint and the height; every
point inside the dilated footprint then belongs to the object, and a box or cylinder template
is registered to them (:mod:`.primitives`).

Objects without a flat top (an open mug, a bowl) are found in a second pass: the points above
the table that no fitted object claims are clustered, and a cluster that stands on the table is
fitted the same way, its footprint from the circle through its rim or from the rectangle
around its points. The fits are finally checked against the things they stand for
(:mod:`.consolidate`).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
import open3d as o3d
from matplotlib.path import Path

from .clusters import Neighbours, inside, part_of, parts, share
from .consolidate import EXPLAINED, TOUCH_TOLERANCE, consolidate, obstacle
from .geometry import in_frame, within
from .primitives import Fit, best, circle, kinds, moments, open_footprints, pcd

TOP_NORMAL_Z = 0.9  # |n_z| above which a point belongs to an upward face
MIN_HEIGHT = 0.008  # tops lower than this above the table are not objects [m]
MAX_HEIGHT = 0.35  # [m]
CEILING = 0.01  # a cluster this close to MAX_HEIGHT is cut off by it [m]
PART_CELL = 0.01  # grid of the footprints that join pieces into parts [m]
PART_GAP = 0.03  # pieces whose heights are further apart stay apart [m]
STACK_GAP = 0.004  # a stacked object's points start this far above the top it stands on [m]
SURROUNDS = 170.0  # the angle a lower top wraps round a face it carries [deg]
ARC, CONCENTRIC = 90.0, 0.015  # a lower ring's least seen arc [deg], its centre's offset [m]
#: One template fitted to a whole part stands for it when it holds this share of its points
#: (more than EXPLAINED, which several fits of touching objects share between them).
WHOLE = 0.9


class TableArea(NamedTuple):
    """The table's rectangle in the table plane: what lies inside it stands on the table."""

    center: tuple[float, float]  # x, y [m]
    size: tuple[float, float]  # extents [m]
    yaw: float  # [rad]
    z: float  # the top's height [m]

    def holds(self, xy: np.ndarray, margin: float = -0.01) -> np.ndarray:
        """Which of ``xy`` (..., 2 or 3) lie inside the table grown by ``margin`` [m]."""
        xy = np.asarray(xy)
        local = np.abs(in_frame(xy, self.center, self.yaw))
        half = np.asarray(self.size) / 2
        return within(local, 0.0, half + margin).reshape(xy.shape[:-1])


class TopFace(NamedTuple):
    """A top face standing on the table, and the points of the object under it."""

    points: np.ndarray  # (K, 3) the face's points [m]
    z: float  # its height [m]
    rim: float  # the depth-edge band a sensor drops around it [m]
    member: np.ndarray  # (N,) which points of the cloud lie under it
    base: float  # what it stands on: the table's height, or the top of the object under it [m]
    disc: tuple[np.ndarray, float] | None = None  # a carrier's ring: its centre, radius [m]


def _shrunk_hull(xy: np.ndarray, margin: float) -> Path:
    """The convex hull of ``xy`` with every vertex pulled ``margin`` towards the centre."""
    hull = cv2.convexHull(xy.astype(np.float32)).reshape(-1, 2).astype(float)
    c = hull.mean(axis=0)
    v = hull - c
    r = np.linalg.norm(v, axis=1, keepdims=True)
    return Path(c + v * np.maximum(0.0, 1.0 - margin / np.maximum(r, 1e-9)))


def _floats(
    top_xy: np.ndarray,
    top_z: float,
    table_xy: np.ndarray,
    lower_tops: list[tuple[np.ndarray, float]],
) -> bool:
    """Whether the table or a lower top face shows inside this top face's outline.

    Under an object standing on the table nothing is visible; under a floating thing (the
    robot's hand) the camera sees the table or the object it hovers over.
    """
    outline = _shrunk_hull(top_xy, 0.005)
    lo, hi = outline.vertices.min(axis=0), outline.vertices.max(axis=0)

    def shows(xy: np.ndarray) -> bool:  # the bounding box first: the table has many points
        near = xy[within(xy, lo, hi)]
        return len(near) >= 10 and outline.contains_points(near).sum() >= 10

    return shows(table_xy) or any(z < top_z - 0.01 and shows(xy) for xy, z in lower_tops)


def fit_objects(
    points: np.ndarray,
    table_points: np.ndarray,
    table_z: float,
    table_center: tuple[float, float],
    table_size: tuple[float, float],
    table_yaw: float,
    camera: np.ndarray,
    focal: float,
    sample_angle: float = 0.0,
    voxel: float = 0.003,
    min_top_points: int = 40,
    min_fitness: float = 0.5,
    rim_pixels: float = 1.0,
    min_open_points: int = 150,
) -> list[Fit]:
    """Find and fit every object standing on the table.

    Args:
        points: (N, 3) points in WAIST without the table's inliers [m].
        table_points: (M, 3) the table's inliers in WAIST [m].
        table_z: the table top's height [m].
        table_center: x, y of the table's centre [m].
        table_size: its extents [m].
        table_yaw: its rotation about z [rad].
        camera: the camera's position in WAIST [m] (which faces it sees).
        focal: the camera's focal length [px], for the size of a pixel on an object.
        sample_angle: the angle between neighbouring samples of the cloud (stride / focal)
            [rad]: the voxel grows to the samples' spacing on the objects.
        voxel: finest downsampling voxel [m].
        min_top_points: smaller top-face clusters are noise (at ``voxel``; at a coarser
            voxel the same area holds fewer points, and so do the other point counts).
        min_fitness: a template matching fewer of its points than this did not converge.
        rim_pixels: pixels a depth sensor drops along each depth edge (its flying-pixel filter).
        min_open_points: smaller clusters of points no top face claims are noise.
    """
    area = TableArea(table_center, table_size, table_yaw, table_z)
    h = points[:, 2] - table_z
    sel = points[area.holds(points, 0.01) & (h > 0.003) & (h < MAX_HEIGHT)]
    if len(sel) == 0:
        return []
    # A wide camera far from the table samples objects more coarsely than the finest voxel:
    # at its spacing, clusters of a side seen at a slant stay connected, and ICP has fewer
    # points of the same information to align.
    spacing = sample_angle * float(np.median(np.linalg.norm(sel - camera, axis=1)))
    scale = (voxel / max(voxel, spacing)) ** 2
    voxel = max(voxel, spacing)
    min_top_points = max(6, round(min_top_points * scale))
    min_open_points = max(6, round(min_open_points * scale))
    cloud = pcd(sel).voxel_down_sample(voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=12))
    cloud.orient_normals_towards_camera_location(camera)
    p, n = np.asarray(cloud.points), np.asarray(cloud.normals)
    above = np.flatnonzero(p[:, 2] - table_z > MIN_HEIGHT)
    near = Neighbours(p[above], 2.5 * voxel)  # every clustering is of these points
    pieces, labels = parts(p[above], near, PART_CELL, PART_GAP)
    fitter = _Fitter(p, n, above, labels, table_z, camera, min_fitness)
    faces = _top_faces(p, n, above, near, min_top_points)
    fitter.fit_tops(_standing(faces, p, area, table_points, camera, focal, rim_pixels), voxel)
    fitter.fit_open(near, area, min_open_points)
    return consolidate(
        fitter.fits,
        p[above],
        pieces,
        labels,
        area.holds,
        table_z,
        min_fitness,
        min_open_points,
        refit=fitter.whole,
    )


def _top_faces(
    p: np.ndarray, n: np.ndarray, above: np.ndarray, near: Neighbours, min_points: int
) -> list[tuple[np.ndarray, float]]:
    """The upward faces above the table (points and height): clusters of up-facing points."""
    is_top = np.abs(n[above, 2]) > TOP_NORMAL_Z
    top_idx = above[is_top]
    labels = near.dbscan(is_top, 6)
    faces = []
    for label in range(labels.max(initial=-1) + 1):
        pts = p[top_idx[labels == label]]
        if len(pts) < min_points:
            continue
        z = float(np.median(pts[:, 2]))
        faces.append((pts[np.abs(pts[:, 2] - z) < 0.003], z))  # the face, not its rim
    return faces


def _standing(
    faces: list[tuple[np.ndarray, float]],
    p: np.ndarray,
    area: TableArea,
    table_points: np.ndarray,
    camera: np.ndarray,
    focal: float,
    rim_pixels: float,
) -> list[TopFace]:
    """The faces of objects standing on the table or on each other, with the points under each.

    A face that carries another as a ring round it (a tin under a can) shows only the arc in
    front of the can: its footprint is the disc of that ring, not the arc's rectangle.
    """
    kept = []
    for i, (tops, top_z) in enumerate(faces):
        rim = rim_pixels * float(np.linalg.norm(tops.mean(axis=0) - camera)) / focal
        centre, yaw, (lx, ly) = moments(tops[:, :2], "box", rim)
        if not area.holds(centre):
            continue  # not standing on the table (e.g. the robot's pedestal beyond its edge)
        others = [(t[:, :2], z) for t, z in faces if t is not tops]
        if _floats(tops[:, :2], top_z, table_points[:, :2], others):
            continue  # hovers over the table (e.g. the robot's hand), not an object on it
        under = _support(centre, np.hypot(lx, ly) / 2 + 0.025, top_z, faces, i)
        kept.append((i, rim, centre, yaw, (lx, ly), under))
    rings = {under[0]: under[1] for *_, under in kept if under is not None and under[1] is not None}
    out = []
    for i, rim, centre, yaw, extents, under in kept:
        tops, top_z = faces[i]
        disc = None
        if i in rings:
            d = np.linalg.norm(tops[:, :2] - rings[i], axis=1)
            r = float(np.percentile(d, 98)) + rim
            disc, centre, yaw, extents = (rings[i], r), rings[i], 0.0, (2 * r, 2 * r)
        member = inside(p, centre, yaw, extents, 0.006) & (p[:, 2] < top_z + 0.006)
        base = area.z
        if under is not None:
            base = faces[under[0]][1]
            member &= p[:, 2] > base + STACK_GAP  # not the object it stands on
        out.append(TopFace(tops, top_z, rim, member, base, disc))
    return out


def _support(
    centre: np.ndarray,
    reach: float,
    top_z: float,
    faces: list[tuple[np.ndarray, float]],
    own: int,
) -> tuple[int, np.ndarray | None] | None:
    """The face this one stands on (its index, and its ring's centre), or None: the table.

    A can on a tin, a small box on a larger one: the lower object's visible top wraps round
    the upper one's footprint, seen from the upper face's centre within ``reach`` [m] of it:
    over SURROUNDS or more (an L, a ring seen from high above), or as an arc of a ring
    round the same centre (within CONCENTRIC) over ARC or more (a ring seen at a slant, its
    back hidden by the upper object). A lower neighbour beside it, even a long box right in
    front, spans less and is no arc round its centre. The highest such face carries it.
    """
    best: tuple[float, int, np.ndarray | None] | None = None
    for k, (pts, z) in enumerate(faces):
        if k == own or z >= top_z - 2 * MIN_HEIGHT or (best is not None and z <= best[0]):
            continue
        xy = pts[:, :2]
        d = xy - centre
        near = np.hypot(d[:, 0], d[:, 1]) <= reach
        if near.sum() < 10:
            continue
        bins = np.unique(np.floor(np.degrees(np.arctan2(d[near, 1], d[near, 0])) / 10.0))
        span = 10.0 * len(bins)
        if span < ARC:
            continue
        ring_centre = circle(xy[near])[0]
        if np.linalg.norm(ring_centre - centre) <= CONCENTRIC:
            best = (z, k, ring_centre)
        elif span >= SURROUNDS:
            best = (z, k, None)
    return None if best is None else (best[1], best[2])


def _by_part(faces: list[TopFace], labels: np.ndarray) -> list[tuple[int, list[TopFace]]]:
    """The faces grouped by the part most of their member points belong to, in part order."""
    groups: dict[int, list[TopFace]] = {}
    for f in faces:
        groups.setdefault(part_of(labels[f.member]), []).append(f)
    return sorted(groups.items(), key=lambda kv: kv[0])


class _Fitter:
    """The fits of one frame, and the parts given up as one obstacle each.

    A part whose fits do not all converge becomes one obstacle (:func:`consolidate`): once one
    fails, or the part cannot be explained at all, its other ICPs are not run.
    """

    def __init__(
        self,
        p: np.ndarray,
        n: np.ndarray,
        above: np.ndarray,
        labels: np.ndarray,
        table_z: float,
        camera: np.ndarray,
        min_fitness: float,
    ) -> None:
        self.p, self.n, self.above = p, n, above
        self.part = np.full(len(p), -1)  # each point's part (-1: none, or not above the table)
        self.part[above] = labels
        self.table_z, self.camera, self.min_fitness = table_z, camera, min_fitness
        self.fits: list[Fit] = []
        self.boxed: set[int] = set()

    def box(self, part: int) -> None:
        self.fits.append(obstacle(self.p[self.part == part], self.table_z))
        self.boxed.add(part)

    def fit(self, part: int, idx: np.ndarray, footprints: dict, top_z: float, base: float) -> None:
        obj = pcd(self.p[idx], self.n[idx])
        f = best(obj, footprints, top_z, base, self.camera, self.min_fitness)
        self.fits.append(f)
        if part >= 0 and f.confidence < self.min_fitness:
            self.box(part)

    def whole(self, member: np.ndarray) -> Fit | None:
        """One primitive for a part its fits do not explain, or None: it stays an envelope.

        A box seen from the side shows little of its top, a cup's rim is partly hidden: the
        first passes find no face or a fragment of one, and the part would become the box
        around its points. Fitted from all its points (the footprints of
        :func:`open_footprints`), a template that converges and holds WHOLE of them is the
        object; anything less (two objects, a toy), or a part cut off by the ceiling, stays an
        envelope.
        """
        idx = self.above[member]
        pts = self.p[idx]
        top_z = float(np.percentile(pts[:, 2], 99))
        if top_z > self.table_z + MAX_HEIGHT - CEILING:
            return None  # cut off by the ceiling: no template of its seen height fits
        footprints = open_footprints(pts, top_z)
        f = best(
            pcd(pts, self.n[idx]), footprints, top_z, self.table_z, self.camera, self.min_fitness
        )
        if f.made == "envelope":
            return None
        held = inside(pts, f.center[:2], f.yaw, f.size[:2], TOUCH_TOLERANCE / 2).mean()
        return f if held >= WHOLE else None

    def fit_tops(self, faces: list[TopFace], voxel: float) -> None:
        """The first pass: every object found by its top face.

        A box's extents grow by a quarter ``voxel`` per edge besides the sensor's rim: its
        edge voxels' centroids lie that far inside its edges on average (two touching boxes
        in the simulated cell came out 5 mm short without it). A disc's radius does not: on
        the real GraspNet tables the cylinders' fits are already 4-8 mm wider than their
        measured extents.
        """
        for part, group in _by_part(faces, self.part):
            if part >= 0 and share(self.part == part, [f.member for f in group]) < EXPLAINED / 2:
                self.box(part)  # no ICP can explain it
            for face in group:
                if part in self.boxed:
                    break
                xy = face.points[:, :2]
                edge = {"box": voxel / 4, "cylinder": 0.0}
                footprints = {k: moments(xy, k, face.rim + edge[k]) for k in kinds(xy)}
                if face.disc is not None:  # a ring round what it carries: a cylinder's top
                    c, r = face.disc
                    disc = (c, 0.0, (2 * r, 2 * r))
                    footprints = {"cylinder": disc, "box": disc}
                self.fit(part, face.member, footprints, face.z, face.base)

    def fit_open(self, near: Neighbours, area: TableArea, min_points: int) -> None:
        """The second pass: what no fit claims and stands on the table (no flat top)."""
        p, above, table_z = self.p, self.above, self.table_z
        claimed = np.zeros(len(p), dtype=bool)
        for f in self.fits:
            claimed |= inside(p, f.center[:2], f.yaw, f.size[:2], 0.01)
        unclaimed = ~claimed[above]
        rest = above[unclaimed]
        labels = near.dbscan(unclaimed, 6)
        for label in range(labels.max(initial=-1) + 1):
            idx = rest[labels == label]
            if len(idx) < min_points or p[idx, 2].min() - table_z > TOUCH_TOLERANCE:
                continue  # noise, or not standing on the table (the robot's hand)
            part = part_of(self.part[idx])
            if part in self.boxed:
                continue
            top_z = float(np.percentile(p[idx, 2], 99))
            if part >= 0 and top_z > table_z + MAX_HEIGHT - CEILING:
                self.box(part)  # cut off by the ceiling: no template of its seen height fits
                continue
            footprints = open_footprints(p[idx], top_z)
            if top_z - table_z >= 2 * MIN_HEIGHT and area.holds(footprints["box"][0]):
                self.fit(part, idx, footprints, top_z, table_z)
