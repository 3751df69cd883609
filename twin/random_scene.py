"""Random table scenes of the paper's §6.2–6.3: a primitive target and 0–3 obstacles near it.

Targets are boxes or cylinders with short side 30–60 mm, long side 40–150 mm and height
20–60 mm; obstacles have the same shapes, their centres 70–120 mm horizontally from the target
(where the hand is at the goal). Scenes the twin refuses (overlap, off the table) are redrawn.
"""

from __future__ import annotations

import math

import numpy as np

from perception import Scene, SceneError, scene_from_dict
from perception.geometry import yaw_quaternion
from perception.scene import NOMINAL_TABLE

from .errors import SceneRejected
from .world import World

TABLE = NOMINAL_TABLE.model_dump()
TARGET_AREA = ((0.30, 0.42), (0.04, 0.26))  # x, y ranges of the target's centre [m]


def _primitive(rng: np.random.Generator, oid: str, role: str, xy: np.ndarray) -> dict:
    short, long_ = sorted((rng.uniform(0.03, 0.06), rng.uniform(0.04, 0.15)))
    height = rng.uniform(0.02, 0.06)
    yaw = rng.uniform(-math.pi, math.pi)
    o = {
        "id": oid,
        "role": role,
        "position": [float(xy[0]), float(xy[1]), TABLE["height"] + height / 2],
        "quaternion": yaw_quaternion(yaw),
    }
    if rng.random() < 0.5:
        o.update(kind="box", size=[short, long_, height])
    else:
        o.update(kind="cylinder", radius=short / 2, height=height)
    return o


def random_scene(
    rng: np.random.Generator,
    obstacles: int | None = None,
    tries: int = 100,
    anchor: tuple[float, float] = (0.0, 0.0),
    distance: tuple[float, float] = (0.07, 0.12),
) -> Scene:
    """A valid scene; ``obstacles`` None draws 0-3.

    Args:
        rng: random generator.
        obstacles: number of obstacles, or None for 0-3.
        tries: draws before giving up.
        anchor: where obstacles gather, as an offset from the target's centre [m]: the
            target itself by default (where the hand is at the goal).
        distance: range of the obstacles' horizontal distances from the anchor [m].

    Raises:
        SceneRejected: no valid scene in ``tries`` draws.
    """
    n = int(rng.integers(0, 4)) if obstacles is None else obstacles
    for _ in range(tries):
        t_xy = np.array([rng.uniform(*TARGET_AREA[0]), rng.uniform(*TARGET_AREA[1])])
        objects = [_primitive(rng, "target", "target", t_xy)]
        for k in range(n):
            a, r = rng.uniform(-math.pi, math.pi), rng.uniform(*distance)
            xy = t_xy + np.asarray(anchor) + r * np.array([math.cos(a), math.sin(a)])
            objects.append(_primitive(rng, f"obstacle_{k}", "obstacle", xy))
        try:
            scene = scene_from_dict(
                {"table": TABLE, "objects": objects, "source": "random scene (paper §6.2-6.3)"}
            )
            World(scene)
            return scene
        except (SceneError, SceneRejected):
            continue
    raise SceneRejected(f"no valid random scene with {n} obstacles in {tries} draws")
