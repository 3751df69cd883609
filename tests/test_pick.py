"""The whole pick: the approach from home, and ``control pick`` end to end over zenoh."""

from __future__ import annotations

import csv
import itertools
import json
import time
from pathlib import Path

import numpy as np
import pytest

from control.approach import CLEARANCE, _segment_free, plan_approach, stream_approach
from control.config import ServoConfig
from control.embedded import free_loopback_endpoint
from control.policies import OraclePolicy
from control.session import prepare_session
from drivers.errors import DriverLost
from drivers.limits import LARM_HOME
from drivers.mock import MockDriver
from perception import scene_from_dict
from twin.goal import look_down_pose
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.random_scene import random_scene
from twin.world import World

from .conftest import ROOT, driver_process, run_control
from .test_grasp import BASE
from .test_telemetry import _chunks

CONFIG = ServoConfig.for_policy("oracle")


def _within_limits(kin: ArmKinematics, q) -> bool:
    return bool(np.all(np.asarray(q) >= kin.lower) and np.all(np.asarray(q) <= kin.upper))


def test_approach_from_home_reaches_the_servo_start_without_contact() -> None:
    """20 scenes of the evaluation protocol, from HIRO's home pose to the centre of Range 1.

    0 contacts, every joint within its limits at every measured state and command.
    """
    done = 0
    for i in itertools.count():
        if done == 20:
            break
        assert i < 40, "too few usable scenes"
        rng = np.random.default_rng([0, i])
        world = World(random_scene(rng))
        kin = ArmKinematics(locked=world.data.qpos.copy())
        try:
            q_start, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
        except Exception:  # the protocol redraws scenes without a usable start
            continue
        loop.close()
        path = plan_approach(world, kin, np.array(LARM_HOME), q_start)
        with MockDriver(LARM_HOME) as arm:
            ticks = stream_approach(arm, world, kin, path, CONFIG)  # raises on any contact
            assert np.abs(arm.read_state() - q_start).max() < 1e-3
        for t in ticks:
            assert _within_limits(kin, t.q) and _within_limits(kin, t.command)
            world.set_arm(np.array(t.q))
            assert not world.robot_contacts()
        done += 1


def _closest(world: World, path: list[np.ndarray], geom: int) -> float:
    """Least distance [m] from the robot's collision geoms to ``geom`` along ``path``."""
    import mujoco

    m = world.model
    robot = [g for g in world.robot_geoms if m.geom_contype[g] or m.geom_conaffinity[g]]
    least = np.inf
    for a, b in itertools.pairwise(path):
        for t in np.linspace(0.0, 1.0, 60):
            world.set_arm(a + t * (b - a))
            for g in robot:
                least = min(least, mujoco.mj_geomDistance(m, world.data, g, geom, 0.05, None))
    return least


def _walled() -> World:
    """The target away at (0.45, 0.30), a 10 x 1 x 10 cm wall beside the hand at home."""
    d = json.loads(json.dumps(BASE))
    d["objects"][0]["position"][:2] = [0.45, 0.30]
    wall = {"id": "wall", "kind": "box", "role": "obstacle", "size": [0.10, 0.01, 0.10]}
    d["objects"].append({**wall, "position": [0.33, 0.105, -0.07], "quaternion": [1, 0, 0, 0]})
    return World(scene_from_dict(d))


def test_the_padded_twin_touches_within_its_margin() -> None:
    """The wall beside the hanging arm: a contact in the twin padded past MuJoCo's gap only."""
    world = _walled()
    gap = _closest(world, [world.arm_q, world.arm_q], world.object_geoms["wall"])
    assert 0 < gap < 0.05 and not world.robot_contacts()
    with world.padded(gap + 0.002):
        assert any(other == "wall" for _, other, _ in world.robot_contacts())
    with world.padded(gap - 0.002):
        assert not world.robot_contacts()
    assert not world.robot_contacts()  # restored


