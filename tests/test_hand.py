"""HIRO's hand: the model's fingers, the width map, the checks and the hand command on the bus."""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pytest

from control.embedded import embedded_mock, free_loopback_endpoint
from drivers import hand
from drivers.bus import BusConfig, open_session
from drivers.client import BusDriver
from drivers.errors import CommandRejected
from drivers.limits import LARM_HOME
from drivers.mock import MockDriver
from drivers.protocol import Attachment, encode_hand
from twin.robot import ROBOT_XML, joint_table


@pytest.fixture(scope="module")
def robot() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(ROBOT_XML))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    return model, data


def test_finger_kinematics_are_hiros(robot) -> None:
    """Joint origins, link lengths, pad thickness and ranges of the model equal the hand's facts."""
    model, _ = robot
    for proximal, distal, side in (
        ("LHAND_JOINT0", "LHAND_JOINT1", -1),
        ("LHAND_JOINT2", "LHAND_JOINT3", 1),
    ):
        np.testing.assert_allclose(
            model.body(f"{proximal}_Link").pos, (-0.0299, side * hand.FINGER_OFFSET, 0), atol=1e-9
        )
        np.testing.assert_allclose(
            model.body(f"{distal}_Link").pos, (-hand.PROXIMAL, 0, 0), atol=1e-9
        )
        assert model.geom(f"lhand{distal[-1]}_collision").size[1] * 2 == pytest.approx(hand.DISTAL)
        assert model.geom(f"lhand{distal[-1]}_collision").size[0] == pytest.approx(hand.PAD)
        for j in (proximal, distal):
            np.testing.assert_allclose(model.joint(j).range, (-hand.JOINT_RANGE, hand.JOINT_RANGE))
    assert hand.PROXIMAL == 0.0419 and hand.DISTAL == 0.019
    assert hand.WIDTH_RANGE == (0.0, 0.1158) and hand.HAND_OPEN == 0.1
    np.testing.assert_allclose(np.array(hand.STROKE) * 1000, (10.1, 93.9), atol=0.05)


def test_home_keyframe_holds_the_drivers_home_and_an_open_hand() -> None:
    """The driver's own home pose and HandOpen are the twin's home keyframe."""
    t = joint_table()
    np.testing.assert_allclose(
        t.home[t.index(tuple(f"LARM_JOINT{i}" for i in range(6)))], LARM_HOME
    )
    np.testing.assert_allclose(
        t.home[t.index(hand.HAND_JOINTS)], hand.finger_angles(hand.HAND_OPEN)
    )


@pytest.mark.parametrize("width_mm", [10.2, 20.0, 35.0, 50.0, 60.0, 75.0, 93.8])
def test_width_map_round_trips_and_is_the_models_pad_gap(robot, width_mm) -> None:
    """Width -> angles -> width within 0.1 mm, and the twin's pads stand that far apart."""
    model, data = robot
    w = width_mm / 1000
    angles = hand.finger_angles(w)
    assert hand.width_of(angles[0]) == pytest.approx(w, abs=1e-4)
    t = joint_table()
    q = data.qpos.copy()
    data.qpos[t.index(hand.HAND_JOINTS)] = angles
    mujoco.mj_forward(model, data)
    gap = mujoco.mj_geomDistance(
        model, data, model.geom("lhand1_collision").id, model.geom("lhand3_collision").id, 0.2, None
    )
    data.qpos[:] = q
    assert gap == pytest.approx(w, abs=1e-4)


def test_widths_outside_the_stroke_drive_the_fingers_to_their_stops() -> None:
    assert hand.proximal_angle(0.0) == pytest.approx(-hand.JOINT_RANGE)
    assert hand.proximal_angle(0.1158) == pytest.approx(hand.JOINT_RANGE)


@pytest.mark.parametrize(
    ("width", "effort", "field"),
    [
        (-0.001, 50, "width"),
        (0.1159, 50, "width"),
        (math.nan, 50, "width"),
        (0.05, 0.5, "effort"),
        (0.05, 101, "effort"),
        (0.05, math.nan, "effort"),
    ],
)
def test_bad_hand_commands_are_refused_before_anything_moves(width, effort, field) -> None:
    with MockDriver(LARM_HOME) as arm:
        before = arm.read_hand()
        with pytest.raises(CommandRejected, match=f"hand {field}"):
            arm.send_hand(width, effort)
        arm.advance(0.5)
        np.testing.assert_array_equal(arm.read_hand(), before)


def test_mock_fingers_lag_at_their_speed_and_settle_on_the_width() -> None:
    with MockDriver(LARM_HOME) as arm:
        arm.send_hand(0.040, 60)
        arm.advance(0.05)
        moved = hand.JOINT_RANGE - arm.read_hand()[0]
        assert 0 < moved <= hand.FINGER_VELOCITY * 0.05 + 1e-9
        arm.advance(1.0)
        assert hand.width_of(arm.read_hand()[0]) == pytest.approx(0.040, abs=1e-4)
        np.testing.assert_allclose(arm.read_hand()[[1, 2]], -arm.read_hand()[0])


def wait_for(predicate, timeout: float = 3.0) -> None:
    start = time.monotonic()
    while not predicate():
        assert time.monotonic() - start < timeout, "timed out"
        time.sleep(0.005)


def test_hand_command_over_the_bus_moves_the_fingers_and_bad_ones_are_dropped() -> None:
    """A good width reaches the mock's fingers and comes back in joint_states.

    Out of range, stale and malformed ones are counted and leave the fingers where they are.
    """
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    with embedded_mock(LARM_HOME, cfg) as server, BusDriver(cfg) as client:
        wait_for(lambda: client.read_hand() is not None)
        np.testing.assert_allclose(client.read_hand(), hand.finger_angles(hand.HAND_OPEN))
        client.send_hand(0.050, 40)
        wait_for(lambda: abs(hand.width_of(client.read_hand()[0]) - 0.050) < 1e-7)
        assert server.driver.hand_command == (0.050, 40.0)
        settled = client.read_hand()
        session = open_session(cfg, listen=False)
        pub = session.declare_publisher(cfg.hand_key)
        gid = client.hand_gid  # a publisher with the controller's GID: checked as its own
        pub.put(encode_hand(0.2, 40), attachment=Attachment(10, time.time_ns(), gid).pack())
        pub.put(
            encode_hand(0.02, 40), attachment=Attachment(11, time.time_ns() - 10**9, gid).pack()
        )
        pub.put(b"\x00\x01", attachment=Attachment(12, time.time_ns(), gid).pack())
        pub.put(encode_hand(0.02, math.nan), attachment=Attachment(13, time.time_ns(), gid).pack())
        pub.put(encode_hand(0.02, 40), attachment=Attachment(14, time.time_ns(), b"h" * 16).pack())
        wait_for(lambda: sum(v for k, v in server.stats.items() if k.startswith("hand-")) >= 6)
        time.sleep(0.2)
        session.close()
        assert server.stats["hand-rejected"] == 2
        assert server.stats["hand-stale"] == 1
        assert server.stats["hand-malformed"] == 1
        assert server.stats["hand-applied"] == 1
        assert server.stats["hand-not-holder"] == 1
        np.testing.assert_allclose(client.read_hand(), settled, atol=1e-6)
