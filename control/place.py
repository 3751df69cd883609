"""The place: carry what the hand holds to a table pose, set it down, open, lift clear.

The hand holds the scene's target where the pick left it: lifted LIFT straight up from its
scene pose, fixed in the hand as the grasp closed on it (:func:`held_in_hand`). A place pose
``x, y[, yaw]`` is where the object's centre goes on the table and where a box's longer side
points (a cylinder's cross). Before anything
moves, the pose is checked in the twin: the object's footprint on the table and PLACE_GAP
clear of every other object, the hand's pose above it reachable, a collision-free path there
with the object in the hand (the twin carries it, :class:`twin.world.World`'s ``held``), the
straight line down, the fingers opening and the hand lifting clear. The twin's physics then
lets go of the object there and lifts the hand (:func:`predict_release`): the object must stay
within PLACE_TOLERANCE of the pose, upright, and nothing else may be touched. Only then is
anything commanded. The hand opens PLACE_DROP above the table: a real object's bottom is
never set down harder than that.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import Future
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from drivers.base import Driver
from drivers.errors import DriverError, DriverLost
from drivers.hand import HAND_OPEN, finger_angles
from perception import Scene
from perception.charuco import pose_error
from perception.geometry import yaw_matrix, yaw_of, yaw_quaternion
from twin.errors import SceneRejected, TwinError, UnreachableError
from twin.grasp_physics import GraspPhysics
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS
from twin.world import World

from .approach import ApproachContact, ApproachError, ApproachTick, plan_approach, stream_approach
from .config import ServoConfig
from .grasp import LIFT, SIDE_CLEARANCE, SPEED, WAYPOINT_STEP, paced, straight_line, vertical_line
from .pick import _ArmFault, _follow, _hold_steps, at_width, check_arm, held_width
from .run_folder import PhaseRow

#: The held object's bottom above the table when the hand opens [m].
PLACE_DROP = 0.002
#: A placed object keeps this clear of every other object and inside the table's edge [m].
PLACE_GAP = 0.01
#: The level carry's waypoints: every 10 mm along the line, every 3 deg of the hand's turn.
CARRY_STEP, CARRY_TURN = 0.01, math.radians(3.0)
#: A placed object keeps this clear of the arm at goInitial [m]: the way home stays free, and
#: perception's self-filter (3 cm about the robot) would hide it from the next look.
HOME_GAP = 0.03
#: How long the fingers are given to open [s].
RELEASE_SECONDS = 0.6
#: The twin's physics must leave the released object this near its pose [mm, deg].
PLACE_TOLERANCE = (5.0, 3.0)
#: The held object's centre lies within this of the camera's axis when the hand holds it [m].
IN_HAND = 0.02


class PlaceError(TwinError):
    """A place pose refused before anything moved.

    Off the table, on another object, out of reach, or what the twin's physics sees go wrong.
    """


class PlaceStatus(StrEnum):
    """How a place ended."""

    placed = "placed"
    hand_empty = "hand-empty"
    place_blocked = "place-blocked"  # refused before any motion: nothing moved
    carry_stopped = "carry-stopped"  # the carry's QP found no step: the arm held
    contact = "contact"
    arm_fault = "arm-fault"
    driver_lost = "driver-lost"
    driver_error = "driver-error"


class PlaceResult(NamedTuple):
    """How a place ended, its steps, and the scene as the twin now believes it."""

    status: PlaceStatus
    reason: str
    phases: list[tuple[str, PhaseRow]]
    robot_seconds: float
    wall_seconds: float
    scene: Scene | None  # the target where it was put (placed), else None


class PlacePlan(NamedTuple):
    """Joint waypoints of a place and the fingers' release width."""

    path: list[np.ndarray]  # from the arm's pose to above the place [rad]
    down: list[np.ndarray]  # straight down until the object is PLACE_DROP above the table
    up: list[np.ndarray]  # straight up by LIFT, the fingers open
    release_width: float  # [m]
    scene: Scene  # the scene with the target standing at the place
    carrying: World  # the twin with the object in the hand
    standing: World  # the twin with the object standing at the place


