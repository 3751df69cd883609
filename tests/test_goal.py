"""The pre-grasp goal against its definition: 80 mm above the target, looking down, across it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from perception import scene_from_dict
from twin.errors import UnreachableError
from twin.examples import EXAMPLE_SCENE
from twin.goal import GOAL_STANDOFF, goal_pose, grasp_yaw, look_down_pose, target_reference
from twin.kinematics import ArmKinematics
from twin.world import World

BASE = json.loads(EXAMPLE_SCENE.read_text())


def _scene(size=(0.05, 0.1, 0.04), yaw=0.26, position=(0.33, 0.18), kind="box"):
    d = json.loads(json.dumps(BASE))
    t = d["objects"][0]
    t.pop("size", None)
    t["kind"] = kind
    if kind == "box":
        t["size"] = list(size)
    else:
        t["radius"], t["height"] = size[0] / 2, size[2]
    t["position"] = [*position, d["table"]["height"] + size[2] / 2]
    t["quaternion"] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    return scene_from_dict(d)


def _angle(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))


def test_look_down_pose_is_a_rotation_about_z_at_the_position() -> None:
    """Camera z is world z (it looks along -z, down); its x axis lies at ``yaw`` from world x."""
    T = look_down_pose(np.array([0.3, -0.1, 0.2]), 0.7)
    np.testing.assert_allclose(T[:3, 2], (0, 0, 1), atol=1e-12)
    np.testing.assert_allclose(T[:3, 0], (math.cos(0.7), math.sin(0.7), 0), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], (0.3, -0.1, 0.2))
    np.testing.assert_allclose(T[3], (0, 0, 0, 1))
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("size", "yaw", "current", "expected"),
    [
        ((0.05, 0.1, 0.04), 0.3, 0.2, 0.3),  # x is the short side: close along the box's x
        ((0.05, 0.1, 0.04), 0.3, 0.3 + 3.0, 0.3 + math.pi),  # of the two, the one nearer
        ((0.1, 0.05, 0.04), 0.3, 0.3 + 1.5, 0.3 + math.pi / 2),  # y is the short side
        ((0.1, 0.05, 0.04), 0.3, 0.3 - 1.6, 0.3 - math.pi / 2),
        ((0.05, 0.1, 0.04), 3.0, -3.0, 3.0),  # nearer across the ±pi seam
    ],
)
def test_the_fingers_close_across_the_short_side_nearest_the_current_yaw(
    size, yaw, current, expected
) -> None:
    """Of the two yaws across the short side the one the wrist reaches by turning least."""
    target = _scene(size, yaw).target
    got = grasp_yaw(target, current)
    assert _angle(got, expected) < 1e-9
    assert _angle(got, current) <= math.pi / 2 + 1e-9


def test_a_cylinder_keeps_the_current_yaw() -> None:
    """Any closing direction fits a cylinder: the wrist does not turn."""
    assert grasp_yaw(_scene(kind="cylinder").target, 1.234) == 1.234


def test_the_reference_is_the_top_face_centre() -> None:
    """The point eq. (8) keeps in view: the target's centre raised by half its height."""
    world = World(_scene((0.05, 0.1, 0.04)))
    top = world.scene.target.position[2] + 0.02
    np.testing.assert_allclose(target_reference(world), (0.33, 0.18, top), atol=1e-12)


@pytest.mark.parametrize("target_yaw", [0.26, -0.17])
def test_the_goal_puts_the_camera_80mm_above_the_target_looking_down(
    arm_kinematics, target_yaw
) -> None:
    """MuJoCo's camera at the goal's joints: 80 mm above the centre, down, across the short side.

    The joints are the IK's (Pinocchio); the pose is MuJoCo's forward kinematics of them, within
    the joint limits and touching nothing. The camera's yaw at home is about -90 deg: at a target
    yaw of -10 deg the nearer of the two closing yaws is the target's own, not its half-turn, so
    a wrong reading of the current yaw picks the other one.
    """
    scene = _scene((0.05, 0.1, 0.04), target_yaw)
    world = World(scene)
    home, before = world.arm_q.copy(), world.camera_pose()
    goal = goal_pose(world, arm_kinematics)
    np.testing.assert_array_equal(world.arm_q, home)  # the search leaves the twin's arm as it was
    world.set_arm(goal.q)
    cam = world.camera_pose()
    t = scene.target
    np.testing.assert_allclose(cam[:3, 3], np.add(t.position, (0, 0, GOAL_STANDOFF)), atol=1e-4)
    assert np.degrees(math.acos(min(1.0, cam[2, 2]))) < 0.05  # looking straight down
    yaw = math.atan2(cam[1, 0], cam[0, 0])
    assert abs(math.remainder(yaw - target_yaw, math.pi)) < 1e-3  # across the 50 mm side
    # of the two such yaws, the one the wrist reaches from its yaw at home by turning least
    assert _angle(yaw, math.atan2(before[1, 0], before[0, 0])) <= math.pi / 2
    assert np.all(goal.q >= arm_kinematics.lower) and np.all(goal.q <= arm_kinematics.upper)
    assert world.robot_contacts() == []
    np.testing.assert_allclose(goal.camera_pose[:3, 3], cam[:3, 3], atol=1e-4)