def test_a_blocked_straight_line_is_planned_around() -> None:
    """A wall beside the hand at home: the straight joint line hits it, RRTConnect goes round."""
    world = _walled()
    kin = ArmKinematics(locked=world.data.qpos.copy())
    home = np.array(LARM_HOME)
    q_to = solve_ik(kin, look_down_pose(np.array([0.33, 0.05, 0.0]), 0.0), seeds=[home]).q
    assert not _segment_free(world, home, q_to)
    path = plan_approach(world, kin, home, q_to)
    assert len(path) > 2
    assert all(_segment_free(world, a, b) for a, b in itertools.pairwise(path))
    # MuJoCo's distance from the arm to the wall along the path: it keeps CLEARANCE
    assert _closest(world, path, world.object_geoms["wall"]) >= CLEARANCE - 1e-4
    with MockDriver(LARM_HOME) as arm:
        stream_approach(arm, world, kin, path, CONFIG)
        assert np.abs(arm.read_state() - q_to).max() < 1e-3


def _cylinder_scene(tmp_path: Path) -> Path:
    d = json.loads(json.dumps(BASE))
    t = d["objects"][0]
    del t["size"]
    t.update(kind="cylinder", radius=0.025, height=0.05)
    t["position"][2] = d["table"]["height"] + 0.025
    path = tmp_path / "cylinder.json"
    path.write_text(json.dumps(d))
    return path


def _check_pick(proc, out: Path) -> None:
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads((out / "pick.json").read_text())
    assert result["status"] == "grasped"
    assert result["verdict"]["rise_mm"] >= 45 and result["verdict"]["slip_mm"] < 5
    assert result["robot_seconds"] < 15
    # over the bus every commanded step is waited for, so the wall clock is never shorter
    assert result["wall_seconds"] >= result["robot_seconds"]
    rows = list(csv.DictReader((out / "ticks.csv").open()))
    order = [p for p, _ in itertools.groupby(r["phase"] for r in rows)]
    # the mock's fingers opened during the approach: no preshape to wait for
    assert order == ["approach", "servo", "descend", "close", "lift", "hold"]
    for line in (
        "approach:",
        "servo: converged",
        "preshape: none, the fingers are at the pre-grasp width already",
        "descend:",
        "close:",
        "lift:",
        "hold:",
    ):
        assert line in proc.stdout
    first = [float(rows[0][f"q_LARM_JOINT{i}"]) for i in range(6)]
    np.testing.assert_allclose(first, LARM_HOME, atol=1e-6)  # it starts at HIRO's home pose
    # the driver reported every command (the keep-alive's repeats too) as applied, as sent
    account = result["commands"]
    assert account["sent"] == account["reported"] == account["outcomes"]["applied"]
    assert account["sent"] >= len(rows)
    reports = {int(r["sequence"]): r for r in csv.DictReader((out / "commands.csv").open())}
    for row in rows:
        report = reports[int(row["sequence"])]
        assert [report[f"applied_LARM_JOINT{i}"] for i in range(6)] == [
            row[f"sent_LARM_JOINT{i}"] for i in range(6)
        ]


def test_pick_with_the_embedded_mock_lifts_the_box(tmp_path: Path) -> None:
    """And pick.rrd holds every phase: a phase entry and the fingers' pose per streamed step."""
    out = tmp_path / "pick"
    _check_pick(run_control("pick", "--driver", "mock", "--out", str(out)), out)
    rows = list(csv.DictReader((out / "ticks.csv").open()))
    chunks = _chunks(out / "pick.rrd")
    logged = sum(c.num_rows for c in chunks["/control/phase"])
    assert logged == sum(r["phase"] != "servo" for r in rows)
    assert any(path.endswith("LHAND_JOINT0_Link") for path in chunks)


@pytest.mark.slow  # `make test-all`: the cylinder pick below runs against a separate driver too
def test_pick_connected_to_a_separate_driver_lifts_the_box(tmp_path: Path) -> None:
    endpoint = free_loopback_endpoint()
    out = tmp_path / "pick"
    with driver_process(endpoint):
        proc = run_control(
            "pick", "--driver", "mock", "--connect", endpoint, "--out", str(out), "--rerun", "off"
        )
    _check_pick(proc, out)


@pytest.mark.slow  # `make test-all`; the cylinder's grasp physics is tested fast in test_grasp
@pytest.mark.parametrize("connect", [False, True])
def test_pick_lifts_a_cylinder(tmp_path: Path, connect: bool) -> None:
    """A cylinder target, embedded and against a separate driver."""
    scene, out = _cylinder_scene(tmp_path), tmp_path / "pick"
    args = ["pick", "--driver", "mock", "--scene", str(scene), "--out", str(out), "--rerun", "off"]
    if not connect:
        _check_pick(run_control(*args), out)
        return
    endpoint = free_loopback_endpoint()
    with driver_process(endpoint):
        _check_pick(run_control(*args, "--connect", endpoint), out)


