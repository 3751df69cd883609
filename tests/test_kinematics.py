"""One source of truth: MuJoCo and Pinocchio agree on the wrist camera, and so do Jacobians."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin

from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS, CAMERA_NAME, ROBOT_XML, joint_table


def _mujoco_camera_pose(m: mujoco.MjModel, d: mujoco.MjData, q_full: np.ndarray) -> np.ndarray:
    d.qpos[:] = q_full
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    c = m.camera(CAMERA_NAME).id
    T = np.eye(4)
    T[:3, :3] = d.cam_xmat[c].reshape(3, 3)
    T[:3, 3] = d.cam_xpos[c]
    return T


def test_camera_pose_agrees_over_100_random_configurations() -> None:
    """Every joint random within limits: positions within 1e-6 m, rotations within 1e-6 rad."""
    m = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    d = mujoco.MjData(m)
    full = pin.buildModelFromMJCF(str(ROBOT_XML))
    pdata = full.createData()
    fid = full.getFrameId(CAMERA_NAME)
    t = joint_table()
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.uniform(t.lower, t.upper)
        T_mj = _mujoco_camera_pose(m, d, q)
        pin.framesForwardKinematics(full, pdata, q)
        T_pin = pdata.oMf[fid].homogeneous
        assert np.linalg.norm(T_pin[:3, 3] - T_mj[:3, 3]) < 1e-6
        angle = np.linalg.norm(pin.log3(T_pin[:3, :3].T @ T_mj[:3, :3]))
        assert angle < 1e-6


def test_arm_model_agrees_with_full_mujoco_model(arm_kinematics: ArmKinematics) -> None:
    """The reduced 6-joint model places the camera where MuJoCo does with the rest at home."""
    m = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    d = mujoco.MjData(m)
    t = joint_table()
    idx = t.index(ARM_JOINTS)
    rng = np.random.default_rng(1)
    for _ in range(100):
        q_arm = rng.uniform(arm_kinematics.lower, arm_kinematics.upper)
        q_full = t.home.copy()
        q_full[idx] = q_arm
        np.testing.assert_allclose(
            arm_kinematics.pose(q_arm), _mujoco_camera_pose(m, d, q_full), atol=1e-9
        )


def test_jacobian_matches_finite_differences_of_mujoco_pose(arm_kinematics) -> None:
    """Pinocchio's world-aligned camera Jacobian equals central differences of MuJoCo's pose."""
    m = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    d = mujoco.MjData(m)
    t = joint_table()
    idx = t.index(ARM_JOINTS)
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(20):
        q = rng.uniform(arm_kinematics.lower + 0.01, arm_kinematics.upper - 0.01)
        jac = arm_kinematics.jacobian(q)
        fd = np.zeros((6, 6))
        for j in range(6):
            poses = []
            for sign in (1, -1):
                qf = t.home.copy()
                qf[idx] = q
                qf[idx[j]] += sign * h
                poses.append(_mujoco_camera_pose(m, d, qf))
            fd[:3, j] = (poses[0][:3, 3] - poses[1][:3, 3]) / (2 * h)
            fd[3:, j] = pin.log3(poses[0][:3, :3] @ poses[1][:3, :3].T) / (2 * h)
        np.testing.assert_allclose(jac, fd, atol=1e-6)


def test_limits_are_the_model_limits(arm_kinematics) -> None:
    """The arm's limits are robot.xml's: Pinocchio's parsed ones equal MuJoCo's."""
    full = pin.buildModelFromMJCF(str(ROBOT_XML))
    t = joint_table()
    np.testing.assert_allclose(full.lowerPositionLimit, t.lower)
    np.testing.assert_allclose(full.upperPositionLimit, t.upper)
    assert arm_kinematics.within_limits(t.home[t.index(ARM_JOINTS)])
    assert not arm_kinematics.within_limits(arm_kinematics.upper + 1e-3)
