"""The grasp after the servo: final approach, close, lift and hold, planned in the twin.

The servo ends at the paper's pre-grasp pose, the camera 80 mm above the target's centre: the
open fingertips are then still above most targets' tops. The final approach lowers the hand
straight down until the pads' centres are at the target's mid-height (the fingertips no lower
than 8 mm above the table) or the palm is just above the target, whichever comes first; the
hand closes with a set effort, lifts 50 mm and holds.

:func:`plan_grasp` turns that into joint waypoints (inverse kinematics every 4 mm of the
straight line, each checked collision-free in the twin). :func:`predict` (or
:class:`Prediction`, half by half) runs the same waypoints and hand commands in the twin's
physics copy (:class:`twin.grasp_physics.GraspPhysics`): the object must rise with the hand by
at least 45 mm and not slip in the fingers.
"""

from __future__ import annotations

import itertools
import math
from enum import StrEnum
from typing import NamedTuple

import mujoco
import numpy as np

from drivers.hand import HAND_CLOSE, HAND_OPEN, finger_angles, width_of
from perception import Scene
from perception.geometry import yaw_matrix
from twin.errors import TwinError, UnreachableError
from twin.grasp_physics import FINGER_GEOMS, PAD_LENGTH, GraspPhysics
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.world import World

#: Fingertips kept above the table, palm kept above the target's top at the bottom [m]. Pads
#: that reach lower rub the table as they close and the pinch slips.
TIP_CLEARANCE = 0.008
PALM_CLEARANCE = 0.005
#: Gap left each side of the target by the fingers as they go down [m]: the hand opens only
#: this much wider than the target, so the fingers pass between it and its neighbours.
SIDE_CLEARANCE = 0.012
#: Least distance from a finger to an obstacle on the way down, the close and the lift [m]: the
#: physics copy's flat pads reach up to 2.9 mm beyond the twin's capsules at their corners.
FINGER_MARGIN = 0.003
#: Turns tried for a cylinder, whose pinch can come from any side [rad]; turn resolution [rad].
CYLINDER_TURNS = (0.0, np.pi / 4, -np.pi / 4, np.pi / 2)
TURN_STEP = 0.1
#: Straight-line resolution and speed of the final approach and the lift.
WAYPOINT_STEP = 0.004  # [m]: one servo period (80 ms) at SPEED
SPEED = 0.05  # [m/s]
LIFT = 0.05  # [m]
#: Effort of the close [%], and the time given to the fingers to close and settle [s].
GRASP_EFFORT = 60.0
CLOSE_SECONDS = 0.8
#: Time given to the fingers to narrow to the pre-grasp width before going down [s].
PRESHAPE_SECONDS = 0.4
HOLD_SECONDS = 1.0
#: Success: the object rose at least this much [m] and moved in the hand less than this [m].
MIN_RISE = 0.045
MAX_SLIP = 0.005


class GraspError(TwinError):
    """The final approach cannot be planned (blocked or out of reach)."""


class GraspPlan(NamedTuple):
    """Joint waypoints of the grasp and the hand commands between them."""

    descend: list[np.ndarray]  # from the servo's end to the bottom [rad], first = start
    lift: list[np.ndarray]  # from the bottom up by LIFT [rad]
    depth: float  # how far the hand goes down [m]
    open_width: float  # [m]: the pre-grasp width the fingers go down at
    close_width: float  # [m]
    effort: float  # [%]

    @property
    def step_seconds(self) -> float:
        """Time between two waypoints [s]."""
        return WAYPOINT_STEP / SPEED


def _clearance(world: World, geoms: list[int], other: int) -> float:
    m, d = world.model, world.data
    return min(mujoco.mj_geomDistance(m, d, g, other, 1.0, None) for g in geoms)


def straight_line(
    kin: ArmKinematics,
    q: np.ndarray,
    goal: np.ndarray,
    n: int,
    check,
    random_restarts: int = 48,
) -> list[np.ndarray]:
    """``n`` waypoints (and ``q``) moving the camera in a straight line from ``q`` to ``goal``.

    Its position moves evenly and its yaw turns evenly about the vertical, each waypoint an IK
    solution from the last; ``check`` is called with each and raises where it is not safe.

    Raises:
        twin.errors.UnreachableError: a waypoint is out of reach.
    """
    start = kin.pose(q)
    turn = math.remainder(
        math.atan2(goal[1, 0], goal[0, 0]) - math.atan2(start[1, 0], start[0, 0]), 2 * math.pi
    )
    out, seed = [np.asarray(q, dtype=float)], np.asarray(q, dtype=float)
    for k in range(1, n + 1):
        pose = start.copy()
        pose[:3, :3] = yaw_matrix(turn * k / n) @ start[:3, :3]
        pose[:3, 3] = start[:3, 3] + (goal[:3, 3] - start[:3, 3]) * k / n
        seed = solve_ik(kin, pose, seeds=[seed], random_restarts=random_restarts).q
        check(seed)
        out.append(seed)
    return out