def test_pick_with_a_bad_scene_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "scene.json"
    bad.write_text("{}")
    proc = run_control("pick", "--driver", "mock", "--scene", str(bad), "--rerun", "off")
    assert proc.returncode == 2
    assert proc.stderr.startswith("error:") and "scene.json" in proc.stderr


def test_only_the_fingers_on_the_target_are_an_expected_contact() -> None:
    """The pick stops on any other contact than the pinch.

    At the goal there is none; the hand lowered into the target touches it with its palm.
    """
    from control.pick import _unexpected_contact

    from .test_grasp import at_goal, target_scene

    world, kin, q = at_goal(target_scene("box", 0.045, 0.1, 0.04))
    world.set_arm(q)
    assert _unexpected_contact(world) == ""
    low = kin.pose(q)
    low[2, 3] -= 0.075
    world.set_arm(solve_ik(kin, low, seeds=[q]).q)
    assert "touches target" in _unexpected_contact(world)
    assert not _unexpected_contact(world).startswith("lhand")


class _StopsWhileClosing(MockDriver):
    """The mock arm, with ``error`` raised at its third state read after the hand closed."""

    def __init__(self, q, error: BaseException) -> None:
        super().__init__(q)
        self.error, self.closed_reads, self.holds = error, -1, 0

    def send_hand(self, width: float, effort: float):
        if effort < 100 and self.closed_reads < 0:
            self.closed_reads = 0
        return super().send_hand(width, effort)

    def read_state(self):
        if self.closed_reads >= 0:
            self.closed_reads += 1
            if self.closed_reads == 3:
                raise self.error
        return super().read_state()

    def hold(self) -> None:
        self.holds += 1
        super().hold()


@pytest.mark.parametrize("error", [KeyboardInterrupt(), DriverLost("the bridge went away")])
def test_a_pick_stopped_while_closing_keeps_every_step_so_far(error: BaseException) -> None:
    """Ctrl-C holds the arm and raises the pick so far; a lost driver returns it, servo kept."""
    from control.pick import run_pick
    from control.servo import Interrupted

    world = World(scene_from_dict(BASE))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    q0, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
    try:
        with _StopsWhileClosing(np.array(LARM_HOME), error) as arm:
            if isinstance(error, KeyboardInterrupt):
                with pytest.raises(Interrupted) as stop:
                    run_pick(world, kin, loop, q0, arm, CONFIG)
                result = stop.value.result
            else:
                result = run_pick(world, kin, loop, q0, arm, CONFIG)
    finally:
        loop.close()
    order = [p for p, _ in itertools.groupby(p for p, _ in result.phases)]
    assert order == ["approach", "servo", "descend", "close"]
    assert result.servo is not None and result.servo.status == "converged"
    assert result.robot_seconds == pytest.approx(len(result.phases) * CONFIG.period)
    if isinstance(error, KeyboardInterrupt):
        assert result.status == "interrupted" and arm.holds == 1
        assert result.reason.startswith("stopped by the user during the close; the arm was told")
    else:
        assert result.status == "driver-lost" and result.reason == "the bridge went away"


@pytest.mark.parametrize(("width", "held"), [(0.100, False), (0.0, False), (0.045, True)])
def test_a_hand_resting_between_its_stops_is_not_opened(width: float, held: bool) -> None:
    """Fingers at 45 mm may hold something: the pick sends nothing, unless told to open.

    Open (at the open stop) or closed on nothing (at the closed stop), the pick goes on.
    """
    from control.pick import held_width, run_pick

    class NoFingers(MockDriver):
        def read_hand(self) -> None:  # a driver that reports no finger joints: nothing known
            return None

    with MockDriver(LARM_HOME, hand=width) as arm, NoFingers(LARM_HOME, hand=width) as blind:
        assert (held_width(arm) is not None) == held
        assert held_width(blind) is None
    if not held:
        return
    world = World(scene_from_dict(BASE))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    q0, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
    try:
        with MockDriver(LARM_HOME, hand=width) as arm:
            result = run_pick(world, kin, loop, q0, arm, CONFIG)
            assert result.status == "hand-occupied" and result.phases == []
            assert result.reason.startswith("the fingers rest at 45 mm")
            assert arm.hand_command.width == width  # nothing was sent
            np.testing.assert_array_equal(arm.read_state(), LARM_HOME)
            result = run_pick(world, kin, loop, q0, arm, CONFIG, open_hand=True)
    finally:
        loop.close()
    assert result.status == "grasped", result.reason


