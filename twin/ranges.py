"""Camera-pose ranges of paper §6.2, relative to a reference point above the target.

Offsets are drawn in the WAIST frame (x forward, z up); angles phi, theta, psi rotate about
x, y, z and are applied to the goal orientation (camera looking down, grasp yaw).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation


class PoseRange(NamedTuple):
    """Half-widths of a uniform pose range around a reference point."""

    height: float  # reference point above the target's centre [m]
    xyz: tuple[float, float, float]  # [m]
    rpy_deg: tuple[float, float, float]  # phi, theta, psi [deg]


RANGE_1 = PoseRange(0.150, (0.100, 0.100, 0.100), (5.0, 5.0, 30.0))
RANGE_2A = PoseRange(0.080, (0.050, 0.050, 0.030), (5.0, 5.0, 10.0))
RANGE_2B = PoseRange(0.080, (0.010, 0.010, 0.010), (5.0, 5.0, 5.0))
#: Dataset B's motions (§6.2): x, y ±30 mm, z ±20 mm, φ, θ ±5°, ψ ±10° around 80 mm.
RANGE_B = PoseRange(0.080, (0.030, 0.030, 0.020), (5.0, 5.0, 10.0))
#: The pre-grasp pose itself (the servo loop's goal image): the centre of Range 2a/2b.
RANGE_GOAL = PoseRange(0.080, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
#: CNN_avoid's hand poses: heights of Range 1 over a point chosen first, so that the obstacles
#: can be placed 70-120 mm from where the hand will be (§6.3); ±5 mm around that point.
RANGE_AVOID = PoseRange(0.150, (0.005, 0.005, 0.070), (5.0, 5.0, 30.0))


def sample_pose(
    rng: np.random.Generator, r: PoseRange, target: np.ndarray, goal_rotation: np.ndarray
) -> np.ndarray:
    """A uniformly drawn 4x4 camera pose of range ``r`` around ``target`` [m]."""
    T = np.eye(4)
    T[:3, 3] = np.asarray(target) + (0.0, 0.0, r.height) + rng.uniform(-1, 1, 3) * r.xyz
    rpy = np.radians(rng.uniform(-1, 1, 3) * r.rpy_deg)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix() @ goal_rotation
    return T