def held_in_hand(
    scene: Scene, kin: ArmKinematics, q: np.ndarray, lifted: float = LIFT
) -> np.ndarray:
    """The target's 4x4 pose in the wrist camera's frame, lifted ``lifted`` from its scene pose.

    Raises:
        PlaceError: the hand at ``q`` is not over the target (this scene's target is not
            what the hand holds).
    """
    target = scene.target
    pose = np.eye(4)
    pose[:3, :3] = yaw_matrix(yaw_of(target.quaternion))
    pose[:3, 3] = np.add(target.position, (0.0, 0.0, lifted))
    camera = kin.pose(q)
    off = float(np.linalg.norm(pose[:2, 3] - camera[:2, 3]))
    if off > IN_HAND:
        raise PlaceError(
            f"the hand is {off * 1000:.0f} mm beside the scene's target ({target.id}); it holds "
            "the target of the scene it picked: pass that scene"
        )
    return np.linalg.inv(camera) @ pose


def placed_scene(scene: Scene, x: float, y: float, yaw: float) -> Scene:
    """The scene with its target standing at ``x, y`` turned ``yaw`` [rad].

    Raises:
        PlaceError: the footprint leaves the table (PLACE_GAP inside its edge), comes within
            PLACE_GAP of another object, or HOME_GAP of the arm at goInitial; the message
            names the pose and what is in the way.
    """
    t, table = scene.target, scene.table
    where = f"place {x:.3f},{y:.3f},{math.degrees(yaw):.0f}"
    moved = t.model_copy(
        update={
            "position": (x, y, table.height + t.extents[2] / 2),
            "quaternion": tuple(yaw_quaternion(yaw)),
        }
    )
    ex, ey = t.extents[:2]
    corners = (
        [(sx * ex / 2, sy * ey / 2) for sx in (-1, 1) for sy in (-1, 1)]
        if t.kind == "box"
        else [(ex / 2 * math.cos(a), ex / 2 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 16)]
    )
    R, Rt = yaw_matrix(yaw)[:2, :2], yaw_matrix(table.yaw)[:2, :2]
    half = np.asarray(table.size) / 2 - PLACE_GAP
    for c in corners:
        u, v = (np.array((x, y)) + R @ c - table.center) @ Rt
        if abs(u) > half[0] or abs(v) > half[1]:
            raise PlaceError(
                f"{where}: the {t.id} would stand off the table (its footprint comes within "
                f"{PLACE_GAP * 1000:.0f} mm of the edge; table centre {list(table.center)}, size "
                f"{list(table.size)})"
            )
    objects = [moved if o.id == t.id else o for o in scene.objects]
    out = scene.model_copy(update={"objects": objects})
    try:
        world = World(out)
    except SceneRejected as err:
        raise PlaceError(f"{where}: the {t.id} would stand inside another object: {err}") from None
    with world.padded(HOME_GAP):  # the twin is at goInitial
        hit = [c for c in world.robot_contacts() if c[1] == t.id]
    if hit:
        raise PlaceError(
            f"{where}: the {t.id} would stand within {HOME_GAP * 1000:.0f} mm of the arm at "
            f"goInitial ({hit[0][0]}): in its way home, and hidden from the camera with it"
        )
    for oid, gap in world.gaps(t.id).items():
        if gap < PLACE_GAP:
            raise PlaceError(
                f"{where}: the {t.id} would stand {max(gap, 0.0) * 1000:.1f} mm from {oid} "
                f"(needs {PLACE_GAP * 1000:.0f} mm)"
            )
    return out


