"""Policies: from the current and goal wrist images (and, for the oracle, the twin) to v_g and G.

Every policy returns v_g in the current camera frame (MuJoCo camera axes: the camera looks along
-z, image up is +y): translation [m] of the camera centre, then a rotation vector [rad]; and the
180 safety values G over :func:`twin.sphere.sphere_points` taken in that same frame.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
import pinocchio as pin

from twin.avoid import safety_values, world_elements
from twin.sphere import sphere_points
from twin.world import World

#: Distal finger links whose origins serve as the hand's edge reference points (§4.2).
EDGE_BODIES = ("LHAND_JOINT1_Link", "LHAND_JOINT3_Link")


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


def pose_difference(current: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(6,) motion from ``current`` to ``goal`` camera pose, in the current camera frame.

    Moving the camera by the translation in its own axes and then rotating it by the rotation
    vector reaches ``goal`` exactly: goal = current @ [exp(r), t].
    """
    rel = np.linalg.inv(current) @ goal
    return np.concatenate([rel[:3, 3], pin.log3(rel[:3, :3])])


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
        refs = np.vstack([cam[:3, 3]] + [world.data.body(b).xpos for b in EDGE_BODIES])
        points_world = sphere_points() @ cam[:3, :3].T
        return PolicyOutput(
            pose_difference(cam, self.goal_pose),
            safety_values(refs, self._elements, points_world),
        )
