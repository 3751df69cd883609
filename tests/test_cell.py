"""The simulated cell: its fingers stop on what is there, and the stack is judged by its world."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from cell.driver import CellDriver
from cell.world import WorldSpec
from control.embedded import free_loopback_endpoint
from control.grasp import plan_grasp
from control.pick import SLIP_GAP, felt
from drivers.hand import STROKE, width_of
from drivers.limits import LARM_HOME
from drivers.mock import MockDriver
from perception import scene_from_dict
from twin.examples import EXAMPLE_SCENE
from twin.goal import goal_pose
from twin.kinematics import ArmKinematics
from twin.world import World

from .conftest import ROOT, run_control

BOX = {"id": "target", "shape": "box", "size": [0.04, 0.08, 0.05], "position": [0.40, 0.10]}


def _scene() -> dict:
    """The twin's scene of BOX: the stack's belief, written apart from the world."""
    d = json.loads(EXAMPLE_SCENE.read_text())
    d["objects"] = [d["objects"][0]]
    d["objects"][0].update(size=[0.04, 0.08, 0.05], position=[0.40, 0.10, -0.095])
    d["objects"][0]["quaternion"] = [1.0, 0.0, 0.0, 0.0]
    return d


def _grasp(objects: list[dict]) -> tuple[CellDriver, list[np.ndarray]]:
    """The cell's arm at the bottom of the twin's planned grasp of BOX, the hand still open."""
    world, kin = World(scene_from_dict(_scene())), ArmKinematics()
    goal = goal_pose(world, kin)
    plan = plan_grasp(world, kin, goal.q)
    arm = CellDriver(WorldSpec.model_validate({"objects": objects}))
    arm.connect()
    home = np.array(LARM_HOME)
    for q in [home + (goal.q - home) * k / 60 for k in range(61)] + plan.descend:
        arm.send_command(arm.joint_names, q, 0.08)
        arm.advance(0.08)
    arm.advance(0.3)
    return arm, plan.lift


def _close(arm: CellDriver) -> float:
    arm.send_hand(0.0, 60.0)
    arm.advance(0.8)
    return width_of(float(arm.read_hand()[0]))


def test_the_fingers_stop_on_a_40_mm_box_and_close_to_their_stop_without_it() -> None:
    """40 +- 2 mm on the box (the world's physics, not the twin's); 10.1 mm on nothing."""
    arm, _ = _grasp([BOX])
    gap = _close(arm)
    assert gap == pytest.approx(0.040, abs=0.002)
    assert felt(arm) == ("sensed", pytest.approx(gap))
    empty, _ = _grasp([])
    closed = _close(empty)
    assert closed == pytest.approx(STROKE[0], abs=0.001)
    assert felt(empty)[0] == "missed"


def test_the_world_counts_what_the_robot_touches_but_the_target() -> None:
    """The same close on the box: no collision when it is the target, many when it is not."""
    for oid, hits in (("target", False), ("other", True)):
        arm, _ = _grasp([{**BOX, "id": oid}])
        _close(arm)
        collisions = arm.truth()["collisions"]
        assert (collisions["steps"] > 0) == hits, collisions
        if hits:
            assert collisions["worst_mm"] > 0 and all("on other" in p for p in collisions["pairs"])


def test_a_mock_hand_is_unsensed_whatever_it_reports() -> None:
    """The mock's fingers close to their stop through anything: no verdict from them."""
    with MockDriver(LARM_HOME, hand=STROKE[0]) as mock:
        assert felt(mock)[0] == "unsensed"


@pytest.mark.parametrize(("friction", "slips"), [(1.0, False), (0.05, True)])
def test_a_slipping_object_closes_the_gap_past_the_slip_tolerance(
    friction: float, slips: bool
) -> None:
    """Lifted 50 mm and held 1 s, a 0.5 kg box: dry, it rises with the hand.

    The pads sink into the dry box by less than SLIP_GAP; at friction 0.05 it slides out,
    and the gap closes past it.
    """
    arm, lift = _grasp([{**BOX, "friction": friction, "mass": 0.5}])
    closed = _close(arm)
    start = arm.cell.pose("target")[2]
    for q in lift:
        arm.send_command(arm.joint_names, q, 0.08)
        arm.advance(0.08)
    arm.advance(1.0)
    narrowed = closed - width_of(float(arm.read_hand()[0]))
    rose = arm.cell.pose("target")[2] - start
    assert (narrowed > SLIP_GAP) == slips, narrowed
    assert (rose < 0.045) == slips, rose


