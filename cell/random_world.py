"""Random worlds for the evaluation: a target, 0-4 others (mugs, touching boxes), a board.

Drawn where HIRO's left hand can take the target and nothing starts under its hanging arms:
the target in the paper's target area, the others in front of it and to its right, no taller
than 80 mm; the ChArUco board at the table's left corner, clear of them all.
"""

from __future__ import annotations

import math

import numpy as np

from .world import BoardPlacement, ObjectSpec, WorldSpec

BOARD = BoardPlacement(origin=(0.22, 0.45), yaw_deg=0.0)  # spans x 0.22-0.50, y 0.25-0.45
TARGET_AREA = ((0.36, 0.44), (0.04, 0.16))  # x, y of the target's centre [m]
OTHER_AREA = ((0.36, 0.56), (-0.26, 0.18))
WHITE = (0.95, 0.95, 0.95, 1.0)
GAP = 0.03  # between objects that do not touch [m]


def _radius(o: ObjectSpec) -> float:
    """The footprint's enclosing radius [m]."""
    if o.shape == "box":
        return math.hypot(o.size[0], o.size[1]) / 2
    return o.radius + (0.03 if o.shape == "mug" else 0.0)


def _shape(rng: np.random.Generator, oid: str, xy, mug: bool, white: bool) -> ObjectSpec:
    height = float(rng.uniform(0.03, 0.08))
    common = {"id": oid, "position": tuple(float(v) for v in xy), "mass": 0.15}
    if white:
        common["rgba"] = WHITE
    if mug:
        return ObjectSpec(
            shape="mug", radius=float(rng.uniform(0.03, 0.04)), height=height, **common
        )
    if rng.random() < 0.6:
        short, long_ = sorted((rng.uniform(0.03, 0.06), rng.uniform(0.04, 0.10)))
        return ObjectSpec(
            shape="box", size=(short, long_, height), yaw_deg=float(rng.uniform(-90, 90)), **common
        )
    return ObjectSpec(
        shape="cylinder", radius=float(rng.uniform(0.015, 0.03)), height=height, **common
    )


def random_world(seed: int) -> WorldSpec:
    """One world of the evaluation, the same for the same seed."""
    rng = np.random.default_rng(seed)
    xy = [rng.uniform(*TARGET_AREA[0]), rng.uniform(*TARGET_AREA[1])]
    objects = [_shape(rng, "target", xy, False, True)]
    mugs = int(rng.integers(0, 4))
    for k in range(int(rng.integers(0, 5))):
        for _ in range(100):
            touching = len(objects) > 1 and objects[-1].shape == "box" and rng.random() < 0.4
            o = _shape(rng, f"object_{k}", (0.0, 0.0), k < mugs, False)
            if touching and o.shape == "box":  # beside the last box, face to face along y
                last = objects[-1]
                y = last.position[1] - (last.size[1] + o.size[1]) / 2
                o = o.model_copy(update={"position": (last.position[0], y), "yaw_deg": 0.0})
                objects[-1] = last.model_copy(update={"yaw_deg": 0.0})
            else:
                o = o.model_copy(
                    update={"position": (rng.uniform(*OTHER_AREA[0]), rng.uniform(*OTHER_AREA[1]))}
                )
            if _fits(o, objects, touching):
                objects.append(o)
                break
    return WorldSpec(objects=objects, board=BOARD)


def _fits(o: ObjectSpec, placed: list[ObjectSpec], touching: bool) -> bool:
    """Clear of the others (of all but its neighbour when touching) and of the board."""
    x, y = o.position
    if not (OTHER_AREA[0][0] <= x <= OTHER_AREA[0][1] and OTHER_AREA[1][0] <= y <= 0.20):
        return False
    others = placed[:-1] if touching else placed
    return all(
        math.dist(o.position, p.position) > _radius(o) + _radius(p) + GAP for p in others
    ) and not (x - _radius(o) < 0.52 and y + _radius(o) > 0.24)
