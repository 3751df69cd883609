#!/usr/bin/env python
"""twinservo's hand relay: a ROS 1 node for HIRO's own PC.

hironx moves HIRO's fingers through hrpsys's ServoController, which has no ROS topic. The HIRO
driver (``drivers serve --driver hiro``) publishes each checked hand command as a
``control_msgs/GripperCommand`` on ``/lhand_controller/command`` (``position``: the pad gap in
metres; ``max_effort``: the effort in percent), bridged to the robot's ROS 1 graph. This node
subscribes to it and, for each message, calls hironx's ``setHandEffort(hand, effort)`` then
``setHandWidth(hand, width_mm)``. It checks each message again, as the driver did: a width
outside 0-115.8 mm, an effort outside 1-100 % or a non-number reaches no servo; it logs one line
naming the field instead.

It runs where hironx_ros_bridge is installed, under the robot's ROS 1 Python (2.7 on Indigo to
Melodic, 3 on Noetic), so it imports nothing from twinservo and keeps to the syntax both read::

    python hand_relay.py _robot:=RobotHardware0 _hand:=lhand _topic:=/lhand_controller/command

Private parameters: ``~robot`` (the robot RTC's name: RobotHardware0 on the real robot,
``HiroNX(Robot)0`` in hrpsys's simulation), ``~url`` (the model file hironx loads, empty for
its default), ``~hand`` (lhand or rhand), ``~topic``.
"""

import math

WIDTH_MM = (0.0, 115.8)  # setHandWidth's range on HIRO [mm]
EFFORT = (1.0, 100.0)  # setHandEffort's range [%]


def _finite(x):
    return not (math.isnan(x) or math.isinf(x))  # Python 2.7's math has no isfinite


def checked(position, max_effort):
    """(width [mm], effort [%]) of a GripperCommand's fields, or ValueError naming the field."""
    width = float(position) * 1000.0
    if not (_finite(width) and WIDTH_MM[0] <= width <= WIDTH_MM[1]):
        raise ValueError("position {!r} m: outside {:.0f}-{:.1f} mm".format(position, *WIDTH_MM))
    effort = float(max_effort)
    if not (_finite(effort) and EFFORT[0] <= effort <= EFFORT[1]):
        raise ValueError("max_effort {!r}: outside {:.0f}-{:.0f} %".format(max_effort, *EFFORT))
    return width, effort


class Relay(object):
    """Each GripperCommand to the ServoController of one hand, through hironx's client."""

    def __init__(self, robot, hand, log):
        """``robot``: hironx's HIRONX client, initialised; ``log``: one-line error logger."""
        self.robot, self.hand, self.log = robot, hand, log

    def __call__(self, msg):
        """Check one message; the effort first, so the width moves at the effort asked for."""
        try:
            width, effort = checked(msg.position, msg.max_effort)
        except (TypeError, ValueError) as err:
            self.log("hand relay: refused a GripperCommand: {}".format(err))
            return
        self.robot.setHandEffort(self.hand, effort)
        self.robot.setHandWidth(self.hand, width)


def main():
    """Connect to the robot through hironx, then relay until shut down."""
    import rospy
    from control_msgs.msg import GripperCommand
    from hironx_ros_bridge.hironx_client import HIRONX

    rospy.init_node("twinservo_hand_relay")
    hand = rospy.get_param("~hand", "lhand")
    if hand not in ("lhand", "rhand"):
        rospy.logfatal("hand relay: ~hand {!r}: not lhand or rhand".format(hand))
        raise SystemExit(2)
    robot = HIRONX()
    robot.init(
        robotname=rospy.get_param("~robot", "RobotHardware0"), url=rospy.get_param("~url", "")
    )
    topic = rospy.get_param("~topic", "/lhand_controller/command")
    rospy.Subscriber(topic, GripperCommand, Relay(robot, hand, rospy.logerr), queue_size=1)
    rospy.loginfo("hand relay: {} -> {} (setHandEffort, setHandWidth)".format(topic, hand))
    rospy.spin()


if __name__ == "__main__":
    main()
