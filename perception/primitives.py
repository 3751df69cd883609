"""One object's primitive: a box or cylinder template registered to its points (PCA, then ICP).

The footprint of the object's top face (or rim) gives the initial guess (:func:`moments`,
:func:`open_footprints`); a template of each plausible primitive, sampled on the faces the
camera can see, is registered to the points with point-to-plane ICP (open3d), and the one that
fits better decides box or cylinder (:func:`best`). The pose is kept upright (yaw only).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np
import open3d as o3d

from .geometry import in_frame, rectangle, yaw_matrix

#: A top face longer than this times its width is no cylinder's disc (ICP tries the box only).
ELONGATED = 1.6
#: A top face whose convex hull fills this share of its minimum-area rectangle is no disc.
RECT_FILL = 0.9
#: ICP iterations at most: started at the footprint, ICP has converged by then (its fit centres
#: lie within 1 mm of those after 20 iterations on the fixtures and the real frames).
ICP_ITERATIONS = 10
#: Largest ICP template: a larger primitive is sampled more coarsely (see :func:`template`), as
#: ICP's cost grows with the points and its accuracy on a large object does not need them.
#: Faces seen closer to edge-on than this are left out of a template [deg].
GRAZING = 80.0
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
    #: "primitive": a template registered to the points; "envelope": the upright box around
    #: points no template fitted (a conservative obstacle, never a target).
    made: str = "primitive"


def pcd(points: np.ndarray, normals: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    """An open3d cloud of ``points`` (N, 3), with ``normals`` when given."""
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
    """Template points the camera sees well: facing it, not at a grazing angle.

    A face seen within GRAZING of edge-on holds few, scattered points (a standing box's
    side seen from its front): template points there find no partner, and the ICP's fitness
    would reject a box that fits every face the camera does see.
    """
    view = camera - points
    cos = np.sum(normals * view, axis=1) / np.linalg.norm(view, axis=1)
    return cos > math.cos(math.radians(GRAZING))


def moments(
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


def circle(xy: np.ndarray, trims: int = 2, keep: float = 0.003) -> tuple[np.ndarray, float]:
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
    centre, r = circle(side[:, :2])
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
    src = pcd(world_pts[keep], world_nrm[keep])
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


def kinds(top_xy: np.ndarray) -> tuple[str, ...]:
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


def open_footprints(points: np.ndarray, top_z: float) -> dict:
    """Initial footprints of an object without a flat top, from all its points.

    The cylinder's is the circle through its rim (the points within 5 mm of its top, the whole
    ring of an open mug seen from above), or through all its points when that one is wider
    (a bottle's neck is its top, its body the cylinder that holds it); the box's the
    minimum-area rectangle of its points.
    """
    rim = points[points[:, 2] > top_z - 0.005, :2]
    centre, r = circle(points[:, :2])
    if len(rim) >= 20:
        rim_centre, rim_r = circle(rim)
        if rim_r >= r:
            centre, r = rim_centre, rim_r
    box_centre, box_size, box_yaw = rectangle(points[:, :2])
    return {
        "cylinder": (centre, 0.0, (2 * r, 2 * r)),
        "box": (box_centre, box_yaw, box_size),
    }


def best(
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
        "envelope",
    )
