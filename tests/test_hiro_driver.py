"""The HIRO driver against a fake robot bridge that decodes with an independent decoder."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap_ros2._dynamic import generate_dynamic

from control.embedded import free_loopback_endpoint
from drivers.bus import BusConfig
from drivers.client import BusDriver
from drivers.errors import CommandRejected, DriverLost
from drivers.hiro import HiroConfig, HiroDriver
from drivers.limits import LARM_HOME, LARM_LIMITS
from drivers.protocol import JOINT_TRAJECTORY, decode_command, decode_hand, encode_state, typestore
from drivers.server import DriverServer

BODY = ["CHEST_JOINT0", "HEAD_JOINT0", "HEAD_JOINT1"] + [
    f"{arm}_JOINT{i}" for arm in ("RARM", "LARM") for i in range(6)
]
HOME = np.array(LARM_HOME)
UPPER = np.array([j.upper for j in LARM_LIMITS])


class FakeRobot:
    """hironx_ros_bridge behind a zenoh bridge: 15-joint states out, trajectories in."""

    def __init__(self, distro: str, users: Path | None = None) -> None:
        self.distro = distro
        self.endpoint = free_loopback_endpoint()
        conf = zenoh.Config()
        if users is not None:  # the bridge asks every link to log in
            conf.insert_json5(
                "transport/auth/usrpwd",
                json.dumps({"user": "bridge", "password": "b", "dictionary_file": str(users)}),
            )
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", f'["{self.endpoint}"]')
        self.session = zenoh.open(conf)
        self.q = np.zeros(15)
        self.q[9:] = HOME
        self.received: list = []
        self.hand: list[bytes] = []
        self.hand_sub = self.session.declare_subscriber(
            "lhand_controller/command", lambda s: self.hand.append(s.payload.to_bytes())
        )
        msgdef = typestore("jazzy").generate_msgdef(JOINT_TRAJECTORY, ros_version=2)[0]
        self._decode = generate_dynamic(JOINT_TRAJECTORY, msgdef)[JOINT_TRAJECTORY]
        self.sub = self.session.declare_subscriber("larm_controller/command", self._on_command)
        self.pub = self.session.declare_publisher("joint_states")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _on_command(self, sample: zenoh.Sample) -> None:
        raw = sample.payload.to_bytes()
        if self.distro == "noetic":
            m = decode_command(raw, "noetic")
            names, pos, tfs = list(m.names), list(m.position), m.time_from_start
        else:  # independent decoder: mcap-ros2-support
            m = self._decode(raw)
            p = m.points[0]
            names, pos = list(m.joint_names), list(p.positions)
            tfs = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
        self.received.append((names, np.array(pos), tfs))
        for n, v in zip(names, pos, strict=True):
            self.q[BODY.index(n)] = v

    def _publish(self) -> None:
        while not self._stop.is_set():
            self.pub.put(encode_state(BODY, self.q, np.zeros(15), time.time_ns(), self.distro))
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.session.close()


@pytest.fixture(params=["jazzy", "noetic"])
def robot(request):
    r = FakeRobot(request.param)
    yield r
    r.close()


def test_commands_reach_the_robot_in_hiro_order_and_units(robot) -> None:
    """Names in LARM order, radians as clamped, time_from_start = the step's duration."""
    with HiroDriver(HiroConfig(endpoint=robot.endpoint, distro=robot.distro)) as arm:
        np.testing.assert_allclose(arm.read_state(), HOME)
        target = HOME + np.array([0.05, -0.02, 0.03, 0.0, 0.01, -0.04])
        applied = arm.send_command(arm.joint_names, target, 0.08)
        deadline = time.monotonic() + 1.0
        while not robot.received and time.monotonic() < deadline:
            time.sleep(0.005)
    names, pos, tfs = robot.received[0]
    assert names == [j.name for j in LARM_LIMITS]
    np.testing.assert_allclose(pos, applied.position)
    np.testing.assert_allclose(pos, target)
    assert tfs == pytest.approx(0.08)


