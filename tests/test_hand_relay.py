"""The hand relay for HIRO's PC, run against stand-ins for rospy and hironx's client.

No ROS is installed here: the relay's ``main`` gets a stand-in ``rospy`` (parameters, one
subscription, a spin that delivers what was published), ``control_msgs.msg`` and
``hironx_ros_bridge.hironx_client.HIRONX`` that records the ServoController calls. The messages
are the HIRO driver's own: its GripperCommand bytes, decoded field for field.
"""

from __future__ import annotations

import ast
import math
import sys
import types
from pathlib import Path

import pytest

from drivers.hand import validate_hand
from drivers.protocol import decode_hand, encode_hand
from drivers.robot_pc import hand_relay

RELAY = Path(hand_relay.__file__)


class _Robot:
    """hironx's HIRONX as far as the relay uses it: init, then the two hand calls."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def init(self, robotname: str, url: str) -> None:
        self.calls.append(("init", robotname, url))

    def setHandEffort(self, hand: str, effort: float) -> None:  # noqa: N802 - hironx's name
        self.calls.append(("setHandEffort", hand, effort))

    def setHandWidth(self, hand: str, width: float) -> None:  # noqa: N802 - hironx's name
        self.calls.append(("setHandWidth", hand, width))


def _from_driver(width: float, effort: float) -> types.SimpleNamespace:
    """What the relay receives for the driver's checked command: its bytes' two fields."""
    cmd = validate_hand(width, effort)
    position, max_effort = decode_hand(encode_hand(cmd.width, cmd.effort))
    return types.SimpleNamespace(position=position, max_effort=max_effort)


def _stand_ins(monkeypatch, params: dict, published: list) -> tuple[_Robot, list, list]:
    """rospy, control_msgs and hironx's client as modules; the robot, subscriptions, log."""
    robot, subs, log = _Robot(), [], []
    rospy = types.ModuleType("rospy")
    rospy.init_node = lambda name: log.append(("node", name))
    rospy.get_param = lambda key, default=None: params.get(key, default)
    rospy.Subscriber = lambda topic, kind, cb, queue_size=None: subs.append((topic, kind, cb))
    rospy.logerr = lambda text: log.append(("error", text))
    rospy.logfatal = lambda text: log.append(("fatal", text))
    rospy.loginfo = lambda text: log.append(("info", text))

    def spin() -> None:
        for msg in published:
            for _, _, cb in subs:
                cb(msg)

    rospy.spin = spin
    msgs = types.ModuleType("control_msgs.msg")
    msgs.GripperCommand = type("GripperCommand", (), {})
    client = types.ModuleType("hironx_ros_bridge.hironx_client")
    client.HIRONX = lambda: robot
    for name, module in {
        "rospy": rospy,
        "control_msgs": types.ModuleType("control_msgs"),
        "control_msgs.msg": msgs,
        "hironx_ros_bridge": types.ModuleType("hironx_ros_bridge"),
        "hironx_ros_bridge.hironx_client": client,
    }.items():
        monkeypatch.setitem(sys.modules, name, module)
    return robot, subs, log


def test_each_driver_command_sets_the_effort_then_the_width_in_mm(monkeypatch) -> None:
    """Two of the driver's commands: setHandEffort then setHandWidth each, in order, in mm.

    The node connects as the real robot's RTC by default and subscribes to the driver's topic
    with the GripperCommand type.
    """
    published = [_from_driver(0.0612, 40.0), _from_driver(0.02, 100.0)]
    robot, subs, log = _stand_ins(monkeypatch, {}, published)
    hand_relay.main()
    (topic, kind, _), = subs  # fmt: skip
    assert topic == "/lhand_controller/command" and kind.__name__ == "GripperCommand"
    assert robot.calls[0] == ("init", "RobotHardware0", "")
    effort, width = robot.calls[1], robot.calls[2]
    assert effort == ("setHandEffort", "lhand", 40.0)
    assert width[:2] == ("setHandWidth", "lhand") and width[2] == pytest.approx(61.2, abs=1e-9)
    assert robot.calls[3] == ("setHandEffort", "lhand", 100.0)
    assert robot.calls[4][2] == pytest.approx(20.0, abs=1e-9) and len(robot.calls) == 5
    assert not [e for e in log if e[0] in ("error", "fatal")]


@pytest.mark.parametrize(
    ("position", "max_effort", "field"),
    [
        (math.nan, 50.0, "position nan m: outside 0-115.8 mm"),
        (0.12, 50.0, "position 0.12 m: outside 0-115.8 mm"),
        (-0.001, 50.0, "position -0.001 m"),
        (0.05, 0.0, "max_effort 0.0: outside 1-100 %"),
        (0.05, math.inf, "max_effort inf"),
        (0.05, "hard", "could not convert string to float"),
    ],
)
def test_a_command_the_hand_cannot_take_reaches_no_servo(
    monkeypatch, position, max_effort, field
) -> None:
    """A width or effort out of range, or not a number: no call, one error line naming it."""
    bad = types.SimpleNamespace(position=position, max_effort=max_effort)
    robot, _, log = _stand_ins(monkeypatch, {"~hand": "rhand"}, [bad, _from_driver(0.03, 10.0)])
    hand_relay.main()
    errors = [text for kind, text in log if kind == "error"]
    assert len(errors) == 1 and field in errors[0], errors
    assert robot.calls[1:] == [("setHandEffort", "rhand", 10.0), ("setHandWidth", "rhand", 30.0)]


def test_an_unknown_hand_is_refused_before_the_robot_is_touched(monkeypatch) -> None:
    robot, subs, log = _stand_ins(monkeypatch, {"~hand": "head"}, [])
    with pytest.raises(SystemExit) as stop:
        hand_relay.main()
    assert stop.value.code == 2 and not robot.calls and not subs
    assert ("fatal", "hand relay: ~hand 'head': not lhand or rhand") in log


def test_the_relay_parses_as_python_2_7_would_read_it() -> None:
    """ROS 1 up to Melodic runs Python 2.7: no f-strings, annotations or math.isfinite."""
    tree = ast.parse(RELAY.read_text())
    nodes = list(ast.walk(tree))
    assert not [n for n in nodes if isinstance(n, ast.JoinedStr)]
    assert not [n for n in nodes if isinstance(n, ast.AnnAssign)]
    functions = [n for n in nodes if isinstance(n, ast.FunctionDef)]
    assert not [f for f in functions if f.returns or any(a.annotation for a in f.args.args)]
    assert not [n for n in nodes if isinstance(n, ast.Attribute) and n.attr == "isfinite"]
    imports = [n for n in nodes if isinstance(n, ast.ImportFrom) and n.module == "__future__"]
    assert not [a for n in imports for a in n.names if a.name == "annotations"]
