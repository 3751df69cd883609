"""Random worlds for the evaluation: a target, 0-4 others, a board, a camera pose and a light.

Drawn where HIRO's left hand can take the target and nothing starts under its hanging arms:
the target (a white box or cylinder) in the paper's target area; the others in front of it
and to its right, no taller than 80 mm: 0-3 of them neither box nor cylinder (mugs, bottles,
bowls, tapered cans), boxes touching face to face or one stacked on another. The ChArUco
board lies at the table's left corner, clear of them all. The camera stands somewhere
across the table (the stack must calibrate it), and the light and the table's colour change
from world to world.
"""

from __future__ import annotations

import math

import numpy as np

from .world import BoardPlacement, CameraPlacement, Look, ObjectSpec, WorldSpec

BOARD = BoardPlacement(origin=(0.22, 0.45), yaw_deg=0.0)  # spans x 0.22-0.50, y 0.25-0.45
TARGET_AREA = ((0.36, 0.44), (0.04, 0.16))  # x, y of the target's centre [m]
OTHER_AREA = ((0.36, 0.56), (-0.26, 0.18))
WHITE = (0.95, 0.95, 0.95, 1.0)
#: The others' colours: none near the target's white.
COLOURS = ((0.55, 0.55, 0.6), (0.25, 0.35, 0.65), (0.3, 0.55, 0.3), (0.7, 0.3, 0.25),
           (0.6, 0.5, 0.2), (0.35, 0.3, 0.3))  # fmt: skip
TABLES = ((0.5, 0.5, 0.5), (0.62, 0.5, 0.36), (0.3, 0.3, 0.32), (0.45, 0.5, 0.55))
GAP = 0.03  # between objects that do not touch [m]
ODD = ("mug", "bottle", "bowl", "can")  # neither box nor cylinder
#: How a mug's handle, a bowl's rim and a can's base reach past ``radius`` [m].
REACH = {"mug": 0.03, "bowl": 0.0, "bottle": 0.0, "can": 0.0}


def _radius(o: ObjectSpec) -> float:
    """The footprint's enclosing radius [m]."""
    if o.shape == "box":
        return math.hypot(o.size[0], o.size[1]) / 2
    return o.radius + REACH.get(o.shape, 0.0)


def _shape(rng: np.random.Generator, oid: str, xy, odd: bool, white: bool) -> ObjectSpec:
    height = float(rng.uniform(0.03, 0.08))
    rgba = WHITE if white else (*COLOURS[int(rng.integers(len(COLOURS)))], 1.0)
    common = {"id": oid, "position": tuple(float(v) for v in xy), "mass": 0.15, "rgba": rgba}
    if odd:
        shape = ODD[int(rng.integers(len(ODD)))]
        radius = {"mug": (0.03, 0.04), "bottle": (0.025, 0.035), "bowl": (0.045, 0.06),
                  "can": (0.025, 0.035)}[shape]  # fmt: skip
        if shape == "bowl":
            height = float(rng.uniform(0.03, 0.05))
        return ObjectSpec(shape=shape, radius=float(rng.uniform(*radius)), height=height, **common)
    if rng.random() < 0.6:
        short, long_ = sorted((rng.uniform(0.03, 0.06), rng.uniform(0.04, 0.10)))
        return ObjectSpec(
            shape="box", size=(short, long_, height), yaw_deg=float(rng.uniform(-90, 90)), **common
        )
    return ObjectSpec(
        shape="cylinder", radius=float(rng.uniform(0.015, 0.03)), height=height, **common
    )


def _look(rng: np.random.Generator) -> tuple[CameraPlacement, Look]:
    """Where the camera stands across the table, and the light and the table's colour."""
    at = CameraPlacement()
    camera = CameraPlacement(
        position=tuple(float(v) for v in np.add(at.position, rng.uniform(
            (-0.04, -0.02, -0.04), (0.04, 0.02, 0.04)))),
        look_at=tuple(float(v) for v in np.add(at.look_at, rng.uniform(
            (-0.02, -0.01, 0.0), (0.02, 0.01, 0.0)))),
    )  # fmt: skip
    look = Look(
        light_position=(float(rng.uniform(0.0, 0.8)), float(rng.uniform(-0.5, 0.5)),
                        float(rng.uniform(1.5, 2.5))),
        light=float(rng.uniform(0.45, 0.8)),
        ambient=float(rng.uniform(0.05, 0.2)),
        table_rgba=(*TABLES[int(rng.integers(len(TABLES)))], 1.0),
    )  # fmt: skip
    return camera, look


def random_world(seed: int) -> WorldSpec:
    """One world of the evaluation, the same for the same seed."""
    rng = np.random.default_rng(seed)
    xy = [rng.uniform(*TARGET_AREA[0]), rng.uniform(*TARGET_AREA[1])]
    objects = [_shape(rng, "target", xy, False, True)]
    odd = int(rng.integers(0, 4))
    for k in range(int(rng.integers(0, 5))):
        for _ in range(100):
            last = objects[-1]
            if len(objects) > 1 and last.shape == "box" and last.on is None and rng.random() < 0.15:
                if (top := _stacked(rng, f"object_{k}", last)) is not None:
                    objects.append(top)
                    break
            o = _shape(rng, f"object_{k}", (0.0, 0.0), k < odd, False)
            touching = (
                len(objects) > 1 and last.shape == o.shape == "box" and last.on is None
                and rng.random() < 0.4
            )  # fmt: skip
            if touching:  # beside the last box, face to face along y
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
    camera, look = _look(rng)
    return WorldSpec(objects=objects, board=BOARD, camera=camera, look=look)


def _stacked(rng: np.random.Generator, oid: str, under: ObjectSpec) -> ObjectSpec | None:
    """A smaller box on top of ``under``, the two no taller than 80 mm; None if none fits."""
    room = 0.08 - under.tall()
    if room < 0.02:
        return None
    return ObjectSpec(
        id=oid, shape="box", on=under.id, position=under.position, yaw_deg=under.yaw_deg,
        size=(under.size[0] * 0.8, under.size[1] * 0.8, float(rng.uniform(0.02, room))),
        rgba=(*COLOURS[int(rng.integers(len(COLOURS)))], 1.0), mass=0.08,
    )  # fmt: skip


def _fits(o: ObjectSpec, placed: list[ObjectSpec], touching: bool) -> bool:
    """Clear of the others (of all but its neighbour when touching) and of the board."""
    x, y = o.position
    if not (OTHER_AREA[0][0] <= x <= OTHER_AREA[0][1] and OTHER_AREA[1][0] <= y <= 0.20):
        return False
    others = placed[:-1] if touching else placed
    return all(
        math.dist(o.position, p.position) > _radius(o) + _radius(p) + GAP for p in others
    ) and not (x - _radius(o) < 0.52 and y + _radius(o) > 0.24)