def _yaws(scene: Scene, yaw: float | None) -> list[float]:
    """The object's yaws that put it as asked, the least turn of the hand first.

    ``yaw`` is where a box's longer side points (perception's size axes are its own
    choice; the longer side is the box's), a cylinder's cross. A box looks the same turned
    half a turn, a cylinder's cross a quarter; with no yaw the object keeps the one it has.
    """
    t = scene.target
    now = yaw_of(t.quaternion)
    longer = math.pi / 2 if t.kind == "box" and t.extents[0] < t.extents[1] else 0.0
    base = now if yaw is None else yaw - longer
    step = math.pi if t.kind == "box" else math.pi / 2
    options = [base + k * step for k in range(round(2 * math.pi / step))]
    return sorted(options, key=lambda a: abs(math.remainder(a - now, 2 * math.pi)))


def plan_place(
    scene: Scene,
    kin: ArmKinematics,
    q: np.ndarray,
    held: np.ndarray,
    x: float,
    y: float,
    yaw: float | None,
) -> PlacePlan:
    """The place of the held object at ``x, y[, yaw]`` from the arm at ``q``, in the twin.

    Args:
        scene: the scene the pick was made in (its target is what the hand holds).
        kin: the camera's kinematics.
        q: the arm's joints where the place starts [rad].
        held: the target's pose in the camera's frame (:func:`held_in_hand`).
        x: where the object's centre goes [m].
        y: where the object's centre goes [m].
        yaw: where a box's longer side points [rad]; None keeps the yaw it has.

    Raises:
        PlaceError: the pose is refused; the message says why at each yaw tried.
    """
    failures = []
    for a in _yaws(scene, yaw):
        into = placed_scene(scene, x, y, a)
        try:
            plan = _plan_at(into, kin, q, held)
        except (UnreachableError, ApproachError, PlaceError) as err:
            failures.append(f"at yaw {math.degrees(a):.0f} deg: {err}")
            continue
        if why := predict_release(plan):
            failures.append(f"at yaw {math.degrees(a):.0f} deg: {why}")
            continue
        return plan
    raise PlaceError(f"place {x:.3f},{y:.3f}: " + "; ".join(failures))


def plan_first(
    scene: Scene,
    kin: ArmKinematics,
    q: np.ndarray,
    held: np.ndarray,
    poses: list[tuple[float, float, float | None]],
) -> PlacePlan:
    """The place at the first of ``poses`` (x, y [m], yaw [rad] or None) the twin accepts.

    Raises:
        PlaceError: none is accepted; the message says why for each.
    """
    failures = []
    for x, y, yaw in poses:
        try:
            return plan_place(scene, kin, q, held, x, y, yaw)
        except PlaceError as err:
            failures.append(str(err))
    raise PlaceError("; ".join(failures))


def _plan_at(scene: Scene, kin: ArmKinematics, q: np.ndarray, held: np.ndarray) -> PlacePlan:
    """The place into ``scene`` (its target standing where it goes)."""
    t = scene.target
    carrying = World(scene.model_copy(), held=held)
    carrying.set_fingers(np.array(finger_angles(min(t.extents[:2]))))
    standing = World(scene)
    pose = np.eye(4)
    pose[:3, :3] = yaw_matrix(yaw_of(t.quaternion))
    pose[:3, 3] = np.add(t.position, (0.0, 0.0, PLACE_DROP))
    release = pose @ np.linalg.inv(held)
    above = release.copy()
    above[2, 3] += LIFT

    def free(world: World, what: str) -> Callable[[np.ndarray], None]:
        def check(q_k: np.ndarray) -> None:
            world.set_arm(q_k)
            if hit := world.robot_contacts():
                robot, other, d = hit[0]
                raise PlaceError(f"{what}: {robot} touches {other} ({d * 1000:.1f} mm deep)")

        return check

    def clear(q_k: np.ndarray) -> bool:
        try:
            free(carrying, "above the place")(q_k)
            return True
        except PlaceError:
            return False

    try:
        path = level_path(kin, q, above, free(carrying, "the level carry"))
        q_above = path[-1]
    except (UnreachableError, PlaceError):
        q_above = solve_ik(kin, above, seeds=[q], accept=clear).q
        path = plan_approach(carrying, kin, q, q_above, to="the pose above the place")
    down = vertical_line(kin, q_above, -LIFT, free(carrying, "the way down"))
    across = min(t.extents[:2])
    failures = []
    for width in sorted({HAND_OPEN, min(HAND_OPEN, across + 2 * SIDE_CLEARANCE)}, reverse=True):
        standing.set_fingers(np.array(finger_angles(width)))
        try:
            free(standing, f"the fingers opened to {width * 1000:.0f} mm")(down[-1])
            up = vertical_line(kin, down[-1], LIFT, free(standing, "the lift clear"))
        except PlaceError as err:
            failures.append(str(err))
            continue
        return PlacePlan(path, down, up, width, scene, carrying, standing)
    raise PlaceError("; ".join(failures))


