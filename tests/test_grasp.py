"""Grasp physics: close at the goal, lift 50 mm and hold, in the twin's physics copy."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from control.grasp import (
    CLOSE_SECONDS,
    HOLD_SECONDS,
    PRESHAPE_SECONDS,
    GraspError,
    GraspOutcome,
    plan_grasp,
    predict,
)
from drivers.hand import HAND_OPEN, finger_angles
from perception import Scene, scene_from_dict
from twin.examples import TARGET_ONLY_SCENE
from twin.goal import goal_pose
from twin.grasp_physics import FINGER_GEOMS, GraspPhysics
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.world import World

BASE = json.loads(TARGET_ONLY_SCENE.read_text())


def target_scene(kind: str, short: float, long_: float, height: float, yaw: float = 0.3) -> Scene:
    """The target-only fixture with a target of the paper's §6.2 sizes [m]."""
    d = json.loads(json.dumps(BASE))
    t = d["objects"][0]
    for k in ("size", "radius", "height"):
        t.pop(k, None)
    t["kind"] = kind
    if kind == "box":
        t["size"] = [short, long_, height]
    else:
        t["radius"], t["height"] = short / 2, height
    t["position"][2] = d["table"]["height"] + height / 2
    t["quaternion"] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
    return scene_from_dict(d)


def at_goal(scene: Scene, offset: float = 0.0):
    """World, kinematics and the joint angles of the goal shifted ``offset`` across the fingers."""
    world = World(scene)
    kin = ArmKinematics(locked=world.data.qpos.copy())
    goal = goal_pose(world, kin)
    pose = goal.camera_pose.copy()
    pose[:3, 3] += offset * pose[:3, 0]  # the camera's x axis is the fingers' closing direction
    return world, kin, solve_ik(kin, pose, seeds=[goal.q]).q


def _timeline(plan) -> float:
    """Seconds of physics from the start of the descent to the end of the hold.

    A waypoint period each way down and up, the close, and the hold in whole periods
    (1 s is 12.5 periods of 80 ms: 12).
    """
    step = plan.step_seconds
    moves = (len(plan.descend) - 1 + len(plan.lift) - 1) * step
    return moves + CLOSE_SECONDS + round(HOLD_SECONDS / step) * step


@pytest.mark.parametrize(
    "shape",
    [
        ("box", 0.03, 0.04, 0.02),
        ("box", 0.06, 0.15, 0.06),
        ("cylinder", 0.03, 0.0, 0.02),
        ("cylinder", 0.06, 0.0, 0.06),
    ],
)
def test_closing_at_the_goal_lifts_and_holds(shape) -> None:
    """The smallest and largest box and cylinder rise >= 45 mm with the hand, slip < 5 mm."""
    scene = target_scene(*shape)
    world, kin, q = at_goal(scene)
    plan = plan_grasp(world, kin, q)
    assert plan.depth > 0.02  # the pre-grasp pose alone leaves the pads above the target
    v = predict(scene, plan)
    assert v.grasped and v.outcome == GraspOutcome.held, v.reason
    assert v.rise_mm == pytest.approx(50, abs=1.5)  # with the hand, all the 50 mm of the lift
    assert v.slip_mm < 5 and v.collisions == 0
    assert f"rose {v.rise_mm:.1f} mm with the hand, slipped {v.slip_mm:.1f} mm" in v.reason
    # the physics ran the plan's own timeline: down, close, up, hold (no preshape: fully open)
    assert v.sim_seconds == pytest.approx(_timeline(plan), abs=0.01)


@pytest.mark.parametrize("kind", ["box", "cylinder"])
def test_closing_15mm_off_centre_still_holds(kind) -> None:
    """One finger meets the object first and pushes it to the other: the pinch still holds."""
    scene = target_scene(kind, 0.045, 0.1, 0.04)
    world, kin, q = at_goal(scene, offset=0.015)
    v = predict(scene, plan_grasp(world, kin, q))
    assert v.grasped, v.reason
    assert v.rise_mm >= 45 and v.slip_mm < 5


