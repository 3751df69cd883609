"""``--connect`` to a driver in another process: the same session as embedded, checked."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from control.config import ServoConfig
from control.embedded import embedded_mock, free_loopback_endpoint
from control.policies import OraclePolicy
from control.session import match_robot, prepare_session
from drivers.bus import BusConfig
from drivers.client import BusDriver
from drivers.hiro import HiroConfig, HiroDriver
from drivers.server import DriverServer
from perception import load_scene, scene_from_dict
from twin.world import World

from .conftest import driver_process, run_control
from .test_grasp import BASE
from .test_hiro_driver import BODY, FakeRobot
from .test_pick import _cylinder_scene


def test_connected_servo_on_a_cylinder_keeps_the_start_yaw_and_converges(tmp_path: Path) -> None:
    """A driver started elsewhere at a random Range 1 pose, its yaw off the home yaw.

    The goal is re-aimed at the start's yaw (as embedded): the learned policy, which leaves a
    cylinder's yaw alone, converges.
    """
    scene = _cylinder_scene(tmp_path)
    world = World(load_scene(scene))
    kin = match_robot(world, _NoBody())
    rng = np.random.default_rng(7)
    q0, loop = prepare_session(world, kin, OraclePolicy, ServoConfig.for_policy("oracle"), rng)
    loop.close()
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    out = tmp_path / "run"
    with embedded_mock(q0, cfg):
        proc = run_control(
            "servo", "--driver", "mock", "--connect", cfg.endpoint,
            "--scene", str(scene), "--out", str(out), "--rerun", "off",
        )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in proc.stderr  # a Range 1 start is inside the networks' range
    summary = json.loads((out / "config.json").read_text())["result"]
    assert summary["status"] == "converged"


class _NoBody:
    def read_body(self) -> dict[str, float]:
        return {}


def test_driver_kind_must_match_the_connected_driver(tmp_path: Path) -> None:
    endpoint = free_loopback_endpoint()
    with driver_process(endpoint):
        proc = run_control("servo", "--driver", "hiro", "--connect", endpoint, "--rerun", "off")
    assert proc.returncode == 2
    assert f"--driver hiro, but the driver at {endpoint} drives a mock arm" in proc.stderr


def test_from_home_the_connected_servo_says_to_pick_instead(tmp_path: Path) -> None:
    endpoint = free_loopback_endpoint()
    with driver_process(endpoint):
        proc = run_control(
            "servo", "--driver", "mock", "--connect", endpoint, "--max-iterations", "2",
            "--out", str(tmp_path / "run"), "--rerun", "off",
        )  # fmt: skip
    assert "outside the networks' start range (Range 1): yaw" in proc.stderr
    assert "`control pick` approaches from anywhere" in proc.stderr


def test_the_robots_chest_and_right_arm_reach_the_twin() -> None:
    """HIRO's other joints come over the bus; the twin's robot and the arm's kinematics follow."""
    robot = FakeRobot("noetic")
    robot.q[BODY.index("CHEST_JOINT0")] = 0.2
    robot.q[BODY.index("RARM_JOINT0")] = -0.3
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    try:
        with HiroDriver(HiroConfig(endpoint=robot.endpoint, distro="noetic")) as arm:
            import threading

            stop, ready = threading.Event(), threading.Event()
            server = DriverServer(arm, cfg)
            thread = threading.Thread(target=server.serve, args=(stop, ready), daemon=True)
            thread.start()
            assert ready.wait(10)
            try:
                with BusDriver(cfg) as client:
                    assert client.kind == "hiro"
                    body = client.read_body()
                    assert math.isclose(body["CHEST_JOINT0"], 0.2)
                    assert math.isclose(body["RARM_JOINT0"], -0.3)
                    world = World(scene_from_dict(BASE))
                    home = world.camera_pose()
                    kin = match_robot(world, client)
            finally:
                stop.set()
                thread.join(5)
    finally:
        robot.close()
    chest = world.joint_names.index("CHEST_JOINT0")
    assert math.isclose(world.data.qpos[chest], 0.2)
    # the camera turns with the chest about the vertical through WAIST: 0.2 rad of yaw
    cam = kin.pose(world.arm_q)
    yaw = math.atan2(cam[1, 0], cam[0, 0]) - math.atan2(home[1, 0], home[0, 0])
    assert math.isclose(yaw, 0.2, abs_tol=1e-6)


def test_calibrate_hand_without_a_camera_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    endpoint = free_loopback_endpoint()
    out = tmp_path / "calibration.json"
    with driver_process(endpoint):
        proc = run_control(
            "calibrate-hand", "--connect", endpoint, "--driver", "mock", "--out", str(out)
        )
    assert proc.returncode == 2
    assert proc.stderr == "error: no RealSense camera connected\n"
    assert not out.exists()
