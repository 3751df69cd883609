"""Objects on the table: clustering, PCA initial guess, template ICP, box or cylinder.

Objects stand on the table, so each is found by its top face: points well above the table
whose normals point up are clustered (DBSCAN), which keeps touching objects apart as long as
their tops differ. The top face gives the footprint (PCA: yaw and extents, from the second
moments, which holes at the rim barely bias) and the height. Every point inside the dilated
footprint then belongs to the object, and a template of each primitive, sampled on the faces
the camera can see, is registered to them with point-to-plane ICP (open3d); the template that
fits better decides box or cylinder. The pose is kept upright (yaw only).

A cylinder's radius comes from a circle through its side points when the camera sees enough
of them and it is the larger (a can's lid is recessed and its top face shrinks). Objects
without a flat top (an open mug, a bowl) are found in a second pass: the points above the
table that no fitted object claims are clustered, and a cluster that stands on the table is
fitted the same way, its footprint from the circle through its rim or from the rectangle
around its points.

Real objects are rarely one clean primitive, so the fits are finally checked against the
things they stand for (:func:`consolidate`): each connected part of the points seen from
above keeps its fits only when they explain it, and otherwise becomes one conservative box.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import cv2
import numpy as np
import open3d as o3d
from matplotlib.path import Path
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .geometry import in_frame, rectangle, within, yaw_matrix

TOP_NORMAL_Z = 0.9  # |n_z| above which a point belongs to an upward face
MIN_HEIGHT = 0.008  # tops lower than this above the table are not objects [m]
MAX_HEIGHT = 0.35  # [m]
CEILING = 0.01  # a cluster this close to MAX_HEIGHT is cut off by it [m]
#: A top face longer than this times its width is no cylinder's disc (ICP tries the box only).
ELONGATED = 1.6
#: A top face whose convex hull fills this share of its minimum-area rectangle is no disc.
RECT_FILL = 0.9
#: Fits of one part stay apart when together they hold this share of its points.
EXPLAINED = 0.85
PART_CELL = 0.01  # grid of the footprints that join pieces into parts [m]
PART_GAP = 0.03  # pieces whose heights are further apart stay apart [m]
TOUCH_TOLERANCE = 0.012  # an object's lowest points lie within this of the table [m]
#: ICP iterations at most: from the footprint's initial guess 10 give the fixtures' accuracy and the
#: real frames' scores of 20 (fit centres within 1 mm) in three quarters of the time.
ICP_ITERATIONS = 10
#: Largest ICP template: a larger primitive is sampled more coarsely (see :func:`template`).
#: 1000 rather than 2000: the fixtures' and GraspNet frames' accuracy holds, and the HD cell
#: frames' many large objects take 10 % less time.
MAX_TEMPLATE_POINTS = 1000


class Fit(NamedTuple):
    """One fitted primitive in WAIST."""

    kind: str  # box | cylinder
    center: np.ndarray  # (3,) [m]
    yaw: float  # [rad]
    size: tuple[float, float, float]  # box: x, y, z extents; cylinder: 2r, 2r, height [m]
    residual: float  # ICP inlier RMS [m]
    confidence: float  # ICP fitness: fraction of template points with a partner
    points: int  # object points used


def _pcd(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    p = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        p.normals = o3d.utility.Vector3dVector(normals)
    return p


def template(
    kind: str,
    size: tuple[float, float, float],
    step: float = 0.003,
    view: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Surface points and outward normals of a primitive centred at the origin.

    The spacing ``step`` [m] widens for large primitives so that no template has more than
    about MAX_TEMPLATE_POINTS points: ICP's cost grows with them, its accuracy on a 30 cm
    object does not need 5 mm spacing. With ``view`` (the camera in the primitive's frame)
    the flat faces turned away from it are left out: every point of a flat face sees the
    camera or none does, and ICP uses only what the camera can see.
    """
    ex, ey, ez = size

    def away(axis: int, sign: float) -> bool:  # clearly behind the face's plane
        return view is not None and sign * view[axis] < size[axis] / 2 - 1e-6

    area = 2 * (ex * ey + ey * ez + ex * ez) if kind == "box" else np.pi * ex * (ez + ex / 2)
    step = max(step, float(np.sqrt(area / MAX_TEMPLATE_POINTS)))
    pts, nrm = [], []
    if kind == "box":
        for axis in range(3):
            for sign in (-1.0, 1.0):
                if away(axis, sign):
                    continue
                others = [a for a in range(3) if a != axis]
                g = [np.arange(-size[a] / 2, size[a] / 2 + 1e-9, step) for a in others]
                uu, vv = np.meshgrid(*g, indexing="ij")
                face = np.zeros((uu.size, 3))
                face[:, others[0]], face[:, others[1]] = uu.ravel(), vv.ravel()
                face[:, axis] = sign * size[axis] / 2
                n = np.zeros_like(face)
                n[:, axis] = sign
                pts.append(face)
                nrm.append(n)
    else:
        r = ex / 2
        ring = np.arange(0, 2 * np.pi, step / r)
        zs = np.arange(-ez / 2, ez / 2 + 1e-9, step)
        a, z = np.meshgrid(ring, zs, indexing="ij")
        side = np.stack([r * np.cos(a).ravel(), r * np.sin(a).ravel(), z.ravel()], axis=1)
        pts.append(side)
        nrm.append(np.stack([np.cos(a).ravel(), np.sin(a).ravel(), np.zeros(a.size)], axis=1))
        gx = np.arange(-r, r + 1e-9, step)
        xx, yy = np.meshgrid(gx, gx, indexing="ij")
        inside = xx**2 + yy**2 <= r * r
        for sign in (-1.0, 1.0):
            if away(2, sign):
                continue
            disc = np.stack([xx[inside], yy[inside], np.full(inside.sum(), sign * ez / 2)], 1)
            pts.append(disc)
            nrm.append(np.tile([0.0, 0.0, sign], (len(disc), 1)))
    if not pts:  # a camera inside the box sees no face of it
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(pts), np.concatenate(nrm)