@contextmanager
def _cell(world: dict, tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """`cell serve` as its own process, yielded with its endpoint and report once it listens."""
    path, report = tmp_path / "world.json", tmp_path / "truth.json"
    path.write_text(json.dumps(world))
    endpoint = free_loopback_endpoint()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--world", str(path), "--endpoint",
         endpoint, "--report", str(report)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert "listening" in proc.stdout.readline()
        yield endpoint, report
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)


@pytest.mark.parametrize("there", [True, False], ids=["box there", "box gone"])
def test_a_pick_over_the_bus_is_judged_by_the_cells_world(tmp_path: Path, there: bool) -> None:
    """`control pick --driver sim --connect` against `cell serve`: the world says what happened.

    With the box there the fingers hold it at its width and the world's box rose with the
    hand (the cell's report); with the world empty where the twin believes the box stands,
    the fingers close to their stop: exit 1, missed, and the arm held there.
    """
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(_scene()))
    world = {"objects": [BOX] if there else []}
    out = tmp_path / "pick"
    with _cell(world, tmp_path) as (endpoint, report):
        proc = run_control(
            "pick", "--driver", "sim", "--connect", endpoint, "--scene", str(scene),
            "--out", str(out), "--rerun", "off", timeout=300,
        )  # fmt: skip
    result = json.loads((out / "pick.json").read_text())
    if there:
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert result["status"] == "grasped"
        held = float(result["reason"].split("the fingers hold it at ")[1].split(" mm")[0])
        assert held == pytest.approx(40.0, abs=2.0)
        truth = json.loads(report.read_text())["objects"]["target"]
        assert truth["rose_mm"] >= 45
    else:
        assert proc.returncode == 1, proc.stdout + proc.stderr
        assert result["status"] == "missed"
        assert "closed to 10.1 mm, their stop" in result["reason"]
        assert "lift" not in proc.stdout


def test_the_cells_camera_depth_noise_at_0_7_m_follows_the_d400_model() -> None:
    """Straight down at the bare table from 0.7 m, clear of the arms.

    The RMS error over a 100 x 100 px patch is z^2 s / (f B) with s = 0.08 px, B = 50 mm,
    within 20 %.
    """
    from cell.camera import Noise, View, focal, look_at, sensor_depth
    from cell.world import Cell

    cell = Cell(WorldSpec())
    view = View(cell.spec, look_at((0.55, -0.20, 0.58), (0.5505, -0.20, -0.12)), 640, 480)
    _, depth = view.render(cell.data.qpos)
    view.close()
    f = focal(480)
    patch = np.s_[190:290, 270:370]
    true = depth[patch].astype(float)
    assert np.ptp(true) < 0.01 and abs(np.median(true) - 0.70) < 0.005
    got = sensor_depth(depth, f, np.random.default_rng(3), Noise())[patch].astype(float) / 1000
    rms = float(np.sqrt(np.mean((got - true) ** 2)))
    model = 0.70**2 * 0.08 / (f * 0.05)
    assert rms == pytest.approx(model, rel=0.2), (rms, model)


def _run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True
    )


