"""The driver's own copy of the left arm's joint limits.

Deliberately not read from the twin's model: the driver is the last line of defence and must
not trust the planner. Values from the HIRO COLLADA model (sources: twin/models/hiro/README.md);
a test checks that the twin's robot.xml agrees.
"""

from __future__ import annotations

from typing import NamedTuple


class JointLimit(NamedTuple):
    """Position and velocity limits of one joint."""

    name: str
    lower: float  # [rad]
    upper: float  # [rad]
    velocity: float  # [rad/s]


LARM_LIMITS: tuple[JointLimit, ...] = (
    JointLimit("LARM_JOINT0", -1.53589, 1.53589, 3.002),
    JointLimit("LARM_JOINT1", -2.44346, 1.0472, 2.321),
    JointLimit("LARM_JOINT2", -2.75762, 0.0, 3.997),
    JointLimit("LARM_JOINT3", -2.87979, 1.8326, 2.618),
    JointLimit("LARM_JOINT4", -1.74533, 1.74533, 4.363),
    JointLimit("LARM_JOINT5", -2.84489, 2.84489, 5.236),
)

#: HIRO's goInitial pose of the left arm [rad], where the mock starts; a test checks that the
#: twin's ``home`` keyframe agrees.
LARM_HOME: tuple[float, ...] = (0.010472, 0.0, -1.745329, -0.265290, 0.164061, -0.055851)
