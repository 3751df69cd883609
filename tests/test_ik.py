"""The goal IK reaches what is reachable, inside the limits, and reports what is not."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from twin.errors import UnreachableError
from twin.goal import look_down_pose
from twin.ik import solve_ik
from twin.robot import ARM_JOINTS, joint_table


def _errors(kin, q, target) -> tuple[float, float]:
    T = kin.pose(q)
    pos = np.linalg.norm(T[:3, 3] - target[:3, 3])
    rot = np.linalg.norm(pin.log3(T[:3, :3].T @ target[:3, :3]))
    return pos, rot


def test_reaches_50_random_reachable_poses_within_limits(arm_kinematics) -> None:
    """Poses made by FK of random in-limit configurations are reached to 0.1 mm and 0.05 deg."""
    kin = arm_kinematics
    home = joint_table().home[joint_table().index(ARM_JOINTS)]
    rng = np.random.default_rng(3)
    for _ in range(50):
        target = kin.pose(rng.uniform(kin.lower, kin.upper))
        res = solve_ik(kin, target, seeds=[home], rng=rng)
        pos, rot = _errors(kin, res.q, target)
        assert pos < 1e-4 and np.degrees(rot) < 0.05
        assert kin.within_limits(res.q)


@pytest.mark.parametrize(
    "position",
    [(1.2, 0.2, 0.0), (0.3, 0.2, -0.8), (-0.6, 0.2, 0.0)],
    ids=["too-far-forward", "below-reach", "behind-the-robot"],
)
def test_unreachable_poses_are_reported(arm_kinematics, position) -> None:
    """A pose the arm cannot reach raises UnreachableError with the closest miss."""
    home = joint_table().home[joint_table().index(ARM_JOINTS)]
    with pytest.raises(UnreachableError, match=r"out of reach .* closest miss \d+\.\d mm"):
        solve_ik(
            arm_kinematics, look_down_pose(np.array(position), 0.0), seeds=[home], random_restarts=4
        )


def test_rejected_solutions_are_not_returned(arm_kinematics) -> None:
    """When every solution fails the accept test (e.g. collides), the IK says so."""
    home = joint_table().home[joint_table().index(ARM_JOINTS)]
    target = arm_kinematics.pose(home)
    with pytest.raises(UnreachableError, match="rejected"):
        solve_ik(arm_kinematics, target, seeds=[home], accept=lambda q: False, random_restarts=2)