def test_a_scripted_world_is_calibrated_perceived_and_picked(tmp_path: Path) -> None:
    """Two touching boxes, a mug, the white target and a ChArUco board, seen by `cell snapshot`.

    The stack is not told the camera's pose: `twin calibrate` finds it from the board within
    2 mm / 0.2 deg of the world's; `twin capture --calibration` then finds four primitives, the
    target within 3 mm of where the world has it and the mug as a 40 mm cylinder; `control
    pick --driver sim` against `cell serve` of the same world grasps it, and the world's report
    says the target rose with the hand while nothing else moved.
    """
    from cell.camera import look_at
    from cell.world import CameraPlacement
    from perception.calibration import load_calibration
    from perception.charuco import pose_error

    world = {
        "board": {"origin": [0.22, 0.45], "yaw_deg": 0},
        "objects": [
            {**BOX, "position": [0.40, 0.10], "yaw_deg": 15, "rgba": [0.95, 0.95, 0.95, 1]},
            {"id": "left", "shape": "box", "size": [0.05, 0.06, 0.04], "position": [0.50, -0.16]},
            {"id": "right", "shape": "box", "size": [0.05, 0.05, 0.07], "position": [0.50, -0.105]},
            {
                "id": "mug",
                "shape": "mug",
                "radius": 0.04,
                "height": 0.09,
                "position": [0.36, -0.15],
            },
        ],
    }
    path = tmp_path / "world.json"
    path.write_text(json.dumps(world))
    frame, cap, cal = tmp_path / "frame", tmp_path / "cap", tmp_path / "calibration.json"
    snap = _run("cell.cli", "snapshot", "--world", str(path), "--out", str(frame))
    assert snap.returncode == 0, snap.stderr
    assert "T_world_camera" not in json.loads((frame / "camera.json").read_text())
    proc = _run("twin.cli", "calibrate", "--rgbd", str(frame), "--board-origin", "0.22,0.45,0",
                "--out", str(cal))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    truth = look_at(CameraPlacement().position, CameraPlacement().look_at)
    truth[:3, 1:3] *= -1  # OpenCV axes
    mm, deg = pose_error(truth, load_calibration(cal).world_T_camera)
    assert mm < 2.0 and deg < 0.2, (mm, deg)
    proc = _run("twin.cli", "capture", "--rgbd", str(frame), "--calibration", str(cal),
                "--out", str(cap))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    scene = json.loads((cap / "scene.json").read_text())
    assert [o.get("fit") for o in scene["objects"]] == ["primitive"] * 4
    (target,) = [o for o in scene["objects"] if o["role"] == "target"]
    assert np.allclose(target["position"][:2], (0.40, 0.10), atol=0.003)
    (mug,) = [o for o in scene["objects"] if o["kind"] == "cylinder"]
    assert mug["radius"] == pytest.approx(0.04, abs=0.002)
    assert np.allclose(mug["position"][:2], (0.36, -0.15), atol=0.003)
    out = tmp_path / "pick"
    with _cell(world, tmp_path) as (endpoint, report):
        pick = run_control(
            "pick", "--driver", "sim", "--connect", endpoint, "--scene", str(cap / "scene.json"),
            "--out", str(out), "--rerun", "off", timeout=300,
        )  # fmt: skip
    assert pick.returncode == 0, pick.stdout + pick.stderr
    reported = json.loads(report.read_text())
    assert reported["collisions"]["steps"] == 0, reported["collisions"]
    truth_now = reported["objects"]
    assert truth_now["target"]["rose_mm"] >= 45
    for oid in ("left", "right", "mug"):
        moved = np.subtract(truth_now[oid]["now"][:3], truth_now[oid]["start"][:3])
        assert np.linalg.norm(moved) < 0.002, (oid, moved)


def test_random_worlds_are_the_same_per_seed_apart_seen_and_at_rest() -> None:
    """20 seeds: the same world twice, its objects apart, off the board, seen and at rest.

    Footprints (enclosing discs) stay 3 cm apart unless two boxes touch face to face or one
    stands on the other (80 mm tall at most); the target is white and first; nothing lies over
    the board's rectangle; every object's enclosing box and the board project inside the
    world's 1280x720 camera image; after 0.8 s of physics nothing has moved 2 mm or tilted 1
    deg. Every shape is drawn, and stacks.
    """
    from cell.camera import focal, look_at
    from cell.random_world import random_world
    from cell.world import Cell

    def disc(o) -> float:
        if o.shape == "box":
            return float(np.hypot(*o.size[:2]) / 2)
        return o.radius + (0.03 if o.shape == "mug" else 0.0)

    def pixels(w, points: list) -> np.ndarray:
        T, f = look_at(w.camera.position, w.camera.look_at), focal(720)
        cam = (np.asarray(points) - T[:3, 3]) @ T[:3, :3]  # MuJoCo camera axes, looks along -z
        return np.column_stack(
            [f * cam[:, 0] / -cam[:, 2] + 639.5, -f * cam[:, 1] / -cam[:, 2] + 359.5]
        )

    shapes, stacked = set(), 0
    for seed in range(20):
        w = random_world(seed)
        assert w == random_world(seed)
        assert w.objects[0].id == "target" and w.objects[0].rgba[:3] == (0.95, 0.95, 0.95)
        corners = [(x, y, w.table.height) for x in (0.22, 0.50) for y in (0.25, 0.45)]
        for i, a in enumerate(w.objects):
            shapes.add(a.shape)
            x, y = a.position
            r = disc(a)
            assert not (x - r < 0.50 and y + r > 0.25), (seed, a.id)  # the board
            corners += [(x + dx, y + dy, w.table.height + z) for dx in (-r, r)
                        for dy in (-r, r) for z in (0.0, 0.08)]  # fmt: skip
            for b in w.objects[i + 1 :]:
                if b.on == a.id:
                    stacked += 1
                    assert a.tall() + b.tall() <= 0.08 + 1e-9 and b.position == a.position
                    continue
                d = float(np.hypot(a.position[0] - b.position[0], a.position[1] - b.position[1]))
                face_to_face = (
                    a.shape == b.shape == "box" and abs(a.position[0] - b.position[0]) < 1e-9
                )
                assert face_to_face or d > disc(a) + disc(b) + 0.029, (seed, a.id, b.id)
        uv = pixels(w, corners)
        assert (uv > 0).all() and (uv[:, 0] < 1279).all() and (uv[:, 1] < 719).all(), seed
        cell = Cell(w)
        start = {o.id: cell.pose(o.id) for o in w.objects}
        for _ in range(800):
            cell.step(cell.arm_q)
        for o in w.objects:
            now = cell.pose(o.id)
            tilt = np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(now[3:], start[o.id][3:]))))))
            assert np.linalg.norm(now[:3] - start[o.id][:3]) < 0.002 and tilt < 1.0, (seed, o.id)
    assert shapes == {"box", "cylinder", "mug", "bottle", "bowl", "can"} and stacked > 0