def test_an_unreachable_goal_is_named() -> None:
    """A goal beyond the arm's reach: the error names the object, its id and its position."""
    world = World(_scene(position=(0.33, 0.18)))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    with pytest.raises(
        UnreachableError, match=r"objects\[0\] \(target\) at position \[0\.33.*900 mm"
    ):
        goal_pose(world, kin, standoff=0.9)


def test_a_goal_whose_every_solution_touches_a_neighbour_is_unreachable(arm_kinematics) -> None:
    """A 200 mm post 42 mm beside the target along the closing direction, inside the open hand.

    The pre-grasp pose is reachable (the IK converges) but MuJoCo finds the hand on the post, so
    the goal is refused rather than handed to the servo as a pose it would crash at.
    """
    d = json.loads(json.dumps(BASE))
    target, post = d["objects"]
    yaw = 0.26
    target["quaternion"] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    x, y = target["position"][:2]
    post["position"] = [x + 0.042 * math.cos(yaw), y + 0.042 * math.sin(yaw), -0.12 + 0.1]
    post["radius"], post["height"] = 0.012, 0.2
    world = World(scene_from_dict(d))
    with pytest.raises(UnreachableError, match=r"rejected \(collision\)"):
        goal_pose(world, arm_kinematics)
    # the truth the refusal rests on: at the pose the IK reaches, the hand is on the post
    free = goal_pose(World(scene_from_dict({**d, "objects": [target]})), arm_kinematics)
    world.set_arm(free.q)
    touched = {other for _, other, _ in world.robot_contacts()}
    assert any(name.startswith("obstacle_0") for name in touched), touched


def test_a_cylinder_whose_open_hand_would_hang_on_a_neighbour_is_approached_turned(
    arm_kinematics,
) -> None:
    """A post beside a can where the open hand hangs at the home yaw: the goal turns about it.

    A 70 mm post 42 mm from the can's centre along the camera's x axis at home: there the
    open hand touches it, so the goal turns (45 deg or more) and touches nothing, still 80 mm
    above the can's centre, looking down (MuJoCo's camera at the IK's joints).
    """
    d = json.loads(json.dumps(BASE))
    target, post = d["objects"]
    target.pop("size", None)
    target.update(kind="cylinder", radius=0.02, height=0.04, quaternion=[1.0, 0.0, 0.0, 0.0])
    target["position"][2] = -0.12 + 0.02
    world = World(scene_from_dict({**d, "objects": [target]}))
    home = world.camera_pose()
    home_yaw = math.atan2(home[1, 0], home[0, 0])
    x, y = target["position"][:2]
    post["position"] = [x + 0.042 * math.cos(home_yaw), y + 0.042 * math.sin(home_yaw), -0.085]
    post["radius"], post["height"] = 0.012, 0.07
    blocked = World(scene_from_dict(d))
    straight = goal_pose(world, arm_kinematics)  # without the post: the home yaw itself
    blocked.set_arm(straight.q)
    assert any(n.startswith("obstacle_0") for _, n, _ in blocked.robot_contacts())
    blocked.set_arm(world.arm_q)
    goal = goal_pose(blocked, arm_kinematics)
    blocked.set_arm(goal.q)
    cam = blocked.camera_pose()
    assert blocked.robot_contacts() == []
    assert _angle(math.atan2(cam[1, 0], cam[0, 0]), home_yaw) >= math.radians(44)
    np.testing.assert_allclose(
        cam[:3, 3], np.add(target["position"], (0, 0, GOAL_STANDOFF)), atol=1e-4
    )
    assert np.degrees(math.acos(min(1.0, cam[2, 2]))) < 0.05