def level_path(
    kin: ArmKinematics, q: np.ndarray, goal: np.ndarray, check: Callable[[np.ndarray], None]
) -> list[np.ndarray]:
    """Joint waypoints carrying the hand in a straight line to ``goal``, looking down all the way.

    A joint-space line tilts the hand on the way, and what it carries with it (a cup spills, a
    box swings about the pinch, held there by torsional friction alone). Here the camera moves
    along the line with its yaw turning evenly, every CARRY_STEP (or CARRY_TURN) an IK
    solution from the last; ``check`` raises where a waypoint is not safe.

    Raises:
        UnreachableError: a waypoint is out of reach.
    """
    start = kin.pose(q)
    yaw0 = math.atan2(start[1, 0], start[0, 0])
    turn = math.remainder(math.atan2(goal[1, 0], goal[0, 0]) - yaw0, 2 * math.pi)
    distance = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
    n = max(1, math.ceil(max(distance / CARRY_STEP, abs(turn) / CARRY_TURN)))
    return straight_line(kin, q, goal, n, check, random_restarts=0)


def predict_release(plan: PlacePlan) -> str | None:
    """Let go of the object in the twin's physics and lift clear; what went wrong, or None."""
    t = plan.scene.target
    ph = GraspPhysics(plan.scene, plan.down[-1], np.array(finger_angles(min(t.extents[:2]))))
    start = ph.object_pose()
    ph.set_fingers(np.array(finger_angles(plan.release_width)), 100.0)
    ph.wait(RELEASE_SECONDS)
    for q in plan.up[1:]:
        ph.move(q, WAYPOINT_STEP / SPEED)
    ph.wait(0.3)
    if ph.collisions:
        c = ph.collisions[0]
        return f"the release touches: {c.robot} on {c.other} ({c.depth * 1000:.1f} mm deep)"
    moved, turned = pose_error(start, ph.object_pose())
    mm, deg = PLACE_TOLERANCE
    if moved > mm or turned > deg:
        return (
            f"the object moves {moved:.1f} mm / {turned:.1f} deg once let go "
            f"(tolerance {mm:.0f} mm / {deg:.0f} deg): it would not stand there"
        )
    return None