def _visible(points: np.ndarray, normals: np.ndarray, camera: np.ndarray) -> np.ndarray:
    return np.sum(normals * (camera - points), axis=1) > 0


def _moments(
    top_xy: np.ndarray, kind: str, rim: float
) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Centre, yaw and extents of a rectangle or disc from its top-face points.

    The orientation comes from the minimum-area rectangle (stable for square faces, where
    PCA's axes are arbitrary), the extents from the second moments along it (a uniformly
    sampled side L has variance L^2/12, a disc of radius r has r^2/2 summed over both axes),
    plus ``rim``: the depth-edge pixels a sensor drops on each side of the face [m].
    """
    mean = top_xy.mean(axis=0)
    d = top_xy - mean
    if kind == "cylinder":
        r = float(np.sqrt(2.0 * np.mean(np.sum(d * d, axis=1)))) + rim
        return mean, 0.0, (2 * r, 2 * r)
    _, _, yaw = rectangle(top_xy)
    local = in_frame(d, (0.0, 0.0), yaw)
    lengths = np.sqrt(12.0 * local.var(axis=0)) + 2 * rim
    return mean, yaw, (float(lengths[0]), float(lengths[1]))


def _circle(xy: np.ndarray, trims: int = 2, keep: float = 0.003) -> tuple[np.ndarray, float]:
    """Least-squares circle through ``xy`` (Kasa's fit).

    It is refitted without the points more than ``keep`` off it (a mug's handle, the edge of
    a neighbour).
    """
    use = np.ones(len(xy), dtype=bool)
    for _ in range(trims + 1):
        a = np.column_stack([2 * xy[use], np.ones(use.sum())])
        cx, cy, k = np.linalg.lstsq(a, (xy[use] ** 2).sum(axis=1), rcond=None)[0]
        r = float(np.sqrt(max(k + cx * cx + cy * cy, 0.0)))
        off = np.abs(np.linalg.norm(xy - (cx, cy), axis=1) - r)
        if (off <= keep).sum() < 3:
            break
        use = off <= keep
    return np.array([cx, cy]), r


def _side_circle(
    obj: o3d.geometry.PointCloud, table_z: float, top_z: float, centre: np.ndarray, near: float
) -> tuple[np.ndarray, float] | None:
    """Centre and radius of the circle through a cylinder's visible outer side, if it is seen.

    Side points have level normals pointing away from the initial ``centre`` (not a mug's
    inner wall) and lie between 10 mm above the table and 10 mm below the top. A top face or
    rim only ever looks smaller than the object (a sensor drops its edge pixels, a can's lid is
    recessed), so a circle smaller than ``near``, or more than 50 % larger, gives None, as do
    fewer than 50 side points.
    """
    p, n = np.asarray(obj.points), np.asarray(obj.normals)
    out = np.sum(n[:, :2] * (p[:, :2] - centre), axis=1) > 0
    level = (np.abs(n[:, 2]) < 0.3) & (p[:, 2] > table_z + 0.01) & (p[:, 2] < top_z - 0.01)
    side = p[out & level]
    if len(side) < 50:
        return None
    centre, r = _circle(side[:, :2])
    return (centre, r) if near <= r <= 1.5 * near else None


def _fit_kind(
    kind: str,
    obj: o3d.geometry.PointCloud,
    footprint: tuple[np.ndarray, float, tuple[float, float]],
    top_z: float,
    table_z: float,
    camera: np.ndarray,
) -> Fit:
    """ICP of ``kind``'s template, started at ``footprint`` (centre, yaw, extents)."""
    height = top_z - table_z
    centre_xy, yaw, (lx, ly) = footprint
    seen = _side_circle(obj, table_z, top_z, centre_xy, lx / 2) if kind == "cylinder" else None
    if seen is not None:
        centre_xy, lx, ly = seen[0], 2 * seen[1], 2 * seen[1]
    size = (lx, ly, height)
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(yaw)
    T[:3, 3] = (*centre_xy, table_z + height / 2)
    pts, nrm = template(kind, size, step=0.005, view=T[:3, :3].T @ (camera - T[:3, 3]))
    world_pts = pts @ T[:3, :3].T + T[:3, 3]
    world_nrm = nrm @ T[:3, :3].T
    keep = _visible(world_pts, world_nrm, camera) & (world_pts[:, 2] > table_z + 0.004)
    src = _pcd(world_pts[keep], world_nrm[keep])
    reg = o3d.pipelines.registration.registration_icp(
        src,
        obj,
        0.008,
        np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(1e-4, 1e-4, max_iteration=ICP_ITERATIONS),
    )
    D = np.asarray(reg.transformation)
    d_yaw = float(np.arctan2(D[1, 0], D[0, 0]))
    new_centre = D[:3, :3] @ T[:3, 3] + D[:3, 3]
    return Fit(
        kind,
        np.array([new_centre[0], new_centre[1], table_z + height / 2]),
        yaw + d_yaw,
        size,
        float(reg.inlier_rmse),
        float(reg.fitness),
        len(obj.points),
    )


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
    half = np.asarray(table_size) / 2

    def on_table(xy: np.ndarray, margin: float = -0.01) -> np.ndarray:
        xy = np.asarray(xy)
        local = np.abs(in_frame(xy, table_center, table_yaw))
        return within(local, 0.0, half + margin).reshape(xy.shape[:-1])

    h = points[:, 2] - table_z
    sel = points[on_table(points, 0.01) & (h > 0.003) & (h < MAX_HEIGHT)]
    if len(sel) == 0:
        return []
    # A wide camera far from the table samples objects more coarsely than the finest voxel:
    # at its spacing, clusters of a side seen at a slant stay connected, and ICP has fewer
    # points of the same information to align.
    spacing = sample_angle * float(np.median(np.linalg.norm(sel - camera, axis=1)))
    area = (voxel / max(voxel, spacing)) ** 2
    voxel = max(voxel, spacing)
    min_top_points = max(6, round(min_top_points * area))
    min_open_points = max(6, round(min_open_points * area))
    pcd = _pcd(sel).voxel_down_sample(voxel)
    # 12 neighbours: as accurate on the fixtures as 20, and normals were a third of the time.
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=12))
    pcd.orient_normals_towards_camera_location(camera)
    p, n = np.asarray(pcd.points), np.asarray(pcd.normals)
    above = np.flatnonzero(p[:, 2] - table_z > MIN_HEIGHT)
    near = Neighbours(p[above], 2.5 * voxel)  # every clustering below is of these points
    is_top = np.abs(n[above, 2]) > TOP_NORMAL_Z
    top_idx = above[is_top]
    labels = near.dbscan(is_top, 6)
    faces = []
    for label in range(labels.max(initial=-1) + 1):
        pts = p[top_idx[labels == label]]
        if len(pts) < min_top_points:
            continue
        top_z = float(np.median(pts[:, 2]))
        faces.append((pts[np.abs(pts[:, 2] - top_z) < 0.003], top_z))  # the face, not its rim
    pieces, parts = _parts(p[above], near, PART_CELL, PART_GAP)
    part_of = np.full(len(p), -1)
    part_of[above] = parts
    candidates = []
    for tops, top_z in faces:
        rim = rim_pixels * float(np.linalg.norm(tops.mean(axis=0) - camera)) / focal
        centre, yaw, (lx, ly) = _moments(tops[:, :2], "box", rim)
        if not on_table(centre):
            continue  # not standing on the table (e.g. the robot's pedestal beyond its edge)
        others = [(t[:, :2], z) for t, z in faces if t is not tops]
        if _floats(tops[:, :2], top_z, table_points[:, :2], others):
            continue  # hovers over the table (e.g. the robot's hand), not an object on it
        member = _inside(p, centre, yaw, (lx, ly), 0.006) & (p[:, 2] < top_z + 0.006)
        candidates.append((tops, top_z, rim, member))
    # A part whose fits do not all converge becomes one obstacle (:func:`consolidate`): once
    # one fails, or the part cannot be explained at all, its other ICPs are not run.
    fits: list[Fit] = []
    boxed: set[int] = set()

    def box(part: int) -> None:
        fits.append(_obstacle(p[part_of == part], table_z))
        boxed.add(part)

    def fit(part: int, obj: o3d.geometry.PointCloud, footprints: dict, top_z: float) -> None:
        f = _best(obj, footprints, top_z, table_z, camera, min_fitness)
        fits.append(f)
        if part >= 0 and f.confidence < min_fitness:
            box(part)

    for part, group in _by_part(candidates, part_of):
        if part >= 0 and _share(part_of == part, [c[3] for c in group]) < EXPLAINED / 2:
            box(part)  # no ICP can explain it
        for tops, top_z, rim, member in group:
            if part in boxed:
                break
            footprints = {k: _moments(tops[:, :2], k, rim) for k in _kinds(tops[:, :2])}
            fit(part, _pcd(p[member], n[member]), footprints, top_z)
    claimed = np.zeros(len(p), dtype=bool)
    for f in fits:
        claimed |= _inside(p, f.center[:2], f.yaw, f.size[:2], 0.01)
    unclaimed = ~claimed[above]
    rest = above[unclaimed]
    labels = near.dbscan(unclaimed, 6)
    for label in range(labels.max(initial=-1) + 1):  # the second pass: no flat top
        idx = rest[labels == label]
        if len(idx) < min_open_points or p[idx, 2].min() - table_z > TOUCH_TOLERANCE:
            continue  # noise, or not standing on the table (the robot's hand)
        part = _part_of(part_of[idx])
        if part in boxed:
            continue
        top_z = float(np.percentile(p[idx, 2], 99))
        if part >= 0 and top_z > table_z + MAX_HEIGHT - CEILING:
            box(part)  # cut off by the ceiling: no template of its seen height fits
            continue
        footprints = _open_footprints(p[idx], top_z)
        if top_z - table_z >= 2 * MIN_HEIGHT and on_table(footprints["box"][0]):
            fit(part, _pcd(p[idx], n[idx]), footprints, top_z)
    return consolidate(
        fits, p[above], pieces, parts, on_table, table_z, min_fitness, min_open_points
    )


