"""Objects on the table: clustering, PCA initial guess, template ICP, box or cylinder.

Objects stand on the table, so each is found by its top face: points well above the table
whose normals point up are clustered (DBSCAN), which keeps touching objects apart as long as
their tops differ. The top face gives the footprint (PCA: yaw and extents, from the second
moments, which holes at the rim barely bias) and the height. Every point inside the dilated
footprint then belongs to the object, and a template of each primitive, sampled on the faces
the camera can see, is registered to them with point-to-plane ICP (open3d); the template that
fits better decides box or cylinder. The pose is kept upright (yaw only).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
import open3d as o3d
from matplotlib.path import Path

TOP_NORMAL_Z = 0.9  # |n_z| above which a point belongs to an upward face
MIN_HEIGHT = 0.008  # tops lower than this above the table are not objects [m]
MAX_HEIGHT = 0.35  # [m]
TOUCH_TOLERANCE = 0.012  # an object's lowest points lie within this of the table [m]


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


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def template(
    kind: str, size: tuple[float, float, float], step: float = 0.003
) -> tuple[np.ndarray, np.ndarray]:
    """Surface points and outward normals of a primitive centred at the origin."""
    ex, ey, ez = size
    pts, nrm = [], []
    if kind == "box":
        for axis in range(3):
            for sign in (-1.0, 1.0):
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
            disc = np.stack([xx[inside], yy[inside], np.full(inside.sum(), sign * ez / 2)], 1)
            pts.append(disc)
            nrm.append(np.tile([0.0, 0.0, sign], (len(disc), 1)))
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
    (_, _), (w, h), angle = cv2.minAreaRect(top_xy.astype(np.float32))
    yaw = float(np.radians(angle)) + (np.pi / 2 if w < h else 0.0)
    local = d @ _rot(yaw)[:2, :2]
    lengths = np.sqrt(12.0 * local.var(axis=0)) + 2 * rim
    return mean, yaw, (float(lengths[0]), float(lengths[1]))


def _fit_kind(
    kind: str,
    obj: o3d.geometry.PointCloud,
    top_xy: np.ndarray,
    top_z: float,
    table_z: float,
    camera: np.ndarray,
    rim: float,
) -> Fit:
    height = top_z - table_z
    centre_xy, yaw, (lx, ly) = _moments(top_xy, kind, rim)
    size = (lx, ly, height)
    pts, nrm = template(kind, size, step=0.005)
    T = np.eye(4)
    T[:3, :3] = _rot(yaw)
    T[:3, 3] = (*centre_xy, table_z + height / 2)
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
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=20),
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
    if outline.contains_points(table_xy).sum() >= 10:
        return True
    return any(z < top_z - 0.01 and outline.contains_points(xy).sum() >= 10 for xy, z in lower_tops)


def fit_objects(
    points: np.ndarray,
    table_points: np.ndarray,
    table_z: float,
    table_center: tuple[float, float],
    table_size: tuple[float, float],
    table_yaw: float,
    camera: np.ndarray,
    focal: float,
    voxel: float = 0.003,
    min_top_points: int = 40,
    min_fitness: float = 0.5,
    rim_pixels: float = 1.0,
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
        voxel: downsampling voxel [m].
        min_top_points: smaller top-face clusters are noise.
        min_fitness: a template matching fewer of its points than this did not converge.
        rim_pixels: pixels a depth sensor drops along each depth edge (its flying-pixel filter).
    """
    local = (points[:, :2] - table_center) @ _rot(table_yaw)[:2, :2]
    on_table = np.all(np.abs(local) <= np.asarray(table_size) / 2 + 0.01, axis=1)
    h = points[:, 2] - table_z
    sel = points[on_table & (h > 0.003) & (h < MAX_HEIGHT)]
    if len(sel) == 0:
        return []
    pcd = _pcd(sel).voxel_down_sample(voxel)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=20))
    pcd.orient_normals_towards_camera_location(camera)
    p, n = np.asarray(pcd.points), np.asarray(pcd.normals)
    top = (np.abs(n[:, 2]) > TOP_NORMAL_Z) & (p[:, 2] - table_z > MIN_HEIGHT)
    top_idx = np.flatnonzero(top)
    if len(top_idx) == 0:
        return []
    labels = np.asarray(_pcd(p[top_idx]).cluster_dbscan(eps=2.5 * voxel, min_points=6))
    faces = []
    for label in range(labels.max() + 1):
        pts = p[top_idx[labels == label]]
        if len(pts) < min_top_points:
            continue
        top_z = float(np.median(pts[:, 2]))
        faces.append((pts[np.abs(pts[:, 2] - top_z) < 0.003], top_z))  # the face, not its rim
    fits = []
    for tops, top_z in faces:
        rim = rim_pixels * float(np.linalg.norm(tops.mean(axis=0) - camera)) / focal
        centre, yaw, (lx, ly) = _moments(tops[:, :2], "box", rim)
        c_local = (centre - table_center) @ _rot(table_yaw)[:2, :2]
        if np.any(np.abs(c_local) > np.asarray(table_size) / 2 - 0.01):
            continue  # not standing on the table (e.g. the robot's pedestal beyond its edge)
        others = [(t[:, :2], z) for t, z in faces if t is not tops]
        if _floats(tops[:, :2], top_z, table_points[:, :2], others):
            continue  # hovers over the table (e.g. the robot's hand), not an object on it
        u = (p[:, :2] - centre) @ _rot(yaw)[:2, :2]
        inside = np.all(np.abs(u) <= np.array([lx, ly]) / 2 + 0.006, axis=1)
        member = inside & (p[:, 2] < top_z + 0.006)
        obj = _pcd(p[member], n[member])
        candidates = [
            _fit_kind(k, obj, tops[:, :2], top_z, table_z, camera, rim) for k in ("box", "cylinder")
        ]
        converged = [c for c in candidates if c.confidence >= min_fitness]
        if converged:
            fits.append(min(converged, key=lambda f: f.residual))
        else:  # neither template locked on: keep the PCA box, flagged by zero confidence
            fits.append(
                Fit(
                    "box",
                    np.array([*centre, table_z + (top_z - table_z) / 2]),
                    yaw,
                    (lx, ly, top_z - table_z),
                    float("nan"),
                    0.0,
                    int(member.sum()),
                )
            )
    return fits


