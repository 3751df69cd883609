"""Classical image-based visual servoing on the red cross: what a user would pick instead.

Features are the four inner corners of the target's red cross (where its arms meet), found
as the deepest concavities of the red outline; the current corners are matched to the goal's
by the cyclic order that turns them least. The command is the textbook IBVS law (Chaumette &
Hutchinson 2006) with the mean of the current and desired interaction matrices,
v = -L⁺ (s - s*), for x, y, z and ψ: a first-order estimate of the pose change, which the loop
scales by its gain like any v_g. Depths come from the goal's known standoff, scaled by the
ratio of the corners' spreads in the two images. A square of corners an arm's width across
cannot tell a tilt from a sideways shift, so φ and θ come from the robot's own state instead:
the rotation that levels the optical axis (the goal camera looks straight down).

IBVS has no obstacle map: G is all zeros, so eq. (2)'s mediation passes v_g through and only
the QP's limits and field-of-view constraint act. It also needs the cross in view: without it
the step is zero and the loop stops at its step limit.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from perception.geometry import rotvec
from twin.camera import MJ_TO_CV, intrinsics
from twin.goal import goal_height
from twin.world import World

from ..qp import point_interaction_matrix
from .base import PolicyOutput

#: Fewest red pixels that make a cross.
MIN_PIXELS = 12


def red_mask(image: np.ndarray) -> np.ndarray:
    """Pixels of the red cross: red well above green and blue."""
    rgb = image.astype(np.int16)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r > 80) & (r > 2 * g) & (r > 2 * b)


def cross_corners(image: np.ndarray) -> np.ndarray | None:
    """(4, 2) inner corners of the red cross [px], in counter-clockwise image order.

    The inner corners (where the arms meet) are the four deepest concavities of the cross's
    outline. They lie within an arm's width of the centre, so they stay in view at the goal,
    where the arms' tips run past the image border.
    """
    mask = red_mask(image).astype(np.uint8)
    if int(mask.sum()) < MIN_PIXELS:
        return None
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outline = max(contours, key=cv2.contourArea)
    hull = cv2.convexHull(outline, returnPoints=False)
    try:
        defects = cv2.convexityDefects(outline, hull)
    except cv2.error:
        return None  # a self-touching outline
    if defects is None or len(defects) < 4:
        return None
    defects = defects.reshape(-1, 4)  # start, end, farthest point, depth * 256
    deepest = defects[np.argsort(defects[:, 3])[-4:], 2]
    corners = outline[deepest, 0, :].astype(np.float32).reshape(-1, 1, 2)
    # Sub-pixel refinement on the red channel's contrast: integer corners would freeze the
    # loop as soon as the error falls under a pixel.
    grey = np.ascontiguousarray(image[..., 1], dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)
    corners = cv2.cornerSubPix(grey, corners, (2, 2), (-1, -1), criteria).reshape(-1, 2)
    corners = corners.astype(float)
    centre = corners.mean(0)
    order = np.argsort(np.arctan2(corners[:, 1] - centre[1], corners[:, 0] - centre[0]))
    return corners[order]


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to ``b``."""
    return Rotation.align_vectors(b[None], a[None])[0].as_matrix()


def match(tips: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Points reordered cyclically to lie closest to ``goal`` about their centroids."""
    c, g = tips - tips.mean(0), goal - goal.mean(0)
    shifts = [np.roll(c, k, axis=0) for k in range(4)]
    best = int(np.argmin([np.square(s - g).sum() for s in shifts]))
    return np.roll(tips, best, axis=0)


def _no_safety() -> np.ndarray:
    """IBVS has no collision model: every direction safe."""
    return np.zeros(180)


class IBVSPolicy:
    """Point-feature IBVS on the cross's four inner corners.

    Args:
        goal_pose: 4x4 goal camera pose (unused: IBVS needs only the goal image).
    """

    name = "ibvs"

    def __init__(self, goal_pose: np.ndarray | None = None) -> None:
        self._goal: tuple[np.ndarray, np.ndarray] | None = None  # image, its corners

    def act(self, current: np.ndarray, goal: np.ndarray, world: World) -> PolicyOutput:
        """v_g from the corners' image error; G zero."""
        zero = PolicyOutput(np.zeros(6), _no_safety)
        if self._goal is None or self._goal[0] is not goal:
            found = cross_corners(goal)
            if found is None:
                raise ValueError("goal image: the red cross's inner corners are not visible")
            self._goal = (goal, found)
        _, s_star = self._goal
        corners = cross_corners(current)
        if corners is None:
            return zero
        s = match(corners, s_star)
        h, w = current.shape[:2]
        k = intrinsics(world.model, world.camera_id, w, h)
        z_star = goal_height(world.scene.target) - world.scene.target.extents[2] / 2
        spread = np.linalg.norm(s - s.mean(0), axis=1).mean()
        z = z_star * np.linalg.norm(s_star - s_star.mean(0), axis=1).mean() / max(spread, 1e-6)
        L = np.vstack(
            [
                0.5
                * (
                    point_interaction_matrix(*p, z, k)
                    + point_interaction_matrix(*p_star, z_star, k)
                )
                for p, p_star in zip(s, s_star, strict=True)
            ]
        )
        # Tilt (φ, θ) from proprioception: the rotation that levels the optical axis, as the
        # goal camera looks straight down; the image then gives x, y, z and ψ, which a small
        # square of corners determines well (the tilt it confuses with sideways motion).
        cam = world.camera_pose()
        level = rotvec(_align(cam[:3, 2], np.array([0.0, 0.0, 1.0])))
        w_cv = MJ_TO_CV @ (cam[:3, :3].T @ level)
        tilt = np.array([w_cv[0], w_cv[1]])
        rhs = -(s - s_star).reshape(-1) - L[:, 3:5] @ tilt
        vx, vy, vz, wz = np.linalg.lstsq(L[:, [0, 1, 2, 5]], rhs, rcond=None)[0]
        twist_cv = np.array([vx, vy, vz, tilt[0], tilt[1], wz])
        v_g = np.concatenate([MJ_TO_CV @ twist_cv[:3], MJ_TO_CV @ twist_cv[3:]])
        return PolicyOutput(v_g, _no_safety)