def _by_part(candidates: list, part_of: np.ndarray) -> list[tuple[int, list]]:
    """Top-face candidates grouped by the part most of their member points belong to."""
    groups: dict[int, list] = {}
    for c in candidates:
        groups.setdefault(_part_of(part_of[c[3]]), []).append(c)
    return sorted(groups.items(), key=lambda kv: kv[0])


def _part_of(labels: np.ndarray) -> int:
    """The part most of these points belong to (-1: none)."""
    hit = labels[labels >= 0]
    return int(np.bincount(hit).argmax()) if hit.size else -1


def _share(part: np.ndarray, members: list[np.ndarray]) -> float:
    """The fraction of a part's points inside any of ``members``."""
    return float(np.any(members, axis=0)[part].mean()) if members else 0.0


def _parts(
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


def _box_around(xy: np.ndarray, base: float, top: float, points: int) -> Fit:
    """The upright box around ``xy`` from ``base`` to ``top``, not fitted (confidence 0)."""
    (cx, cy), (w, h), yaw = rectangle(xy)
    centre = np.array([cx, cy, (base + top) / 2])
    return Fit("box", centre, yaw, (w, h, top - base), float("nan"), 0.0, points)


def _obstacle(points: np.ndarray, table_z: float) -> Fit:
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
    they overlap (:func:`_parts`).
    """
    reaching = pieces[points[:, 2] - table_z <= TOUCH_TOLERANCE]  # pieces on the table
    standing = np.isin(pieces, reaching) & (pieces >= 0)
    inside = [
        _inside(points, f.center[:2], f.yaw, f.size[:2], margin)
        & (points[:, 2] <= f.center[2] + f.size[2] / 2 + margin)
        for f in fits
    ]
    owner = [_part_of(labels[m]) for m in inside]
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
            covered = np.any([inside[i] for i in mine], axis=0)
            if covered[member].mean() >= EXPLAINED:
                out += [fits[i] for i in mine]
                continue
        out.append(_obstacle(points[member], table_z))
    return out


def _kinds(top_xy: np.ndarray) -> tuple[str, ...]:
    """The primitives worth an ICP for a top face whose points cover ``top_xy``.

    An upright cylinder's top is a disc: a face more than ELONGATED times longer than wide is
    no disc, even partly hidden, nor is one whose convex hull fills RECT_FILL of its
    minimum-area rectangle (any part of a disc fills at most pi/4 of it), so only the box is
    tried.
    """
    xy = top_xy.astype(np.float32)
    (_, (w, h), _) = cv2.minAreaRect(xy)
    if max(w, h) > ELONGATED * min(w, h):
        return ("box",)
    fill = cv2.contourArea(cv2.convexHull(xy)) / max(w * h, 1e-12)
    return ("box",) if fill >= RECT_FILL else ("box", "cylinder")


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


def _inside(
    p: np.ndarray, centre: np.ndarray, yaw: float, extents: tuple[float, float], margin: float
) -> np.ndarray:
    """Which points lie inside a footprint grown by ``margin`` (any height)."""
    return within(np.abs(in_frame(p, centre, yaw)), 0.0, np.asarray(extents) / 2 + margin)


def _open_footprints(points: np.ndarray, top_z: float) -> dict:
    """Initial footprints of an object without a flat top, from all its points.

    The cylinder's is the circle through its rim (the points within 5 mm of its top, the whole
    ring of an open mug seen from above), the box's the minimum-area rectangle of its points.
    """
    rim = points[points[:, 2] > top_z - 0.005, :2]
    centre, r = _circle(rim if len(rim) >= 20 else points[:, :2])
    box_centre, box_size, box_yaw = rectangle(points[:, :2])
    return {
        "cylinder": (centre, 0.0, (2 * r, 2 * r)),
        "box": (box_centre, box_yaw, box_size),
    }


def _best(
    obj: o3d.geometry.PointCloud,
    footprints: dict,
    top_z: float,
    table_z: float,
    camera: np.ndarray,
    min_fitness: float,
) -> Fit:
    """The better-fitting template of box and cylinder; the initial box when neither locks on."""
    candidates = [_fit_kind(k, obj, footprints[k], top_z, table_z, camera) for k in footprints]
    converged = [c for c in candidates if c.confidence >= min_fitness]
    if converged:
        return min(converged, key=lambda f: f.residual)
    centre, yaw, (lx, ly) = footprints["box"]  # flagged by zero confidence
    height = top_z - table_z
    return Fit(
        "box",
        np.array([*centre, table_z + height / 2]),
        yaw,
        (lx, ly, height),
        float("nan"),
        0.0,
        len(obj.points),
    )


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
            a, b = out[i], out[j]
            gap = b.center[:2] - a.center[:2]
            dist = float(np.linalg.norm(gap))
            d = gap / dist if dist > 1e-6 else np.array([1.0, 0.0])
            overlap = _support(a, d) + _support(b, -d) - dist
            if overlap <= -clearance:
                continue
            half = overlap / 2 + clearance
            shrunk = (_shrink(a, d, half), _shrink(b, -d, half)) if dist > 1e-6 else (a, b)
            if dist <= 1e-6 or any(
                min(np.divide(s.size, f.size)) < keep for s, f in zip(shrunk, (a, b), strict=True)
            ):
                out[i] = _merge(a, b)
                del out[j]
                break
            out[i], out[j] = shrunk
        else:
            i += 1
            continue
        i = 0  # a merged box may now overlap fits already passed
    return out