def test_a_weak_close_is_reported_as_a_drop() -> None:
    """The same grasp at 2 % effort does not hold (the positive control of the verdict)."""
    scene = target_scene("cylinder", 0.06, 0.0, 0.06)
    world, kin, q = at_goal(scene)
    v = predict(scene, plan_grasp(world, kin, q, effort=2.0))
    assert not v.grasped
    assert v.rise_mm < 45 or v.slip_mm > 5
    # the outcome the pick decides by follows from the numbers, not from the reason's words
    assert v.outcome == (GraspOutcome.dropped if v.rise_mm < 45 else GraspOutcome.slipped)
    assert f"the object rose {v.rise_mm:.1f} mm (needs 45)" in v.reason


def test_an_object_sliding_down_the_pads_is_a_slip(monkeypatch) -> None:
    """Lifted 80 mm at 25 % effort, the box slides down the pads and still rises over 45 mm.

    It rose enough, but it moved in the hand: the verdict is "slipped", not "held". The slide
    is the physics' own, measured as the box's pose in the hand's frame.
    """
    import control.grasp

    monkeypatch.setattr(control.grasp, "LIFT", 0.08)
    scene = target_scene("box", 0.04, 0.15, 0.06)
    world, kin, q = at_goal(scene)
    v = predict(scene, plan_grasp(world, kin, q, effort=25.0))
    assert v.rise_mm >= 45 and 5 < v.slip_mm < 80 - 45, v
    assert v.outcome == GraspOutcome.slipped and not v.grasped
    assert f"slipped {v.slip_mm:.1f} mm in the hand (limit 5)" in v.reason


def _move_with_a_forward_pass_per_step(ph: GraspPhysics, q_to: np.ndarray, seconds: float):
    """The reference for :meth:`GraspPhysics.move`: each step pinned, then a forward pass."""
    q_from, steps = ph.arm_q, round(seconds / ph.model.opt.timestep)
    arm = np.searchsorted(ph._fixed_qpos, ph._arm_qpos)
    for k in range(1, steps + 1):
        ph._pose[arm] = q_from + (q_to - q_from) * k / steps
        ph.data.qvel[ph._fixed_dof] = 0.0
        ph.data.qvel[ph._arm_dof] = (q_to - q_from) / seconds
        mujoco.mj_step(ph.model, ph.data)
        ph.data.qpos[ph._fixed_qpos] = ph._pose
        mujoco.mj_forward(ph.model, ph.data)
        ph._record_collisions()


def test_a_hand_driven_through_the_target_collides_as_checked_at_every_step() -> None:
    """Contacts, object and arm as with a forward pass after every physics step.

    80 mm straight down from the pre-grasp pose in 1 s, then held 0.1 s: the palm and the
    fingers hit the target and the table.
    """
    scene = target_scene("box", 0.045, 0.1, 0.04)
    world, kin, q = at_goal(scene)
    pose = kin.pose(q)
    pose[2, 3] -= 0.08
    low = solve_ik(kin, pose, seeds=[q]).q
    fingers = np.array(finger_angles(HAND_OPEN))
    ph, reference = GraspPhysics(scene, q, fingers), GraspPhysics(scene, q, fingers)
    for q_to, seconds in ((low, 1.0), (low, 0.1)):
        ph.move(q_to, seconds)
        _move_with_a_forward_pass_per_step(reference, q_to, seconds)
        assert ph.collisions == reference.collisions
        np.testing.assert_array_equal(ph.object_pose(), reference.object_pose())
        np.testing.assert_array_equal(ph.arm_q, reference.arm_q)
    assert {c.other for c in ph.collisions} == {"target", "table"}
    assert any(c.robot not in FINGER_GEOMS for c in ph.collisions)  # the palm reaches it too


def test_an_approach_that_would_push_the_target_is_refused() -> None:
    """A 60 mm box 15 mm off-centre: the open finger would land on it; the plan says which."""
    scene = target_scene("box", 0.06, 0.15, 0.06)
    world, kin, q = at_goal(scene, offset=0.015)
    with pytest.raises(
        GraspError,
        match="at 100 mm: final approach blocked: lhand.*touches target.*; "
        "at 84 mm: final approach blocked",
    ):
        plan_grasp(world, kin, q)