def vertical_line(kin: ArmKinematics, q: np.ndarray, dz: float, check) -> list[np.ndarray]:
    """Waypoints every WAYPOINT_STEP along the camera moving ``dz`` [m] vertically from ``q``.

    ``check`` is called with each waypoint and raises GraspError where it is not safe.
    """
    goal = kin.pose(q)
    goal[2, 3] += dz
    return straight_line(kin, q, goal, max(1, int(np.ceil(abs(dz) / WAYPOINT_STEP))), check)


def paced(start: np.ndarray, targets: list[np.ndarray], max_step: np.ndarray) -> list[np.ndarray]:
    """``targets`` from ``start`` with steps split so that no joint moves more than ``max_step``.

    A straight line's waypoints are 4 mm apart at the hand; near the edge of the reach one
    of them can ask a joint for more than it moves in a period, and the arm falls behind.
    """
    out, last = [], np.asarray(start, dtype=float)
    for target in targets:
        n = max(1, int(np.ceil(np.max(np.abs(target - last) / max_step) - 1e-9)))
        out += [last + (target - last) * k / n for k in range(1, n + 1)]
        last = np.asarray(target, dtype=float)
    return out


def _turn(kin: ArmKinematics, q: np.ndarray, angle: float, check) -> list[np.ndarray]:
    """Waypoints turning the hand ``angle`` [rad] about the camera's (vertical) optical axis.

    ``check`` as :func:`vertical_line`'s.
    """
    start = kin.pose(q)
    n = int(np.ceil(abs(angle) / TURN_STEP))
    out, seed = [], np.asarray(q, dtype=float)
    for k in range(1, n + 1):
        pose = start.copy()
        pose[:3, :3] = yaw_matrix(angle * k / n) @ start[:3, :3]
        seed = solve_ik(kin, pose, seeds=[seed]).q
        check(seed)
        out.append(seed)
    return out


def _sweep(world: World, q: np.ndarray, across: float, near) -> None:
    """Check the pads' path as they close from their width now to the target's ``across``."""
    open_now = world.fingers
    world.set_arm(q)
    try:
        for width in np.linspace(width_of(open_now[0]), across, 6):
            world.set_fingers(np.array(finger_angles(width)))
            near("close")
    finally:
        world.set_fingers(open_now)


def plan_grasp(
    world: World, kin: ArmKinematics, q: np.ndarray, effort: float = GRASP_EFFORT
) -> GraspPlan:
    """The grasp from the servo's end ``q`` [rad], in the twin's geometry.

    The fingers go down fully open (HandOpen), which forgives the most misalignment; when that
    passes too near a neighbour, opened just SIDE_CLEARANCE wider than the target each side.
    A cylinder can be closed on from any side: if neither width passes at the servo's yaw, the
    hand first turns about its vertical axis (45°, then 90°) to close away from the neighbour.

    Raises:
        GraspError: at every width, the line down or up is out of reach or touches something.
    """
    t = world.scene.target
    across = min(t.extents[:2])  # the goal closes across a box's short side
    home, fingers_now = world.arm_q, world.fingers
    widths = sorted({HAND_OPEN, min(HAND_OPEN, across + 2 * SIDE_CLEARANCE)}, reverse=True)
    turns = CYLINDER_TURNS if t.kind == "cylinder" else (0.0,)
    failures = []
    try:
        for turn, width in itertools.product(turns, widths):
            world.set_fingers(np.array(finger_angles(width)))
            try:
                descend, lift, depth = _lines(world, kin, q, turn)
            except GraspError as err:
                at = f" turned {np.degrees(turn):+.0f} deg" if turn else ""
                failures.append(f"at {width * 1000:.0f} mm{at}: {err}")
                continue
            return GraspPlan(descend, lift, depth, width, HAND_CLOSE, effort)
    finally:
        world.set_fingers(fingers_now)
        world.set_arm(home)
    raise GraspError("; ".join(failures))