def test_pick_against_a_hand_left_holding_sends_nothing(tmp_path: Path) -> None:
    """Over the bus: a controller left the fingers at 45 mm; `control pick` stops, exit 1."""
    from drivers.bus import bus_config
    from drivers.client import BusDriver
    from drivers.hand import proximal_angle

    endpoint, out, angle = free_loopback_endpoint(), tmp_path / "pick", proximal_angle(0.045)
    with driver_process(endpoint):
        with BusDriver(bus_config(endpoint=endpoint)) as before:
            before.send_hand(0.045, 50.0)
            while (fingers := before.read_hand()) is None or abs(fingers[0] - angle) > 1e-4:
                before.advance(0.05)
            q = before.read_state()
        proc = run_control("pick", "--connect", endpoint, "--out", str(out), "--rerun", "off")
        with BusDriver(bus_config(endpoint=endpoint)) as after:
            np.testing.assert_array_equal(after.read_state(), q)  # the arm was not moved
            assert abs(after.read_hand()[0] - angle) < 1e-4  # nor the hand opened
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert proc.stderr.startswith("error: the fingers rest at 45 mm")
    assert "--open-hand" in proc.stderr
    assert json.loads((out / "pick.json").read_text())["status"] == "hand-occupied"


@pytest.mark.parametrize("signals", [1, 2])
def test_sigterm_during_the_servo_exits_130_with_the_run_written(tmp_path: Path, signals) -> None:
    """``control pick`` stopped as a supervisor stops it: one line, exit 130, every step kept.

    A second SIGTERM right after the first (a supervisor repeating itself) is said and ignored:
    the run folder is still written.
    """
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "pick"
    proc = subprocess.Popen(
        [sys.executable, "-m", "control.cli", "pick", "--out", str(out), "--rerun", "off"],
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    printed = []
    for line in proc.stdout:
        printed.append(line)
        if line.startswith("servo   1 "):
            proc.send_signal(signal.SIGTERM)
            if signals == 2:
                time.sleep(0.02)
                proc.send_signal(signal.SIGTERM)
            break
    stdout, stderr = proc.communicate(timeout=60)
    printed += stdout.splitlines(keepends=True)
    assert proc.returncode == 130, stderr
    lines = [ln for ln in stderr.strip().splitlines() if not ln.startswith("stopping: ")]
    assert lines[0].startswith("error: stopped by the user at servo iteration ")
    assert len(lines) == 1, stderr
    assert json.loads((out / "pick.json").read_text())["status"] == "interrupted"
    rows = list(csv.DictReader((out / "ticks.csv").open()))
    assert [p for p, _ in itertools.groupby(r["phase"] for r in rows)] == ["approach", "servo"]
    servo_lines = sum(line.startswith("servo ") and "error" in line for line in printed)
    # a row is written before its line is printed: the signal may fall between the two
    assert servo_lines <= sum(r["phase"] == "servo" for r in rows) <= servo_lines + 1


def test_the_arm_waits_for_the_preshape_only_while_the_fingers_are_not_there() -> None:
    """The arm holds PRESHAPE_SECONDS (0.4 s) only for fingers short of the width or unknown.

    Open since the start, the usual grasp's fingers need no preshape.
    """
    from control.grasp import PRESHAPE_SECONDS
    from control.pick import at_width, run_pick
    from drivers.hand import HAND_OPEN

    class NoFingers(MockDriver):  # a driver that reports no finger joints
        def read_hand(self) -> None:
            return None

    with MockDriver(LARM_HOME) as open_, MockDriver(LARM_HOME, hand=0.06) as mid:
        assert at_width(open_, HAND_OPEN)  # 100 mm asked, the open stop (93.9 mm) reached
        assert not at_width(open_, 0.084) and not at_width(mid, HAND_OPEN)
        assert at_width(mid, 0.062) and not at_width(mid, 0.064)  # within 3 mm
    waits = {}
    for name, arm in (("open", MockDriver(LARM_HOME)), ("unknown", NoFingers(LARM_HOME))):
        world = World(scene_from_dict(BASE))  # each its own twin: a pick leaves the hand closed
        kin = ArmKinematics(locked=world.data.qpos.copy())
        q0, loop = prepare_session(world, kin, OraclePolicy, CONFIG, None)
        try:
            with arm:
                result = run_pick(world, kin, loop, q0, arm, CONFIG)
        finally:
            loop.close()
        assert result.status == "grasped", result.reason
        waits[name] = sum(phase == "preshape" for phase, _ in result.phases)
    assert waits == {"open": 0, "unknown": round(PRESHAPE_SECONDS / CONFIG.period)}


def test_a_pick_whose_arm_starts_in_contact_is_an_approach_contact() -> None:
    """A pillar around the hand at home: approach-contact, not a blocked plan; nothing sent.

    The evaluation counts approach collisions by this status, not by the reason's words.
    """
    from control.pick import PickStatus, run_pick

    world = World(scene_from_dict(BASE))
    world.set_arm(np.array(LARM_HOME))
    hand = world.camera_pose()[:3, 3]
    d = json.loads(json.dumps(BASE))
    d["objects"][0]["position"][:2] = [0.5, -0.05]  # the target away from under the hand
    top = d["table"]["height"]
    height = hand[2] - top + 0.03  # a pillar from the table to just above the wrist camera
    d["objects"].append(
        {
            "id": "block",
            "kind": "box",
            "role": "obstacle",
            "size": [0.12, 0.12, height],
            "position": [hand[0], hand[1], top + height / 2],
            "quaternion": [1, 0, 0, 0],
        }
    )
    world = World(scene_from_dict(d))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    q0, loop = prepare_session(World(scene_from_dict(BASE)), kin, OraclePolicy, CONFIG, None)
    try:
        with MockDriver(LARM_HOME) as arm:
            result = run_pick(world, kin, loop, q0, arm, CONFIG)
    finally:
        loop.close()
    assert result.status == PickStatus.approach_contact, result.reason
    assert "touches" in result.reason and result.phases == []


def _tall_scene(tmp_path: Path, kind: str, height: float) -> Path:
    """The target alone, ``height`` tall, where HIRO's hanging arm does not touch it."""
    d = json.loads((ROOT / "twin" / "scenes" / "target_only.json").read_text())
    t = d["objects"][0]
    if kind == "cylinder":
        t.pop("size")
        t.update(kind="cylinder", radius=0.033, height=height)
    else:
        t["size"] = [0.05, 0.1, height]
    t["position"] = [0.40, 0.05, d["table"]["height"] + height / 2]
    path = tmp_path / f"{kind}.json"
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize(
    ("kind", "height"),
    [("box", 0.20), pytest.param("cylinder", 0.25, marks=pytest.mark.slow)],
    ids=["200 mm box", "250 mm bottle"],
)
def test_a_tall_target_is_approached_from_above_its_top_and_picked(
    tmp_path: Path, kind: str, height: float
) -> None:
    """80 mm above the centre is inside a 200 mm box: the goal is 50 mm above the top instead.

    Pinocchio's pose of the goal's joints puts the camera there, looking down; the learned
    servo converges to it from home and the twin's physics lifts the target 45 mm.
    """
    from perception import load_scene
    from twin.goal import TOP_CLEARANCE, goal_pose
    from twin.kinematics import ArmKinematics
    from twin.world import World

    scene_path = _tall_scene(tmp_path, kind, height)
    world, kin = World(load_scene(scene_path)), ArmKinematics()
    goal = goal_pose(world, kin)
    top = world.scene.target.position[2] + height / 2
    pose = kin.pose(goal.q)
    assert pose[2, 3] == pytest.approx(top + TOP_CLEARANCE, abs=1e-4)
    np.testing.assert_allclose(pose[:3, 2], (0.0, 0.0, 1.0), atol=1e-4)  # looking down
    out = tmp_path / "pick"
    proc = run_control(
        "pick", "--scene", str(scene_path), "--out", str(out), "--rerun", "off", timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads((out / "pick.json").read_text())
    assert result["status"] == "grasped" and result["verdict"]["rise_mm"] >= 45
    assert "servo: converged" in proc.stdout
