"""Collision-safety values of eq. (1): how much moving towards a point nears an obstacle.

Obstacles are approximated by 10 mm cubes (the paper's "obstacle elements", §6.3). For each
reference point p on the hand and each measuring point g_n, the value is the largest cosine
between g_n and the direction from p to an element, or 0; G_n is the maximum over the
reference points (§4.2: the hand centre plus points on the hand's edges).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from perception import SceneObject
from perception.geometry import yaw_matrix

from .sphere import sphere_points
from .world import World

ELEMENT_SIZE = 0.010  # [m]
#: Distal finger links whose origins serve as the hand's edge reference points (§4.2).
EDGE_BODIES = ("LHAND_JOINT1_Link", "LHAND_JOINT3_Link")


def obstacle_elements(obj: SceneObject, size: float = ELEMENT_SIZE) -> np.ndarray:
    """(M, 3) centres of the cubes of side ``size`` whose centres lie inside ``obj`` [m]."""
    ex, ey, ez = obj.extents
    axes = [np.arange(-e / 2 + size / 2, e / 2, size) for e in (ex, ey, ez)]
    axes = [a if a.size else np.zeros(1) for a in axes]
    local = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    if obj.kind == "cylinder":
        assert obj.radius is not None
        local = local[np.hypot(local[:, 0], local[:, 1]) <= obj.radius]
    return local @ yaw_matrix(obj.yaw).T + obj.position


def safety_values(
    reference_points: np.ndarray, elements: np.ndarray, measuring_points: np.ndarray
) -> np.ndarray:
    """Eq. (1) over several reference points: (N,) values in [0, 1].

    Args:
        reference_points: (P, 3) points on the hand [m], world frame.
        elements: (M, 3) obstacle element centres [m], world frame.
        measuring_points: (N, 3) unit directions g_n, world frame.
    """
    if len(elements) == 0:
        return np.zeros(len(measuring_points))
    d = elements[None, :, :] - np.atleast_2d(reference_points)[:, None, :]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    cos = np.einsum("nk,pmk->npm", measuring_points, d)
    return np.maximum(cos.max(axis=(1, 2)), 0.0)


def world_elements(world: World) -> np.ndarray:
    """Obstacle elements of every obstacle of the world's scene."""
    parts = [obstacle_elements(o) for o in world.scene.objects if o.role == "obstacle"]
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def hand_safety(world: World, elements: np.ndarray) -> np.ndarray:
    """(180,) G_n at the world's current hand pose, measuring points in the camera frame.

    The reference points are the camera's optical centre (the hand centre the paper's
    Fig. 3 uses) and the two distal finger links (its edge points). The measuring points are
    :func:`twin.sphere.sphere_points` in the camera's axes, so the map moves with the hand,
    as CNN_avoid sees it.
    """
    cam = world.camera_pose()
    refs = np.vstack([cam[:3, 3]] + [world.data.body(b).xpos for b in EDGE_BODIES])
    return safety_values(refs, elements, sphere_points() @ cam[:3, :3].T)


#: The wrist and the fingers: the part of the robot eq. (1)'s reference points stand for.
HAND_BODIES = ("LARM_JOINT5_Link", *(f"LHAND_JOINT{i}_Link" for i in range(4)))


class Clearance(NamedTuple):
    """How far the hand is from every obstacle, and how far a turn of it sweeps."""

    distance: float  # [m] from the hand's surface to the nearest obstacle; inf with none
    radius: float  # [m] from the camera centre to the farthest point of the hand


def hand_clearance(world: World, max_distance: float = 0.5) -> Clearance:
    """The :class:`Clearance` of the hand at the world's current arm pose.

    A motion of the camera by t [m] and a rotation by r [rad] about its centre moves no point
    of the hand by more than ``t + radius * r``: while that stays below ``distance`` the hand
    cannot reach an obstacle, which eq. (1), blind to distance, cannot tell.
    """
    m, d = world.model, world.data
    hand_ids = {m.body(b).id for b in HAND_BODIES}
    hand = [g for g in world.robot_geoms if m.geom_bodyid[g] in hand_ids]
    centre = world.camera_pose()[:3, 3]
    radius = max(float(np.linalg.norm(d.geom_xpos[g] - centre) + m.geom_rbound[g]) for g in hand)
    obstacles = [world.object_geoms[o.id] for o in world.scene.objects if o.role == "obstacle"]
    distance = min(
        (mujoco.mj_geomDistance(m, d, g, o, max_distance, None) for g in hand for o in obstacles),
        default=math.inf,
    )
    return Clearance(math.inf if distance >= max_distance else float(distance), radius)
