"""The grasp planned at the goal while the servo runs says what the sequential plan says."""

from __future__ import annotations

import numpy as np
import pytest

from control.grasp import GRASP_EFFORT, Prediction, plan_grasp
from control.pick import agrees, plan_at_goal
from twin.errors import TwinError
from twin.goal import goal_pose
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.random_scene import random_scene
from twin.world import World


def _verdict(prediction: Prediction) -> str:
    """What a prediction decides: a collision on the way down, or the close and lift's outcome."""
    hit = prediction.collision()
    return hit.outcome if hit is not None else prediction.close_and_lift().outcome


@pytest.mark.parametrize(
    "seeds", [range(6), pytest.param(range(6, 26), marks=pytest.mark.slow)], ids=["6", "20"]
)
def test_the_overlapped_prediction_gives_the_sequential_verdict(seeds: range) -> None:
    """The plan made at the goal and the one made where the servo ended reach one verdict.

    Random twin scenes: the first is made as the pick makes it while the servo runs, the
    second where the servo ended, 0.8 mm and 0.3 deg off the goal; the two agree (the pick
    takes the first) and their physics predictions reach the same verdict.
    """
    kin, verdicts = ArmKinematics(), []
    for seed in seeds:
        scene = random_scene(np.random.default_rng(seed))
        world = World(scene)
        try:
            goal = goal_pose(world, kin)
        except TwinError:
            continue
        ahead = plan_at_goal(
            scene, world.data.qpos.copy(), kin, goal.camera_pose, goal.q, GRASP_EFFORT, None
        )
        end = goal.camera_pose.copy()
        end[:3, 3] += (0.0006, -0.0005, 0.0002)
        turn = np.radians(0.3)
        end[:3, :3] = end[:3, :3] @ np.array(
            [[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]]
        )
        q_end = solve_ik(kin, end, seeds=[goal.q]).q
        try:
            sequential = Prediction(scene, plan_grasp(world, kin, q_end, GRASP_EFFORT))
        except TwinError:
            assert ahead is None, seed  # blocked at the goal as where the servo ended
            continue
        assert ahead is not None, seed
        assert agrees(kin, ahead[0].descend[0], q_end), seed
        verdicts.append((seed, _verdict(ahead[1]), _verdict(sequential)))
    assert len(verdicts) >= len(seeds) // 2, verdicts  # most scenes have a grasp to compare
    assert all(a == b for _, a, b in verdicts), verdicts