def test_hand_commands_reach_the_relay_as_gripper_commands_and_bad_ones_never_leave(
    robot,
) -> None:
    """Width in metres and effort in percent, in the bridge's serialisation; refused ones stay."""
    with HiroDriver(HiroConfig(endpoint=robot.endpoint, distro=robot.distro)) as arm:
        for width, effort in ((0.2, 50), (0.05, float("nan")), (-0.01, 50)):
            with pytest.raises(CommandRejected):
                arm.send_hand(width, effort)
        arm.send_hand(0.042, 60)
        deadline = time.monotonic() + 1.0
        while not robot.hand and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(0.1)
    assert len(robot.hand) == 1
    assert decode_hand(robot.hand[0], robot.distro) == pytest.approx((0.042, 60.0))


def test_the_driver_clamps_before_anything_leaves(robot) -> None:
    """A target past the limits reaches the robot only as far as limits and caps allow."""
    with HiroDriver(HiroConfig(endpoint=robot.endpoint, distro=robot.distro)) as arm:
        applied = arm.send_command(arm.joint_names, UPPER + 1.0, 0.08)
        deadline = time.monotonic() + 1.0
        while not robot.received and time.monotonic() < deadline:
            time.sleep(0.005)
    _, pos, _ = robot.received[0]
    assert applied.clipped and np.all(pos <= UPPER)
    steps = np.array([j.velocity for j in LARM_LIMITS]) * 0.08
    assert np.all(np.abs(pos - HOME) <= steps + 1e-12)


def test_a_robot_state_that_is_not_finite_is_never_taken(robot) -> None:
    """A NaN arm joint from the bridge: the state is dropped and named; commands stay bounded.

    The driver keeps the last good state until the timeout, then reports the robot lost with
    what was wrong; a state with NaN fingers only leaves the fingers unknown.
    """
    cfg = HiroConfig(endpoint=robot.endpoint, distro=robot.distro, state_timeout=0.3)
    with HiroDriver(cfg) as arm:
        good = arm.read_state()
        robot.q[10] = np.nan  # LARM_JOINT1
        time.sleep(0.1)
        np.testing.assert_allclose(arm.read_state(), good)  # the last good one, still fresh
        assert "non-finite left-arm positions" in arm.last_error
        time.sleep(0.4)
        with pytest.raises(DriverLost, match="non-finite left-arm positions"):
            arm.read_state()
        robot.q[10] = good[1]
        time.sleep(0.1)
        np.testing.assert_allclose(arm.read_state(), good)
        assert arm.last_error is None


def test_the_full_chain_controller_driver_robot() -> None:
    """BusDriver -> drivers serve (HIRO driver) -> bridge: the robot moves and reports back."""
    robot = FakeRobot("jazzy")
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    stop, ready = threading.Event(), threading.Event()
    try:
        with HiroDriver(HiroConfig(endpoint=robot.endpoint, distro="jazzy")) as arm:
            server = DriverServer(arm, cfg)
            t = threading.Thread(target=server.serve, args=(stop, ready), daemon=True)
            t.start()
            assert ready.wait(5)
            with BusDriver(cfg) as client:
                q = client.read_state()
                client.send_command(client.joint_names, q + 0.01, 0.08)
                deadline = time.monotonic() + 1.0
                while time.monotonic() < deadline and not np.allclose(
                    client.read_state(), q + 0.01, atol=1e-9
                ):
                    time.sleep(0.01)
                np.testing.assert_allclose(client.read_state(), q + 0.01, atol=1e-9)
            stop.set()
            t.join()
    finally:
        robot.close()


def test_no_bridge_is_a_clear_error() -> None:
    """Nobody at the endpoint: DriverLost naming it."""
    from drivers.errors import DriverLost

    with pytest.raises(DriverLost, match="127.0.0.1"):
        HiroDriver(HiroConfig(endpoint=free_loopback_endpoint())).connect()


def test_the_bridge_link_logs_in_and_a_wrong_password_is_refused(tmp_path: Path) -> None:
    """The robot link has the controller link's lease and login: credentials from the config."""
    users = tmp_path / "users.txt"
    users.write_text("hiro:h-secret\nbridge:b\n")
    robot = FakeRobot("noetic", users)
    try:
        good = HiroConfig(endpoint=robot.endpoint, user="hiro", password="h-secret")
        with HiroDriver(good) as arm:
            np.testing.assert_allclose(arm.read_state(), HOME)
        bad = good.model_copy(update={"password": "wrong"})
        with pytest.raises(DriverLost, match="no robot bridge"):
            HiroDriver(bad).connect()
    finally:
        robot.close()
