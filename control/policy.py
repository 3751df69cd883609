"""Policies: from the current and goal wrist images (and, for the oracle, the twin) to v_g and G.

Every policy returns v_g in the current camera frame (MuJoCo camera axes: the camera looks along
-z, image up is +y): translation [m] of the camera centre, then a rotation vector [rad]; and the
180 safety values G over :func:`twin.sphere.sphere_points` taken in that same frame.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from twin.avoid import hand_safety, world_elements
from twin.pose import pose_difference
from twin.world import World


class PolicyOutput(NamedTuple):
    """What a policy proposes for one step."""

    v_g: np.ndarray  # (6,) [m, rad], current camera frame
    safety: np.ndarray  # (N,) G_n in [0, 1]


class Policy(Protocol):
    """Anything that maps images (and the twin's state) to a motion and a safety map."""

    name: str

    def act(self, current: np.ndarray, goal: np.ndarray, world: World) -> PolicyOutput:
        """Propose v_g and G for the current step."""
        ...


class OraclePolicy:
    """The true pose difference read from the twin, and eq. (1) on the true obstacles.

    The physical limit of the method: what perfect networks would output.

    Args:
        goal_pose: 4x4 goal camera pose.
    """

    name = "oracle"

    def __init__(self, goal_pose: np.ndarray) -> None:
        self.goal_pose = goal_pose
        self._elements: np.ndarray | None = None

    def act(self, current: np.ndarray, goal: np.ndarray, world: World) -> PolicyOutput:
        """v_g = the pose difference; G = eq. (1) at the camera and the fingertips."""
        cam = world.camera_pose()
        if self._elements is None:
            self._elements = world_elements(world)
        return PolicyOutput(
            pose_difference(cam, self.goal_pose), hand_safety(world, self._elements)
        )
