"""The driver's own copy of the joint limits agrees with the twin's model."""

from __future__ import annotations

import numpy as np

from drivers.limits import LARM_LIMITS
from twin.robot import ARM_JOINTS, joint_table


def test_driver_limits_agree_with_robot_xml() -> None:
    """Names, position and velocity limits are identical to 1e-9."""
    t = joint_table()
    idx = t.index(ARM_JOINTS)
    assert tuple(j.name for j in LARM_LIMITS) == ARM_JOINTS
    np.testing.assert_allclose([j.lower for j in LARM_LIMITS], t.lower[idx], atol=1e-9)
    np.testing.assert_allclose([j.upper for j in LARM_LIMITS], t.upper[idx], atol=1e-9)
    np.testing.assert_allclose([j.velocity for j in LARM_LIMITS], t.velocity[idx], atol=1e-9)
