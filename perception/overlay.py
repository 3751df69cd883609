"""The fitted primitives drawn over the colour image: the check a person makes at a glance."""

from __future__ import annotations

import cv2
import numpy as np

from .geometry import yaw_matrix
from .pipeline import Perceived, project

TARGET_BGR = (0, 0, 255)
OBSTACLE_BGR = (255, 160, 0)
DASH_PX = 6.0  # an envelope's dashes and gaps [px]


def _outline(
    kind: str, center: np.ndarray, yaw: float, size: tuple[float, float, float]
) -> list[np.ndarray]:
    """Polylines of the primitive's edges in WAIST."""
    R = yaw_matrix(yaw)
    ex, ey, ez = size
    lines = []
    if kind == "box":
        sq = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]]) * (ex / 2, ey / 2)
        for z in (-ez / 2, ez / 2):
            lines.append(np.column_stack([sq, np.full(5, z)]))
        for x, y in sq[:4]:
            lines.append(np.array([[x, y, -ez / 2], [x, y, ez / 2]]))
    else:
        a = np.linspace(0, 2 * np.pi, 48)
        ring = np.column_stack([np.cos(a), np.sin(a)]) * ex / 2
        for z in (-ez / 2, ez / 2):
            lines.append(np.column_stack([ring, np.full(len(a), z)]))
        for k in (0, 12, 24, 36):
            lines.append(np.array([[*ring[k], -ez / 2], [*ring[k], ez / 2]]))
    return [ln @ R.T + center for ln in lines]


def dashes(uv: np.ndarray, dash: float = DASH_PX) -> list[np.ndarray]:
    """The drawn pieces of the polyline ``uv`` (N, 2) [px] dashed: ``dash`` on, ``dash`` off."""
    seg = np.linalg.norm(np.diff(uv, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return []
    marks = np.arange(0.0, s[-1] + dash, dash)
    pts = np.column_stack([np.interp(marks, s, uv[:, 0]), np.interp(marks, s, uv[:, 1])])
    return [pts[k : k + 2] for k in range(0, len(pts) - 1, 2)]


def draw_overlay(p: Perceived) -> np.ndarray:
    """RGB image: the frame with every fit's edges and its label.

    A primitive registered to its points is drawn solid; an envelope (the box around points
    no template fitted) dashed and labelled so, as it says only where something is, not what.
    """
    img = cv2.cvtColor(p.frame.color, cv2.COLOR_RGB2BGR)
    T = p.table.world_T_camera
    for i, f in enumerate(p.fits):
        colour = TARGET_BGR if i == p.target else OBSTACLE_BGR
        for line in _outline(f.kind, f.center, f.yaw, f.size):
            uv = project(line, p.frame, T)
            pieces = dashes(uv) if f.made == "envelope" else [uv]
            lines = [np.round(piece).astype(np.int32) for piece in pieces]
            cv2.polylines(img, lines, False, colour, 1, cv2.LINE_AA)
        top = project(f.center + (0, 0, f.size[2] / 2), p.frame, T)[0]
        shape = "envelope" if f.made == "envelope" else f.kind
        label = f"{'target' if i == p.target else 'obstacle'} {shape}"
        cv2.putText(
            img,
            label,
            (int(top[0]) + 6, int(top[1]) - 6),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            colour,
            1,
            cv2.LINE_AA,
        )
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def silhouette(p: Perceived, index: int) -> np.ndarray:
    """(H, W) bool mask of the image region fitted object ``index`` covers."""
    from .primitives import template

    f = p.fits[index]
    pts, _ = template(f.kind, f.size, 0.004)
    uv = project(pts @ yaw_matrix(f.yaw).T + f.center, p.frame, p.table.world_T_camera)
    mask = np.zeros(p.frame.color.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
    return mask.astype(bool)