def _lines(
    world: World, kin: ArmKinematics, q: np.ndarray, turn: float
) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """The turn and descent, the lift, and the depth; the fingers as they are in ``world``."""
    m = world.model
    fingers = [m.geom(n).id for n in FINGER_GEOMS]
    t = world.scene.target
    target = world.object_geoms[t.id]
    palm = [  # the robot's collision geoms, fingers aside (visual ones never touch)
        g
        for g in world.robot_geoms
        if g not in fingers and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    others = [g for oid, g in world.object_geoms.items() if oid != t.id]
    tips = max(TIP_CLEARANCE, t.extents[2] / 2 - PAD_LENGTH / 2)

    def near(phase: str) -> None:
        for g in others:
            if (gap := _clearance(world, fingers, g)) < FINGER_MARGIN:
                raise GraspError(
                    f"{phase} blocked: a finger passes {gap * 1000:.1f} mm from "
                    f"{m.geom(g).name} (needs {FINGER_MARGIN * 1000:.0f})"
                )

    def free(q_k: np.ndarray) -> None:
        world.set_arm(q_k)
        if hit := world.robot_contacts():
            robot, other, d = hit[0]
            raise GraspError(
                f"final approach blocked: {robot} touches {other} ({d * 1000:.1f} mm deep)"
            )
        near("final approach")

    def clear_of_others(q_k: np.ndarray) -> None:
        world.set_arm(q_k)
        if hit := [c for c in world.robot_contacts() if c[1] != t.id]:
            robot, other, d = hit[0]
            raise GraspError(f"lift blocked: {robot} touches {other} ({d * 1000:.1f} mm deep)")
        near("lift")

    try:
        turned = [np.asarray(q, dtype=float), *_turn(kin, q, turn, free)]
        world.set_arm(turned[-1])
        depth = max(
            0.0,
            min(
                _clearance(world, fingers, world.table_geom) - tips,
                _clearance(world, palm, target) - PALM_CLEARANCE,
            ),
        )
        descend = turned[:-1] + vertical_line(kin, turned[-1], -depth, free)
        _sweep(world, descend[-1], min(t.extents[:2]), near)
        lift = vertical_line(kin, descend[-1], LIFT, clear_of_others)
    except UnreachableError as err:
        raise GraspError(f"the grasp's straight line is out of reach: {err}") from None
    return descend, lift, depth


class GraspOutcome(StrEnum):
    """What the physics saw: what decisions read (the verdict's reason only describes it)."""

    held = "held"
    collision = "collision"
    dropped = "dropped"
    slipped = "slipped"


class GraspVerdict(NamedTuple):
    """What the twin's physics says of a grasp."""

    grasped: bool  # the outcome is held
    outcome: GraspOutcome
    reason: str
    rise_mm: float  # object's rise from closed to the end of the hold
    slip_mm: float  # largest move of the object in the hand after closing
    collisions: int  # physics steps with a robot contact other than the pinch
    sim_seconds: float


def _in_hand(ph: GraspPhysics) -> np.ndarray:
    return np.linalg.inv(ph.hand_pose()) @ ph.object_pose()


class Prediction:
    """A grasp in the twin's physics copy, in two parts: the descent, then the close and the lift.

    The pick needs the descent's word before it goes down, and the rest's before it closes
    the hand: it runs :meth:`close_and_lift` while the arm descends, and waits only for the
    descent, which the constructor runs.

    Args:
        scene: the twin's scene, or a perturbed truth.
        plan: the grasp to run.
    """

    def __init__(self, scene: Scene, plan: GraspPlan) -> None:
        self._plan = plan
        ph = GraspPhysics(scene, plan.descend[0], np.array(finger_angles(HAND_OPEN)))
        if plan.open_width != HAND_OPEN:  # the hand is open at the start: the pick waits otherwise
            ph.set_fingers(np.array(finger_angles(plan.open_width)), 100.0)
            ph.wait(PRESHAPE_SECONDS)
        for q in plan.descend[1:]:
            ph.move(q, plan.step_seconds)
        self._ph = ph

    def collision(self) -> GraspVerdict | None:
        """The verdict if the descent touched anything but the target, else None."""
        return _verdict(self._ph, 0.0, 0.0) if self._ph.collisions else None

    def close_and_lift(self) -> GraspVerdict:
        """Run the close, the lift and the hold; the whole grasp's verdict."""
        ph, plan = self._ph, self._plan
        ph.set_fingers(np.array(finger_angles(plan.close_width)), plan.effort)
        ph.wait(CLOSE_SECONDS)
        z0, held = ph.object_pose()[2, 3], _in_hand(ph)
        slip = 0.0
        for q in [*plan.lift[1:], *[plan.lift[-1]] * round(HOLD_SECONDS / plan.step_seconds)]:
            ph.move(q, plan.step_seconds)
            slip = max(slip, float(np.linalg.norm(_in_hand(ph)[:3, 3] - held[:3, 3])))
        return _verdict(ph, float(ph.object_pose()[2, 3] - z0), slip)


def predict(scene: Scene, plan: GraspPlan) -> GraspVerdict:
    """Run ``plan`` in a physics copy of ``scene`` (the twin's, or a perturbed truth)."""
    return Prediction(scene, plan).close_and_lift()


def _verdict(ph: GraspPhysics, rise: float, slip: float) -> GraspVerdict:
    """What the physics saw: a collision, a drop, a slip or a hold."""
    touching = ph.finger_contacts()
    if ph.collisions:
        c = ph.collisions[0]
        outcome = GraspOutcome.collision
        reason = f"collision: {c.robot} touches {c.other} ({c.depth * 1000:.1f} mm deep)"
    elif touching < 2 or rise < MIN_RISE:
        outcome = GraspOutcome.dropped
        reason = f"dropped: the object rose {rise * 1000:.1f} mm (needs {MIN_RISE * 1000:.0f})"
    elif slip > MAX_SLIP:
        outcome = GraspOutcome.slipped
        reason = f"slipped {slip * 1000:.1f} mm in the hand (limit {MAX_SLIP * 1000:.0f})"
    else:
        outcome = GraspOutcome.held
        reason = f"held: rose {rise * 1000:.1f} mm with the hand, slipped {slip * 1000:.1f} mm"
    return GraspVerdict(
        outcome == GraspOutcome.held,
        outcome,
        reason,
        rise * 1000,
        slip * 1000,
        len(ph.collisions),
        ph.time,
    )