def test_waypoints_are_a_straight_vertical_line_4mm_apart() -> None:
    """Down and up along one vertical line, in equal steps of at most 4 mm, none repeated.

    The planning leaves the twin's arm and fingers as they were.
    """
    scene = target_scene("box", 0.045, 0.1, 0.04)
    world, kin, q = at_goal(scene)
    arm, fingers = world.arm_q.copy(), world.fingers.copy()
    plan = plan_grasp(world, kin, q)
    np.testing.assert_array_equal(world.arm_q, arm)
    np.testing.assert_array_equal(world.fingers, fingers)
    xyz = np.array([kin.pose(p)[:3, 3] for p in plan.descend + plan.lift])
    np.testing.assert_allclose(xyz[:, :2], xyz[:1, :2].repeat(len(xyz), 0), atol=1e-4)
    steps = np.abs(np.diff(xyz[:, 2]))
    assert steps.max() <= 0.004 + 1e-6
    for line in (plan.descend, plan.lift):  # the lift starts where the descent ends
        z = np.array([kin.pose(p)[2, 3] for p in line])
        assert np.abs(np.diff(z)).min() > 0.003
    assert len(plan.descend) == math.ceil(plan.depth / 0.004 - 1e-9) + 1
    assert xyz[len(plan.descend) - 1, 2] == pytest.approx(xyz[0, 2] - plan.depth, abs=1e-4)
    assert xyz[-1, 2] == pytest.approx(xyz[0, 2] - plan.depth + 0.05, abs=1e-4)


def _with_post(distance: float, height: float = 0.06, radius: float = 0.012) -> Scene:
    """The 45 mm box turned 0.3 rad, and a post ``distance`` from it across its short side."""
    d = json.loads(json.dumps(BASE))
    t = d["objects"][0]
    for k in ("size", "radius", "height"):
        t.pop(k, None)
    yaw = 0.3
    t.update(
        kind="box", size=[0.045, 0.1, 0.04], quaternion=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    )
    t["position"][2] = d["table"]["height"] + 0.02
    xy = np.add(t["position"][:2], distance * np.array([math.cos(yaw), math.sin(yaw)]))
    post = {
        "id": "post",
        "kind": "cylinder",
        "role": "obstacle",
        "radius": radius,
        "height": height,
    }
    post["position"] = [float(xy[0]), float(xy[1]), d["table"]["height"] + height / 2]
    d["objects"].append(post)
    return scene_from_dict(d)


def test_beside_a_neighbour_the_hand_goes_down_opened_just_wider_than_the_target() -> None:
    """A post 75 mm away across the box: the open hand would pass it closer than 3 mm.

    The fingers go down at 45 + 2 x 12 mm and keep 3 mm from the post all the way down and as
    they close (MuJoCo's distances at every waypoint); 80 mm away the hand stays fully open.
    """
    from control.grasp import FINGER_MARGIN, SIDE_CLEARANCE
    from drivers.hand import finger_angles as angles

    world, kin, q = at_goal(_with_post(0.075))
    plan = plan_grasp(world, kin, q)
    assert plan.open_width == pytest.approx(0.045 + 2 * SIDE_CLEARANCE)
    m, post = world.model, world.object_geoms["post"]
    fingers = [m.geom(n).id for n in FINGER_GEOMS]
    world.set_fingers(np.array(angles(plan.open_width)))
    for q_k in plan.descend:
        world.set_arm(q_k)
        gap = min(mujoco.mj_geomDistance(m, world.data, g, post, 1.0, None) for g in fingers)
        assert gap >= FINGER_MARGIN - 1e-6
    world2, kin2, q2 = at_goal(_with_post(0.08))
    assert plan_grasp(world2, kin2, q2).open_width == HAND_OPEN