def run_place(
    world: World,
    kin: ArmKinematics,
    driver: Driver,
    config: ServoConfig,
    x: float,
    y: float,
    yaw: float | None = None,
    held: np.ndarray | None = None,
    planned: Future[PlacePlan] | None = None,
    say: Callable[[str], None] = lambda _: None,
) -> PlaceResult:
    """Put what the hand holds (``world``'s target) down at ``x, y[, yaw]``, open, lift clear.

    Args:
        world: the twin of the scene the target was picked from.
        kin: the camera's kinematics.
        driver: a connected driver, its hand holding the target.
        config: the servo's configuration (its period paces every phase).
        x: where the object's centre goes [m].
        y: where the object's centre goes [m].
        yaw: where a box's longer side points [rad]; None keeps the yaw it has.
        held: the target's pose in the camera's frame; None: where the pick's lift left it.
        planned: :func:`plan_place` already under way (started while the pick's lift and
            hold ran, from where they leave the arm), else it is planned here.
        say: receives one line per phase.

    The fingers must hold something: resting between their stops (a mock's hand, which feels
    nothing, is taken at its word).
    """
    period, phases, started = config.period, [], time.monotonic()

    def ended(status: PlaceStatus, reason: str, scene: Scene | None = None) -> PlaceResult:
        return PlaceResult(
            status, reason, phases, len(phases) * period, time.monotonic() - started, scene
        )

    def stream(name: str, targets: list[np.ndarray], twin: World, hand_mm: float) -> None:
        max_step = kin.velocity * config.velocity_scale * period
        for k, target in enumerate(paced(driver.read_state(), targets, max_step)):
            q = driver.read_state()
            _follow(twin, driver, q)
            if hit := twin.robot_contacts():
                robot, other, d = hit[0]
                raise _Contact(f"{name}: {robot} touches {other} ({d * 1000:.1f} mm deep)")
            sent = driver.send_command(ARM_JOINTS, target, period)
            phases.append((name, PhaseRow(k, tuple(q), sent.position, sent.sequence, hand_mm)))
            driver.advance(period)
        rows = [row for n, row in phases if n == name]
        check_arm(driver, name, (np.asarray(rows[-1].q), np.asarray(rows[-1].command)), faults)

    try:
        q = driver.read_state()
        width = held_width(driver)
        if width is None and driver.kind != "mock":
            return ended(
                PlaceStatus.hand_empty,
                "the fingers rest at a stop: the hand holds nothing to place",
            )
        faults = driver.command_faults()
        try:
            with driver.keep_alive(period):
                held = held_in_hand(world.scene, kin, q) if held is None else held
                if planned is not None:
                    plan = planned.result()
                else:
                    plan = plan_place(world.scene, kin, q, held, x, y, yaw)
        except PlaceError as err:
            return ended(PlaceStatus.place_blocked, str(err))
        carrying, standing = plan.carrying, plan.standing
        _follow(carrying, driver, q)
        held_mm = (width or 0.0) * 1000
        say(f"twin: the place at {x:.3f}, {y:.3f} is clear, reachable and stable")

        def carried(t: ApproachTick) -> None:
            phases.append(("carry", PhaseRow(len(phases), t.q, t.command, t.sequence, held_mm)))

        try:
            stream_approach(driver, carrying, kin, plan.path, config, on_step=carried)
        except ApproachContact as err:
            return ended(PlaceStatus.contact, str(err))
        except ApproachError as err:
            driver.hold()
            return ended(PlaceStatus.carry_stopped, str(err))
        say(f"carry: {len(plan.path) - 1} segment(s) to above the place")
        stream("set down", plan.down[1:], carrying, held_mm)
        say(f"set down: {LIFT * 1000:.0f} mm")
        driver.send_hand(plan.release_width, 100.0)
        steps = _hold_steps(RELEASE_SECONDS, period)
        stream("release", [plan.down[-1]] * steps, carrying, plan.release_width * 1000)
        if driver.read_hand() is not None and not at_width(driver, plan.release_width):
            raise _ArmFault("release: the fingers did not open")
        _follow(standing, driver, driver.read_state())
        stream("lift clear", plan.up[1:], standing, plan.release_width * 1000)
        say(f"release and lift clear: {LIFT * 1000:.0f} mm")
        if plan.release_width < HAND_OPEN:  # an empty hand rests at its open stop
            driver.send_hand(HAND_OPEN, 100.0)
            stream("open", [plan.up[-1]] * steps, standing, HAND_OPEN * 1000)
    except _Contact as err:
        return ended(PlaceStatus.contact, str(err))
    except _ArmFault as err:
        return ended(PlaceStatus.arm_fault, str(err))
    except DriverLost as err:
        return ended(PlaceStatus.driver_lost, str(err))
    except DriverError as err:
        return ended(PlaceStatus.driver_error, str(err))
    t = plan.scene.target
    return ended(
        PlaceStatus.placed,
        f"{t.id} set down at {t.position[0]:.3f}, {t.position[1]:.3f}, "
        f"{math.degrees(yaw_of(t.quaternion)):.0f} deg",
        plan.scene,
    )


class _Contact(Exception):
    """The twin sees the arm (or what it holds) touching something."""
