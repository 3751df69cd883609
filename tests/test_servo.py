"""The servo loop with the oracle policy and the mock arm, and the mock arm itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control.config import ServoConfig
from control.session import oracle_session
from drivers.errors import CommandRejected, NotConnectedError
from drivers.limits import LARM_LIMITS
from drivers.mock import MockDriver
from perception import scene_from_dict
from twin.world import World

NAMES = tuple(j.name for j in LARM_LIMITS)


@pytest.fixture(scope="module")
def target_only(example_scene_dict):
    d = dict(example_scene_dict)
    d["objects"] = [example_scene_dict["objects"][0]]
    return scene_from_dict(d)


def test_oracle_converges_from_20_range1_starts(target_only) -> None:
    """20 seeded Range 1 starts end within 0.1 mm and 0.05 deg, in view and without contact."""
    for seed in range(20):
        r = oracle_session(World(target_only), ServoConfig(), seed)
        assert r.status == "converged", (seed, r.reason)
        last = r.ticks[-1]
        assert np.linalg.norm(last.error_mm) < 0.1, seed
        assert np.linalg.norm(last.error_deg) < 0.05, seed
        assert all(t.qp == "solved" for t in r.ticks)
        assert len(r.ticks) <= 40  # the paper needed about 40


def test_mock_tracks_through_a_lag_and_caps_velocity() -> None:
    """A step command is approached exponentially and never faster than the limits."""
    q0 = np.zeros(6) - 0.5
    with MockDriver(q0, tau=0.02) as arm:
        target = q0 + 0.01
        applied = arm.send_command(NAMES, target, dt=0.1)
        assert applied.clipped == ()
        arm.advance(0.02)
        moved = arm.read_state() - q0
        np.testing.assert_allclose(moved, 0.01 * (1 - math.exp(-1)), rtol=0.05)
        arm.advance(0.2)
        np.testing.assert_allclose(arm.read_state(), target, atol=1e-6)
        now = arm.read_state()
        applied = arm.send_command(NAMES, now + 1.0, dt=0.1)
        caps = np.array([j.velocity for j in LARM_LIMITS]) * 0.1
        upper = np.array([j.upper for j in LARM_LIMITS])
        np.testing.assert_allclose(
            np.array(applied.position) - now, np.minimum(caps, upper - now), atol=1e-12
        )
        assert applied.clipped == NAMES


def test_mock_rejects_bad_commands_and_use_before_connect() -> None:
    """NaN, wrong names and a missing connect are refused; the arm does not move."""
    arm = MockDriver(np.zeros(6) - 0.5)
    with pytest.raises(NotConnectedError):
        arm.read_state()
    with arm:
        before = arm.read_state()
        with pytest.raises(CommandRejected, match="non-finite position for LARM_JOINT2"):
            arm.send_command(NAMES, [0, 0, math.nan, 0, 0, 0], 0.1)
        with pytest.raises(CommandRejected, match="do not match"):
            arm.send_command(("RARM_JOINT0",) + NAMES[1:], before, 0.1)
        arm.advance(0.1)
        np.testing.assert_array_equal(arm.read_state(), before)


def test_a_measured_position_that_is_not_finite_bounds_no_step() -> None:
    """With NaN as the measured position the velocity cap would pass any target: refused."""
    from drivers.safety import clamp_command

    now = [0.0, -0.5, -1.0, 0.0, 0.0, 0.0]
    now[3] = math.nan
    with pytest.raises(CommandRejected, match="measured position of LARM_JOINT3 is not finite"):
        clamp_command(NAMES, [0.0, -0.5, -1.0, 1.5, 0.0, 0.0], now, LARM_LIMITS, 0.08)


def test_stall_detector_needs_real_progress() -> None:
    """Shrinking by less than 10 % over the window counts as stalled; steady halving does not."""
    from control.servo import stalled

    assert not stalled([8.0, 4.0, 2.0, 1.0], 3, 0.1)
    assert stalled([10.0, 9.9, 10.1, 9.5], 3, 0.1)
    assert not stalled([10.0, 9.9], 3, 0.1)  # too early to judge
    assert not stalled([10.0, 10.0, 10.0, 10.0], 0, 0.1)  # switched off


def test_an_obstacle_beside_the_path_is_escaped_without_contact(example_scene) -> None:
    """A tall cylinder blocking the straight descent is escaped without contact (t_g relaxed)."""
    from control.policies import OraclePolicy
    from control.servo import ServoLoop
    from twin.goal import goal_pose
    from twin.kinematics import ArmKinematics

    world = World(example_scene)
    kin = ArmKinematics()
    goal = goal_pose(world, kin)
    cfg = ServoConfig()
    loop = ServoLoop(world, kin, OraclePolicy(goal.camera_pose), goal.q, goal.camera_pose, cfg)
    try:
        with MockDriver(world.arm_q) as arm:
            r = loop.run(arm)
    finally:
        loop.close()
    assert r.status == "converged", r.reason
    assert np.linalg.norm(r.ticks[-1].error_mm) < 0.1
    assert max(t.threshold for t in r.ticks) > cfg.threshold  # the relaxation did the work


def test_evaluation_protocol_reports_table_1(tmp_path) -> None:
    """Four random sessions: all converge under 0.1 mm with no collision or violation."""
    from control.evaluate import evaluate, table

    result = evaluate(4, 0, ServoConfig())
    s = result["summary"]
    assert len(result["per_session"]) == 4 and s["sessions"] == 4
    assert s["converged"] == 4 and s["collisions"] == 0
    assert s["fov_violations"] == 0 and s["joint_limit_violations"] == 0
    assert s["position_error_mm"] < 0.1 and s["orientation_error_deg"] < 0.05
    assert any(r["obstacles"] > 0 for r in result["per_session"])
    assert "paper mean" in table(s, "oracle")


def test_the_pick_protocol_reports_robot_and_compute_time() -> None:
    """Two picks from home: grasped, the compute the arm waits for under half the motion.

    The mock in process moves at once, so a pick's wall time is its compute and planning.
    """
    from control.evaluate import evaluate

    s = evaluate(2, 0, ServoConfig.for_policy("oracle"), task="pick")["summary"]
    assert s["grasped"] == 2 and s["collisions"] == 0
    assert 0 < s["compute_seconds_median"] < 0.5 * s["pick_seconds_median"]


def test_a_lost_driver_stops_the_loop_with_the_reason(target_only) -> None:
    """When the driver vanishes mid-run the loop ends as driver-lost, keeping the ticks so far."""
    from control.policies import OraclePolicy
    from control.servo import ServoLoop
    from drivers.errors import DriverLost
    from twin.goal import goal_pose
    from twin.kinematics import ArmKinematics

    class Vanishing(MockDriver):
        reads = 0

        def read_state(self):
            self.reads += 1
            if self.reads > 2:
                raise DriverLost("driver at test lost: its liveliness token disappeared")
            return super().read_state()

    world = World(target_only)
    kin = ArmKinematics()
    goal = goal_pose(world, kin)
    loop = ServoLoop(
        world, kin, OraclePolicy(goal.camera_pose), goal.q, goal.camera_pose, ServoConfig()
    )
    try:
        with Vanishing(world.arm_q) as arm:
            r = loop.run(arm)
    finally:
        loop.close()
    assert r.status == "driver-lost" and "liveliness token" in r.reason
    assert len(r.ticks) == 2 and r.final_image is not None


def _loop(scene, cfg: ServoConfig):
    from control.policies import OraclePolicy
    from control.servo import ServoLoop
    from twin.goal import goal_pose
    from twin.kinematics import ArmKinematics

    world = World(scene)
    kin = ArmKinematics()
    goal = goal_pose(world, kin)
    loop = ServoLoop(world, kin, OraclePolicy(goal.camera_pose), goal.q, goal.camera_pose, cfg)
    return loop, goal.q


def test_the_hand_clearance_is_its_distance_to_the_nearest_obstacle(example_scene) -> None:
    """The hand's clearance at the goal, and infinite with no obstacle.

    At the example's goal it is the gap MuJoCo's contact pass reports with a wide margin, a
    route other than the mj_geomDistance calls that computed it.
    """
    import mujoco

    from twin.avoid import HAND_BODIES

    loop, q_goal = _loop(example_scene, ServoConfig())
    loop.close()
    world, clearance = loop.world, loop.clearance
    m, d = world.model, world.data
    obstacle = world.object_geoms[next(o.id for o in example_scene.objects if o.role == "obstacle")]
    m.geom_margin[obstacle] = 0.3
    world.set_arm(q_goal)
    mujoco.mj_collision(m, d)
    hand = {m.body(b).id for b in HAND_BODIES}
    gaps = [
        c.dist
        for c in d.contact[: d.ncon]
        if obstacle in (c.geom1, c.geom2) and m.geom_bodyid[c.geom1 + c.geom2 - obstacle] in hand
    ]
    assert 0.0 < clearance.distance < 0.3 and 0.05 < clearance.radius < 0.2
    assert clearance.distance == pytest.approx(min(gaps), abs=1e-6)
    clear, _ = _loop(
        example_scene.model_copy(update={"objects": example_scene.objects[:1]}), ServoConfig()
    )
    clear.close()
    assert clear.clearance.distance == math.inf


def test_mediation_is_skipped_only_where_no_obstacle_is_within_reach(example_scene) -> None:
    """Every direction unsafe by G: a clear goal passes v_g unchanged, eq. (2) blocks it otherwise.

    Blocked: the same v_g where the obstacle lies within its sweep, or with the gate off.
    """
    unsafe = np.ones(180)
    v_g = np.array([0.002, -0.001, 0.003, 0.0, 0.01, 0.0])
    target_only = example_scene.model_copy(update={"objects": example_scene.objects[:1]})
    for scene, cfg, free in (
        (target_only, ServoConfig(), True),
        (example_scene, ServoConfig(), None),
        (target_only, ServoConfig(clear_margin=math.inf), False),
    ):
        loop, _ = _loop(scene, cfg)
        try:
            reach = np.linalg.norm(v_g[:3]) + loop.clearance.radius * np.linalg.norm(v_g[3:])
            if free is None:  # the obstacle: within reach of this v_g or not, as measured
                free = cfg.clear_scale * reach + cfg.clear_margin < loop.clearance.distance
            med, used = loop.mediated(v_g, lambda: unsafe, cfg.threshold)
        finally:
            loop.close()
        np.testing.assert_allclose(
            med.v, loop.scaled(v_g) if free else [0, 0, 0, *v_g[3:] * cfg.gain]
        )
        assert med.blocked is not free
        assert (used is None) == free  # CNN_avoid runs only where its G is needed


def test_a_jittering_policy_settles_instead_of_running_out(target_only) -> None:
    """A policy at its noise floor settles (``settle_window``) rather than running out.

    A v_g with 0.5 mm of noise never asks for a step under the stop threshold; with the window
    the loop stops once the image matches and has stopped improving, near the goal.
    """
    from control.policies import OraclePolicy
    from control.policies.base import PolicyOutput
    from control.session import prepare_session
    from twin.kinematics import ArmKinematics

    class Jitter(OraclePolicy):
        rng = np.random.default_rng(0)

        def act(self, current, goal, world):
            out = super().act(current, goal, world)
            noise = self.rng.normal(0.0, 0.0005 / math.sqrt(3), 6) * [1, 1, 1, 0, 0, 0]
            return PolicyOutput(out.v_g + noise, out.safety)

    results = {}
    for window in (0, 10):
        world = World(target_only)
        config = ServoConfig(settle_window=window, max_iterations=80, stop_image=12.0)
        q0, loop = prepare_session(
            world,
            ArmKinematics(locked=world.data.qpos.copy()),
            Jitter,
            config,
            np.random.default_rng(3),
        )
        try:
            with MockDriver(q0) as driver:
                results[window] = loop.run(driver)
        finally:
            loop.close()
    assert results[0].status == "step-limit"
    settled = results[10]
    assert settled.status == "converged" and settled.reason.startswith("settled in")
    assert len(settled.ticks) < 60 and np.linalg.norm(settled.ticks[-1].error_mm) < 1.0


def test_ctrl_c_holds_the_arm_and_keeps_the_iterations_so_far(target_only) -> None:
    """Ctrl-C in the loop: the arm is told to hold, and the ticks travel with the interrupt."""
    from control.policies import OraclePolicy
    from control.servo import Interrupted, ServoLoop
    from twin.goal import goal_pose
    from twin.kinematics import ArmKinematics

    class Interrupting(MockDriver):
        reads = holds = 0

        def read_state(self):
            self.reads += 1
            if self.reads == 4:
                raise KeyboardInterrupt
            return super().read_state()

        def hold(self) -> None:
            self.holds += 1
            super().hold()

    world = World(target_only)
    kin = ArmKinematics()
    goal = goal_pose(world, kin)
    loop = ServoLoop(
        world, kin, OraclePolicy(goal.camera_pose), goal.q, goal.camera_pose, ServoConfig()
    )
    start = goal.q + np.radians([3.0, -3.0, 3.0, 0.0, 0.0, 0.0])
    try:
        with Interrupting(start) as arm, pytest.raises(Interrupted) as stop:
            loop.run(arm)
    finally:
        loop.close()
    r = stop.value.result
    assert isinstance(stop.value, KeyboardInterrupt)  # what writes no run still stops
    assert r.status == "interrupted" and "servo iteration 3" in r.reason
    assert len(r.ticks) == 3 and r.final_image is not None and arm.holds == 1
    np.testing.assert_array_equal(arm._target, arm.position)  # the hold: it stays where it is
