"""The pre-grasp goal: where the wrist camera must be just before the hand closes.

The paper's reference point lies 80 mm above the target's centre; there the camera looks
straight down and its x axis (the direction the fingers close along) lies across the
target's short side. Over a target taller than the paper's (above 60 mm) that point lies
less than TOP_CLEARANCE above its top, or inside it: the goal rises to TOP_CLEARANCE above
the top, so the wrist camera sees the top as it sees the paper's tallest one, and the
fingers go down from there to the grasp height. Of the two yaws across the short side (a
half-turn apart) the one nearer the current camera yaw is taken, so the wrist never winds
round needlessly. About a cylinder the current yaw is kept unless the open hand there touches
a neighbour; then the goal turns (CYLINDER_TURNS).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from perception import SceneObject
from perception.geometry import yaw_matrix
from perception.roles import GRASP_WIDTH, refusal

from .errors import UnreachableError
from .ik import solve_ik
from .kinematics import ArmKinematics
from .world import World

#: Height of the camera above the target's centre at the goal [m] (paper §6.2).
GOAL_STANDOFF = 0.08
#: Least height of the camera above the target's top at the goal [m]: that of the paper's
#: tallest target (60 mm) at GOAL_STANDOFF.
TOP_CLEARANCE = 0.05
#: Turns tried about a cylinder, from the current yaw, in order [rad]: any closing direction
#: fits it, and at the first an open finger may hang on a neighbour.
CYLINDER_TURNS = (0.0, math.pi / 4, -math.pi / 4, math.pi / 2)


def goal_height(target: SceneObject) -> float:
    """Height of the goal camera above the target's centre [m]: clear of a tall one's top."""
    return max(GOAL_STANDOFF, target.extents[2] / 2 + TOP_CLEARANCE)


def raised(target: SceneObject) -> float:
    """How far a tall target raises the goal, and the start ranges around it, [m] (else 0)."""
    return goal_height(target) - GOAL_STANDOFF


def look_down_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """4x4 camera pose (MuJoCo convention) at ``position`` looking straight down.

    Args:
        position: optical centre in WAIST [m].
        yaw: angle of the camera's x axis from world x, about world z [rad].
    """
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(yaw)  # the camera's z is world z: it looks along -z, i.e. down
    T[:3, 3] = position
    return T


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def grasp_yaw(target: SceneObject, current_yaw: float) -> float:
    """Camera yaw that puts its x axis across the target's short side [rad]."""
    if target.kind == "cylinder":
        return current_yaw  # any closing direction fits a cylinder
    ex, ey, _ = target.extents
    short_axis = target.yaw + (0.0 if ex <= ey else math.pi / 2)
    candidates = (short_axis, short_axis + math.pi)
    return min(candidates, key=lambda y: abs(_wrap(y - current_yaw)))


def target_reference(world: World) -> np.ndarray:
    """The point eq. (8) keeps in view: the centre of the target's top face (the red cross)."""
    t = world.scene.target
    return np.asarray(t.position) + (0.0, 0.0, t.extents[2] / 2)


class Goal(NamedTuple):
    """The pre-grasp goal."""

    camera_pose: np.ndarray  # 4x4, MuJoCo convention
    q: np.ndarray  # left-arm joint angles [rad]


def goal_pose(world: World, kin: ArmKinematics, standoff: float | None = None) -> Goal:
    """Solve the pre-grasp pose of the scene's target, collision-free and within limits.

    Raises:
        UnreachableError: the message names the target and its position, or why the hand
            cannot take it (an envelope, or wider than the open hand).
    """
    target = world.scene.target
    standoff = goal_height(target) if standoff is None else standoff
    index = world.scene.objects.index(target)
    why = refusal(target.kind, target.extents, target.fit, GRASP_WIDTH)
    if why is not None:
        raise UnreachableError(f"objects[{index}] ({target.id}): the hand cannot take it: {why}")
    current = world.camera_pose()
    current_yaw = math.atan2(current[1, 0], current[0, 0])
    yaws = (
        [current_yaw + turn for turn in CYLINDER_TURNS]
        if target.kind == "cylinder"
        else [grasp_yaw(target, current_yaw)]
    )
    home_q = world.arm_q

    def collision_free(q: np.ndarray) -> bool:
        world.set_arm(q)
        free = not world.robot_contacts()
        world.set_arm(home_q)
        return free

    above = np.asarray(target.position) + (0.0, 0.0, standoff)
    for yaw in yaws:
        pose = look_down_pose(above, yaw)
        try:
            return Goal(pose, solve_ik(kin, pose, seeds=[home_q], accept=collision_free).q)
        except UnreachableError as err:
            last = err
    turns = f" (at {len(yaws)} yaws about it)" if len(yaws) > 1 else ""
    raise UnreachableError(
        f"objects[{index}] ({target.id}) at position {list(target.position)}: "
        f"the pre-grasp pose {standoff * 1000:.0f} mm above it is not reachable{turns}: {last}"
    ) from None
