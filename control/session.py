"""Servo sessions: a start pose drawn from Range 1, the loop run against the mock arm."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.base import Driver
from drivers.mock import MockDriver
from twin.camera import project
from twin.errors import UnreachableError
from twin.goal import Goal, goal_pose, raised, target_reference
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.ranges import RANGE_1, sample_pose
from twin.telemetry import NullTelemetry
from twin.world import World

from .config import ServoConfig
from .policies import OraclePolicy
from .policies.base import Policy
from .servo import ServoLoop, ServoResult


def random_start(
    world: World,
    kin: ArmKinematics,
    goal: np.ndarray,
    rng: np.random.Generator | None,
    loop: ServoLoop,
    tries: int = 50,
) -> np.ndarray:
    """Joint angles of a Range 1 pose that is reachable, collision-free and sees the target.

    Args:
        world: the twin (its arm is left where it was).
        kin: the camera's kinematics.
        goal: 4x4 goal camera pose.
        rng: draws the pose; None takes the centre of Range 1 (150 mm above the target,
            looking down with the goal's yaw): the default start of the embedded mock.
        loop: supplies the camera and the field-of-view box.
        tries: draws before giving up.

    Raises:
        UnreachableError: no such pose in ``tries`` draws.
    """
    ref = target_reference(world)
    box = loop.fov.box
    home = world.arm_q

    def usable(q: np.ndarray) -> bool:
        world.set_arm(q)
        u, v, z = project(ref, world.camera_pose(), loop.camera.intrinsics)[0]
        ok = not world.robot_contacts() and z > 0 and box.lower[0] <= u <= box.upper[0]
        ok = ok and box.lower[1] <= v <= box.upper[1]
        world.set_arm(home)
        return bool(ok)

    # Range 1 lies around the goal: over a tall target it rises with it.
    target = np.asarray(world.scene.target.position) + (0.0, 0.0, raised(world.scene.target))
    for _ in range(tries if rng is not None else 1):
        if rng is None:
            pose = goal.copy()
            pose[:3, 3] = target + (0.0, 0.0, RANGE_1.height)
        else:
            pose = sample_pose(rng, RANGE_1, target, goal[:3, :3])
        try:
            return solve_ik(kin, pose, seeds=[home], accept=usable, random_restarts=8, rng=rng).q
        except UnreachableError:
            continue
    raise UnreachableError(
        f"no usable Range 1 start in {tries} draws" if rng else "the centre of Range 1 is unusable"
    )


def goal_from(world: World, kin: ArmKinematics, q: np.ndarray, goal: Goal) -> Goal:
    """The goal as seen from joint angles ``q`` (the start of a run).

    Any closing direction fits a cylinder, and its red cross looks the same every 90°, so no
    image can say which yaw to turn to: a cylinder's goal keeps the hand's yaw at the start.
    A box's goal (the nearer of its two grasp yaws) is ``goal`` itself.
    """
    if world.scene.target.kind != "cylinder":
        return goal
    home = world.arm_q
    world.set_arm(q)
    try:
        return goal_pose(world, kin)
    finally:
        world.set_arm(home)


def match_robot(world: World, driver: Driver) -> ArmKinematics:
    """Set the twin's robot to the real one's other joints; the arm's kinematics from there.

    A robot whose chest is turned or whose right arm is raised is modelled as it stands: the
    goal, the collision checks and the Jacobians all see it.

    Raises:
        twin.errors.JointStateError: the driver reports an unknown joint or one off its limits.
    """
    world.set_joint_state(driver.read_body())
    return ArmKinematics(locked=world.data.qpos.copy())


def servo_from(
    world: World,
    kin: ArmKinematics,
    make_policy: Callable[[np.ndarray], Policy],
    config: ServoConfig,
    q: np.ndarray,
    telemetry: NullTelemetry | None = None,
) -> ServoLoop:
    """The servo loop for a run that starts at joint angles ``q`` (the goal as seen from there).

    Raises:
        twin.errors.TwinError: no goal.
    """
    goal = goal_from(world, kin, q, goal_pose(world, kin))
    return _loop(world, kin, make_policy, config, goal, telemetry)


def _loop(
    world: World,
    kin: ArmKinematics,
    make_policy: Callable[[np.ndarray], Policy],
    config: ServoConfig,
    goal: Goal,
    telemetry: NullTelemetry | None,
) -> ServoLoop:
    return ServoLoop(
        world, kin, make_policy(goal.camera_pose), goal.q, goal.camera_pose, config, telemetry
    )


def outside_range_1(world: World, kin: ArmKinematics, q: np.ndarray, goal: np.ndarray) -> str:
    """Why the camera at ``q`` is outside Range 1 around the target and ``goal`` (4x4), or "".

    The networks were trained on starts inside it (±100 mm around 150 mm above the target,
    ±5° tilt, ±30° yaw from the goal's).
    """
    pose = kin.pose(q)
    offset = pose[:3, 3] - np.asarray(world.scene.target.position)
    offset[2] -= RANGE_1.height + raised(world.scene.target)
    away = float(np.linalg.norm(np.maximum(np.abs(offset) - RANGE_1.xyz, 0.0)))
    rpy = np.degrees(Rotation.from_matrix(pose[:3, :3] @ goal[:3, :3].T).as_euler("xyz"))
    over = np.abs(rpy) - RANGE_1.rpy_deg
    why = [f"{away * 1000:.0f} mm away"] if away > 0 else []
    names = ("roll", "pitch", "yaw")
    why += [f"{n} {a:+.0f} deg" for n, a, o in zip(names, rpy, over, strict=True) if o > 0]
    return ", ".join(why)


def prepare_session(
    world: World,
    kin: ArmKinematics,
    make_policy: Callable[[np.ndarray], Policy],
    config: ServoConfig,
    rng: np.random.Generator | None,
    telemetry: NullTelemetry | None = None,
) -> tuple[np.ndarray, ServoLoop]:
    """A Range 1 start (``rng`` None: its centre) and the loop that servos from it.

    The loop is built for the goal seen from the start (:func:`goal_from`); the caller closes it.

    Raises:
        twin.errors.TwinError: no goal or no usable start.
    """
    goal = goal_pose(world, kin)
    loop = _loop(world, kin, make_policy, config, goal, telemetry)
    try:
        q0 = random_start(world, kin, goal.camera_pose, rng, loop)
        if (start_goal := goal_from(world, kin, q0, goal)) is not goal:  # a cylinder
            loop.close()
            loop = _loop(world, kin, make_policy, config, start_goal, telemetry)
    except BaseException:
        loop.close()
        raise
    return q0, loop


def oracle_session(world: World, config: ServoConfig, seed: int) -> ServoResult:
    """One session of the oracle policy from a random Range 1 start (the mock arm in process)."""
    kin = ArmKinematics(locked=world.data.qpos.copy())
    rng = np.random.default_rng(seed)
    q0, loop = prepare_session(world, kin, OraclePolicy, config, rng)
    try:
        with MockDriver(q0) as driver:
            return loop.run(driver)
    finally:
        loop.close()
