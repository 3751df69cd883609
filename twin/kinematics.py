"""Left-arm kinematics in Pinocchio, parsed from the same robot.xml MuJoCo compiles.

The QP and the IK need frame Jacobians; Pinocchio computes them. Every joint but the six of
the left arm is locked at the ``home`` keyframe, so vectors here have six entries in
:data:`twin.robot.ARM_JOINTS` order.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .robot import ARM_JOINTS, CAMERA_NAME, ROBOT_XML, joint_table


class ArmKinematics:
    """Forward kinematics and Jacobians of one frame on the left arm.

    Args:
        frame: a site or body name of robot.xml; the wrist camera by default.
        locked: full-model joint configuration the non-arm joints are locked at
            (qpos order); the ``home`` keyframe by default.
    """

    def __init__(self, frame: str = CAMERA_NAME, locked: np.ndarray | None = None) -> None:
        table = joint_table()
        full = pin.buildModelFromMJCF(str(ROBOT_XML))
        q_ref = table.home if locked is None else np.asarray(locked, dtype=float)
        lock_ids = [full.getJointId(n) for n in table.names if n not in ARM_JOINTS]
        self.model = pin.buildReducedModel(full, lock_ids, q_ref)
        if tuple(self.model.names[1:]) != ARM_JOINTS:
            raise RuntimeError(f"unexpected arm joints {list(self.model.names[1:])}")
        self.data = self.model.createData()
        if not self.model.existFrame(frame):
            raise KeyError(f"no frame {frame!r} in {ROBOT_XML.name}")
        self.frame_id = self.model.getFrameId(frame)
        idx = table.index(ARM_JOINTS)
        self.lower = table.lower[idx]
        self.upper = table.upper[idx]
        self.velocity = table.velocity[idx]

    def pose(self, q: np.ndarray) -> np.ndarray:
        """World (WAIST) pose of the frame, 4x4 homogeneous [m]."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.frame_id].homogeneous.copy()

    def jacobian(self, q: np.ndarray, local: bool = False) -> np.ndarray:
        """6x6 frame Jacobian, linear rows then angular rows.

        Args:
            q: arm joint angles [rad].
            local: express the twist in the frame itself (True) or in world-aligned axes at
                the frame's origin (False, pin.LOCAL_WORLD_ALIGNED).
        """
        ref = pin.LOCAL if local else pin.LOCAL_WORLD_ALIGNED
        return pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.frame_id, ref
        )

    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True when every joint lies within its limits widened by ``tol`` [rad]."""
        q = np.asarray(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))