def _support(f: Fit, d: np.ndarray) -> float:
    """How far the footprint of ``f`` reaches from its centre along unit direction ``d``."""
    if f.kind == "cylinder":
        return f.size[0] / 2
    c, s = np.cos(f.yaw), np.sin(f.yaw)
    return f.size[0] / 2 * abs(d @ (c, s)) + f.size[1] / 2 * abs(d @ (-s, c))


def _shrink(f: Fit, d: np.ndarray, amount: float) -> Fit:
    if f.kind == "cylinder":
        r = f.size[0] / 2 - amount
        return f._replace(size=(2 * r, 2 * r, f.size[2]))
    c, s = np.cos(f.yaw), np.sin(f.yaw)
    axis = 0 if abs(d @ (c, s)) >= abs(d @ (-s, c)) else 1
    size = list(f.size)
    size[axis] -= 2 * amount
    return f._replace(size=tuple(size))


def separate(fits: list[Fit], clearance: float = 0.0005) -> list[Fit]:
    """Shrink fitted footprints that overlap along the line between their centres.

    Touching objects come out of the fit overlapping by the fitting error (a few mm), which
    a simulator would read as interpenetration; each of the pair gives up half the overlap
    (plus ``clearance``) on its side facing the other.
    """
    out = list(fits)
    for i in range(len(out)):
        for j in range(i + 1, len(out)):
            a, b = out[i], out[j]
            gap = b.center[:2] - a.center[:2]
            dist = float(np.linalg.norm(gap))
            if dist < 1e-6:
                continue
            d = gap / dist
            overlap = _support(a, d) + _support(b, -d) - dist
            if overlap > -clearance:
                half = overlap / 2 + clearance
                out[i], out[j] = _shrink(a, d, half), _shrink(b, -d, half)
    return out
