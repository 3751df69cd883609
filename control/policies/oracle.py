"""The oracle policy: the true pose difference and eq. (1), read from the twin."""

from __future__ import annotations

import numpy as np

from twin.avoid import hand_safety, world_elements
from twin.pose import pose_difference
from twin.world import World

from .base import PolicyOutput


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
        elements = self._elements
        return PolicyOutput(
            pose_difference(cam, self.goal_pose), lambda: hand_safety(world, elements)
        )