def test_the_physics_goes_down_at_the_narrow_width_the_plan_chose() -> None:
    """A low post 65 mm across the box: fully open, a finger would hit it (the physics says so).

    At the plan's 69 mm, narrowed before going down, the hand holds the box untouched.
    """
    scene = _with_post(0.065, height=0.02)
    world, kin, q = at_goal(scene)
    plan = plan_grasp(world, kin, q)
    assert plan.open_width < HAND_OPEN
    v = predict(scene, plan)
    assert v.outcome == GraspOutcome.held and v.collisions == 0, v.reason
    assert v.sim_seconds == pytest.approx(PRESHAPE_SECONDS + _timeline(plan), abs=0.01)
    wide = predict(scene, plan._replace(open_width=HAND_OPEN))
    assert wide.outcome == GraspOutcome.collision and "touches post" in wide.reason


@pytest.mark.parametrize("height", [0.02, 0.04, 0.06, 0.12])
def test_the_hand_stops_at_the_tips_or_the_palm_clearance(height: float) -> None:
    """At the bottom the tips clear the table or the palm the target, whichever comes first.

    The tips 8 mm above the table (or the pads' centres at mid-height), the palm 5 mm above
    the target: MuJoCo's distances find one of the two tight.
    """
    from control.grasp import PALM_CLEARANCE, TIP_CLEARANCE
    from twin.grasp_physics import PAD_LENGTH

    scene = target_scene("box", 0.045, 0.1, height)
    world, kin, q = at_goal(scene)
    plan = plan_grasp(world, kin, q)
    m, d = world.model, world.data
    world.set_fingers(np.array(finger_angles(plan.open_width)))
    world.set_arm(plan.descend[-1])
    fingers = [m.geom(n).id for n in FINGER_GEOMS]
    palm = [
        g
        for g in world.robot_geoms
        if g not in fingers and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    target = world.object_geoms["target"]
    tip_gap = min(mujoco.mj_geomDistance(m, d, g, world.table_geom, 1.0, None) for g in fingers)
    palm_gap = min(mujoco.mj_geomDistance(m, d, g, target, 1.0, None) for g in palm)
    tips = max(TIP_CLEARANCE, height / 2 - PAD_LENGTH / 2)
    assert tip_gap >= tips - 5e-4 and palm_gap >= PALM_CLEARANCE - 5e-4
    assert min(tip_gap - tips, palm_gap - PALM_CLEARANCE) < 5e-4  # it went as low as it may
    assert plan.depth > 0.01


def _can_with_posts(angles: tuple[float, ...], distance: float = 0.055) -> Scene:
    """A 50 mm can, and 30 mm posts ``distance`` from it at ``angles`` [rad] from the closing.

    The angles are from the closing direction at the goal (the camera's x axis there); the
    posts are low enough to clear the open hand at the goal, in the fingers' way going down.
    """
    d = json.loads(json.dumps(BASE))
    t = d["objects"][0]
    for k in ("size", "radius", "height", "quaternion"):
        t.pop(k, None)
    t.update(kind="cylinder", radius=0.025, height=0.06)
    t["position"][2] = d["table"]["height"] + 0.03
    world = World(scene_from_dict(d))
    x = goal_pose(world, ArmKinematics(locked=world.data.qpos.copy())).camera_pose[:3, 0]
    closing = math.atan2(x[1], x[0])
    for i, a in enumerate(angles):
        xy = np.add(
            t["position"][:2], distance * np.array([math.cos(closing + a), math.sin(closing + a)])
        )
        d["objects"].append(
            {
                "id": f"post{i}",
                "kind": "cylinder",
                "role": "obstacle",
                "radius": 0.012,
                "height": 0.03,
                "position": [float(xy[0]), float(xy[1]), d["table"]["height"] + 0.015],
            }
        )
    return scene_from_dict(d)


def _camera_yaw(world: World, q: np.ndarray) -> float:
    world.set_arm(q)
    cam = world.camera_pose()
    return math.atan2(cam[1, 0], cam[0, 0])


@pytest.mark.parametrize(("posts", "turn"), [((0.0,), 45.0), ((0.0, math.pi / 4), -45.0)])
def test_a_can_with_a_post_in_the_fingers_way_is_closed_on_from_another_side(posts, turn) -> None:
    """A post where the fingers would go down: the hand turns 45 deg, then goes down and holds.

    It turns the other way when a second post stands there, about its vertical axis.

    MuJoCo's camera at every waypoint: it turns in place (0.1 mm) in steps of at most 0.1 rad,
    to the turn asked; the fingers keep 3 mm from every post; the physics copy holds the can
    without touching a post.
    """
    from control.grasp import FINGER_MARGIN, TURN_STEP

    scene = _can_with_posts(posts)
    world, kin, q = at_goal(scene)
    plan = plan_grasp(world, kin, q)
    yaws = np.unwrap([_camera_yaw(world, q_k) for q_k in plan.descend])
    assert math.degrees(yaws[-1] - yaws[0]) == pytest.approx(turn, abs=0.05)
    turning = np.flatnonzero(np.abs(np.diff(yaws)) > 1e-6)
    assert np.abs(np.diff(yaws)).max() <= TURN_STEP + 1e-6 and len(turning) == 8
    world.set_arm(plan.descend[0])
    start = world.camera_pose()[:3, 3].copy()
    for q_k in plan.descend[: turning[-1] + 2]:
        world.set_arm(q_k)
        np.testing.assert_allclose(world.camera_pose()[:3, 3], start, atol=1e-4)
    m = world.model
    fingers = [m.geom(n).id for n in FINGER_GEOMS]
    world.set_fingers(np.array(finger_angles(plan.open_width)))
    for q_k in plan.descend:
        world.set_arm(q_k)
        for i in range(len(posts)):
            post = world.object_geoms[f"post{i}"]
            gap = min(mujoco.mj_geomDistance(m, world.data, g, post, 1.0, None) for g in fingers)
            assert gap >= FINGER_MARGIN - 1e-6
    verdict = predict(scene, plan)
    assert verdict.outcome == GraspOutcome.held and verdict.collisions == 0


def test_a_can_ringed_by_posts_names_every_width_and_turn_tried() -> None:
    """Posts at 0, 45, -45 and 90 deg: every turn at both widths is blocked, each one named."""
    scene = _can_with_posts((0.0, math.pi / 4, -math.pi / 4, math.pi / 2))
    world, kin, q = at_goal(scene)
    with pytest.raises(GraspError) as err:
        plan_grasp(world, kin, q)
    tried = [part.split(":")[0] for part in str(err.value).split("; ")]
    assert tried == [
        f"at {w} mm{t}"
        for t in ("", " turned +45 deg", " turned -45 deg", " turned +90 deg")
        for w in (100, 74)
    ]


def test_a_box_is_never_turned() -> None:
    """A low post 55 mm across a box's short side: refused at both widths, and no turn tried."""
    world, kin, q = at_goal(_with_post(0.055, height=0.02))
    with pytest.raises(GraspError) as err:
        plan_grasp(world, kin, q)
    parts = str(err.value).split("; ")
    assert [part.split(":")[0] for part in parts] == ["at 100 mm", "at 69 mm"]
    for part in parts:  # the finger's distance, as MuJoCo measured it, short of the 3 mm needed
        gap = float(part.split("a finger passes ")[1].split(" mm")[0])
        assert 1.0 < gap < 3.0 and part.endswith("from post (needs 3)")


def test_a_post_in_the_gap_the_closing_fingers_sweep_blocks_the_close() -> None:
    """A thin low post 6 mm off the box's side, inside the open hand: the close is blocked.

    The descent clears it, the close would sweep a finger through it; narrowed, the descent
    itself would hit it.
    """
    world, kin, q = at_goal(_with_post(0.0225 + 0.006 + 0.004, height=0.02, radius=0.004))
    with pytest.raises(GraspError) as err:
        plan_grasp(world, kin, q)
    wide, narrow = str(err.value).split("; ")
    assert wide.startswith("at 100 mm: close blocked: a finger passes") and "from post" in wide
    assert narrow.startswith("at 69 mm: final approach blocked")