@pytest.mark.slow  # `make test-all`: the scripted world above runs the same chain in the suite
def test_the_sim_evaluation_is_judged_by_the_cells_reports(tmp_path: Path) -> None:
    """`control evaluate --task pick --world sim`, one session: the world's target rose."""
    out = tmp_path / "sim.json"
    proc = run_control(
        "evaluate", "--task", "pick", "--world", "sim", "--sessions", "1", "--seed", "101",
        "--json", str(out), timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads(out.read_text())["summary"]
    assert (s["sessions"], s["grasped"], s["missed"], s["collisions"]) == (1, 1, 0, 0)
    assert s["calibration_error_mm"] < 2.0 and s["calibration_error_deg"] < 0.2


def _report(shape: str, extents, pose, wrist: np.ndarray) -> dict:
    """A cell report whose pick reached the pre-grasp with the wrist camera at ``wrist``."""
    command = {"wrist_cam": wrist.tolist(), "target": list(pose)}
    return {
        "objects": {"target": {"shape": shape, "extents": list(extents)}},
        "hand_commands": [command, command, command],
    }


def test_the_world_pregrasp_error_is_the_hand_against_the_goal_over_the_true_target() -> None:
    """A box yawed 30 deg: a wrist 80 mm over it, yawed 31 deg, 2 mm off, is 2 mm / 1 deg off.

    The goal's yaw is either of the two across the box's short side (its x here): 211 deg is
    as good as 31, 120 is 90 off; across a square box's either side is the goal's. About a
    cylinder any yaw is the goal's; a 2 deg tilt is 2 deg.
    """
    from scipy.spatial.transform import Rotation

    from control.sim_evaluate import pregrasp_error

    yaw = np.radians(30)
    pose = (0.40, 0.10, -0.095, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
    wrist = np.eye(4)
    wrist[:3, 3] = (0.40, 0.102, -0.095 + 0.08)
    for turn in (31, 211):
        wrist[:3, :3] = Rotation.from_euler("z", turn, degrees=True).as_matrix()
        mm, deg = pregrasp_error(_report("box", (0.04, 0.08, 0.05), pose, wrist))
        assert mm == pytest.approx(2.0, abs=1e-6) and deg == pytest.approx(1.0, abs=1e-6)
    wrist[:3, :3] = Rotation.from_euler("zx", (77, 2), degrees=True).as_matrix()
    wrist[:3, 3] = (0.40, 0.10, -0.095 + 0.08)
    mm, deg = pregrasp_error(_report("cylinder", (0.05, 0.05, 0.05), pose, wrist))
    assert mm == pytest.approx(0.0, abs=1e-6) and deg == pytest.approx(2.0, abs=1e-3)
    tall = (
        0.40,
        0.10,
        -0.12 + 0.1,
        1.0,
        0.0,
        0.0,
        0.0,
    )  # 200 mm tall: the goal 50 mm above its top
    wrist[:3, :3], wrist[:3, 3] = np.eye(3), (0.40, 0.10, -0.12 + 0.25)
    mm, _ = pregrasp_error(_report("box", (0.04, 0.08, 0.20), tall, wrist))
    assert mm == pytest.approx(0.0, abs=1e-6)


def test_the_target_against_another_object_is_a_collision() -> None:
    """The target standing on a box touches it (a collision); standing apart, it touches nothing."""
    from cell.world import Cell

    base = {"id": "base", "shape": "box", "size": [0.06, 0.06, 0.03], "position": [0.40, -0.05]}
    for on, expected in ((None, set()), ("base", {("target", "base")})):
        target = {**BOX, "size": [0.04, 0.04, 0.03], "position": [0.40, -0.05 if on else 0.10]}
        cell = Cell(WorldSpec.model_validate({"objects": [base, {**target, "on": on}]}))
        for _ in range(200):
            cell.step(cell.arm_q)
        assert {(a, b) for a, b, _ in cell.collisions} == expected
