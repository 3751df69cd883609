"""Clear the table: every object the hand can take, picked in turn and put in the drop zone.

Between picks the camera looks again with the arm at home, out of its view: what is left and
where is what perception sees now, not what the twin last believed (an object the last pick
knocked, one that was added). Without a camera the twin's own scene is carried over, each
place moving its object. Every round, each object outside the drop zone is tried as the
target in the twin: the hand must be able to take it (a primitive no wider than the hand
takes), its pre-grasp pose reachable and collision-free, its final approach and lift clear
of its neighbours. Of those that pass, the least obstructed goes first (the largest gap to
any other object), so that a crowded one is taken once its neighbours have gone. The objects
that pass nowhere are left, each with the twin's reason. The drop zone is a grid of slots
DROP_PITCH apart around its centre; each object goes to the first free slot the place's own
checks accept (planned while the pick lifts), or back where it stood when none does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from perception import Scene
from perception.roles import GRASP_WIDTH, refusal
from twin.errors import TwinError
from twin.goal import goal_pose
from twin.kinematics import ArmKinematics
from twin.world import World

from .grasp import plan_grasp

#: The drop zone's slots: a 3 x 2 grid this far apart [m] (an 80 mm box beside a 60 mm one
#: keeps the place's 10 mm gap either way round), x across the table's depth.
DROP_PITCH = 0.11
DROP_GRID = (3, 2)
#: An object whose centre is this near a slot is in the drop zone [m]: one put there lands
#: within a few millimetres; one that fell nearby is still to be cleared.
IN_ZONE = 0.02
#: Rounds at most: each takes one object (a table of 12 and a few retries).
MAX_ROUNDS = 16
#: Perception names objects afresh each look: one seen this near where a pick failed is
#: the same object [m].
SAME = 0.02


class Left(NamedTuple):
    """An object the clear leaves on the table and why."""

    id: str
    position: tuple[float, float]
    reason: str


class Candidate(NamedTuple):
    """An object the twin finds the hand can take, with its gap to the nearest other [m]."""

    id: str
    gap: float


def slots(centre: tuple[float, float]) -> list[tuple[float, float]]:
    """The drop zone's slots around ``centre``, row by row."""
    nx, ny = DROP_GRID
    return [
        (centre[0] + (i - (nx - 1) / 2) * DROP_PITCH, centre[1] + (j - (ny - 1) / 2) * DROP_PITCH)
        for j in range(ny)
        for i in range(nx)
    ]


def in_zone(position, zone: list[tuple[float, float]]) -> bool:
    """Whether an object centred at ``position`` stands in the drop zone."""
    return any(math.hypot(position[0] - x, position[1] - y) <= IN_ZONE for x, y in zone)


def as_target(scene: Scene, oid: str) -> Scene:
    """The scene with ``oid`` the target and every other object an obstacle."""
    objects = [
        o.model_copy(update={"role": "target" if o.id == oid else "obstacle"})
        for o in scene.objects
    ]
    return scene.model_copy(update={"objects": objects})


def assess(scene: Scene, oid: str, kin: ArmKinematics) -> Candidate | str:
    """``oid`` as the target in the twin: a candidate, or why the hand cannot take it."""
    target = next(o for o in scene.objects if o.id == oid)
    if why := refusal(target.kind, target.extents, target.fit, GRASP_WIDTH):
        return f"the hand cannot take it: {why}"
    try:
        world = World(as_target(scene, oid))
        goal = goal_pose(world, kin)
        plan_grasp(world, kin, goal.q)
    except TwinError as err:
        return str(err)
    return Candidate(oid, min(world.gaps(oid).values(), default=1.0))


def choose(
    scene: Scene, zone: list[tuple[float, float]], kin: ArmKinematics
) -> tuple[list[Candidate], list[Left]]:
    """The objects outside the drop zone the hand can take (least obstructed first); the rest."""
    takes, left = [], []
    for o in scene.objects:
        if in_zone(o.position, zone):
            continue
        verdict = assess(scene, o.id, kin)
        if isinstance(verdict, Candidate):
            takes.append(verdict)
        else:
            left.append(Left(o.id, (o.position[0], o.position[1]), verdict))
    return sorted(takes, key=lambda c: -c.gap), left


class ClearResult(NamedTuple):
    """How a clear ended: what went to the drop zone, what was left and why."""

    placed: list[str]
    left: list[Left]
    rounds: list[dict]


def run_clear(
    look: Callable[[int], Scene],
    pick_place: Callable[[int, Scene, list[tuple[float, float]]], tuple[bool, str]],
    drop: tuple[float, float],
    kin: ArmKinematics,
    say: Callable[[str], None] = lambda _: None,
) -> ClearResult:
    """Clear the table into the drop zone at ``drop``.

    Args:
        look: round k's scene (perceived again, or the twin's carried over).
        pick_place: picks round k's scene's target and puts it at the first of the free slots
            the twin accepts (back where it stood when none does); (placed, reason), the arm
            then at home.
        drop: the drop zone's centre [m].
        kin: the camera's kinematics (the robot's other joints as they stand).
        say: receives one line per round.
    """
    zone = slots(drop)
    placed: list[str] = []
    rounds: list[dict] = []
    failed: list[tuple[tuple[float, float], str]] = []  # where a pick or place failed, why
    left: list[Left] = []

    def failed_at(xy: tuple[float, float]) -> str | None:
        near = [why for at, why in failed if math.dist(at, xy) <= SAME]
        return near[0] if near else None

    for k in range(MAX_ROUNDS):
        scene = look(k)
        takes, left = choose(scene, zone, kin)
        left += [
            Left(c.id, _xy(scene, c.id), f"its pick failed: {why}")
            for c in takes
            if (why := failed_at(_xy(scene, c.id)))
        ]
        takes = [c for c in takes if not failed_at(_xy(scene, c.id))]
        if not takes:
            break
        oid = takes[0].id
        free = [s for s in zone if not any(in_zone(o.position, [s]) for o in scene.objects)]
        if not free:
            left += [Left(c.id, _xy(scene, c.id), "the drop zone is full") for c in takes]
            break
        say(f"round {k + 1}: {oid} (of {len(takes)} the hand can take) to the drop zone")
        ok, reason = pick_place(k, as_target(scene, oid), free)
        rounds.append({"round": k + 1, "object": oid, "placed": ok, "reason": reason})
        if ok:
            placed.append(oid)
        else:
            failed.append((_xy(scene, oid), reason))
    return ClearResult(placed, left, rounds)


def _xy(scene: Scene, oid: str) -> tuple[float, float]:
    o = next(o for o in scene.objects if o.id == oid)
    return o.position[0], o.position[1]
