"""Perception in a real cell: the robot's own points, and scenes the twin refuses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from perception import scene_from_dict
from perception.pipeline import perceive_frames, project
from perception.rgbd import load_folder
from twin.camera import MJ_TO_CV
from twin.capture import capture
from twin.cell_camera import robot_mask
from twin.examples import TARGET_ONLY_SCENE
from twin.rgbd_fixtures import (
    CAMERA_LOOK_AT,
    CAMERA_POSITION,
    intrinsics,
    look_at,
    render_view,
    sensor_depth,
)
from twin.robot import ARM_JOINTS

from .conftest import ROOT, run_twin

FIXTURE = ROOT / "fixtures" / "rgbd" / "target_obstacles"


def _frame_with_arm(q: np.ndarray, scene):
    rgb, depth = render_view(scene, look_at(CAMERA_POSITION, CAMERA_LOOK_AT), q)
    raw = sensor_depth(depth, rgb, np.random.default_rng(0))
    frame = load_folder(FIXTURE)[0]
    return frame._replace(color=rgb, depth=np.where(raw > 0, raw / 1000, np.nan).astype("f4"))


def test_self_filter_removes_the_arm_reaching_over_the_table(tmp_path: Path) -> None:
    """The arm over the target: unfiltered, it hides the target; filtered, it does not.

    Unfiltered, the fingers and the target below them become one tall obstacle.

    Exactly the three true objects remain: the obstacles within 10 mm, the target (half
    hidden under the hand) with its fitted centre inside its true footprint.
    """
    truth = json.loads((FIXTURE / "truth.json").read_text())
    scene = scene_from_dict(truth["scene"])
    q = capture(scene, tmp_path / "goal", 64, 48).goal_q
    frame = _frame_with_arm(q, scene)
    pose = np.asarray(truth["T_world_camera"])
    mask = robot_mask(frame.depth, frame.camera, pose, dict(zip(ARM_JOINTS, q, strict=True)))
    raw = perceive_frames([frame], None, "arm", pose)
    # The 3 cm target and the fingers above it stand as one box over 15 cm tall.
    assert len(raw.fits) == 3 and max(f.size[2] for f in raw.fits) > 0.15
    filtered = perceive_frames([frame], None, "arm", pose, mask)
    assert len(filtered.fits) == 3
    for true in scene.objects:
        near = min(filtered.fits, key=lambda f: np.linalg.norm(f.center[:2] - true.position[:2]))
        if true.role == "obstacle":
            assert np.linalg.norm(near.center[:2] - true.position[:2]) < 0.010, true.id
        else:
            c, s = np.cos(true.yaw), np.sin(true.yaw)
            local = np.array([[c, s], [-s, c]]) @ (near.center[:2] - true.position[:2])
            assert np.all(np.abs(local) < np.asarray(true.extents[:2]) / 2), local


def _write_folder(folder: Path, scene) -> None:
    rgb, depth = render_view(scene, look_at(CAMERA_POSITION, CAMERA_LOOK_AT))
    folder.mkdir(parents=True)
    Image.fromarray(rgb).save(folder / "color.png")
    Image.fromarray(sensor_depth(depth, rgb, np.random.default_rng(1))).save(folder / "depth.png")
    camera = {"width": 640, "height": 480, **intrinsics(), "depth_scale": 1000.0}
    (folder / "camera.json").write_text(json.dumps(camera))


def test_a_refused_scene_names_the_object_and_keeps_the_overlay(tmp_path: Path) -> None:
    """A scene the twin refuses: exit 2 naming the object, the overlay kept.

    The target is a white box 120 x 140 mm, wider than the open hand both ways. overlay.png
    and perception.json are written, the twin's files are not (nor left from an earlier run).
    """
    truth = json.loads((FIXTURE / "truth.json").read_text())
    data = truth["scene"]
    data["objects"] = [{**data["objects"][0], "size": [0.12, 0.14, 0.03]}]
    _write_folder(tmp_path / "scene", scene_from_dict(data))
    out = tmp_path / "out"
    out.mkdir()
    (out / "goal.png").write_bytes(b"stale")
    proc = run_twin(
        "capture", "--rgbd", str(tmp_path / "scene"), "--out", str(out), "--rerun", "off"
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert "objects[0] (target): the hand cannot take it: box" in lines[0], lines[0]
    assert "wider than the 68.0 mm" in lines[0], lines[0]
    assert str(tmp_path / "scene") in lines[0] and "overlay.png" in lines[0]
    assert (out / "overlay.png").is_file() and (out / "perception.json").is_file()
    assert not (out / "goal.png").exists() and not (out / "twin.xml").exists()


def test_scene_capture_removes_an_earlier_rgbd_report(tmp_path: Path) -> None:
    """`twin capture --scene` into a folder that held an RGBD capture leaves no stale report."""
    out = tmp_path / "out"
    out.mkdir()
    for name in ("overlay.png", "perception.json"):
        (out / name).write_bytes(b"old")
    proc = run_twin("capture", "--out", str(out), "--rerun", "off")
    assert proc.returncode == 0, proc.stderr
    assert (out / "goal.png").is_file()
    assert not (out / "overlay.png").exists() and not (out / "perception.json").exists()


def test_a_fit_touching_the_robot_names_it_and_keeps_the_overlay(tmp_path: Path) -> None:
    """The robot's measured pose puts the hand into a perceived obstacle: exit 2 naming it.

    The frame shows the arm at home (out of view); the joint state says the palm stands on
    obstacle_0's top, its fingers in it. The twin refuses the scene by the object it touches;
    the perception outputs stay so the user sees where the fit lies, the twin's are not written.
    """
    from perception import load_scene
    from twin.goal import look_down_pose
    from twin.ik import solve_ik
    from twin.kinematics import ArmKinematics
    from twin.world import World

    truth = json.loads((FIXTURE / "truth.json").read_text())
    obstacle = next(o for o in truth["scene"]["objects"] if o["id"] == "obstacle_0")
    top = obstacle["position"][2] + obstacle["size"][2] / 2
    world = World(load_scene(TARGET_ONLY_SCENE))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    pose = look_down_pose(np.array([*obstacle["position"][:2], top]), 0.0)
    q = solve_ik(kin, pose, seeds=[world.arm_q], position_tol=3e-3, rotation_tol=0.05).q
    state = tmp_path / "joints.json"
    state.write_text(json.dumps(dict(zip(ARM_JOINTS, q.tolist(), strict=True))))
    out = tmp_path / "out"
    proc = run_twin(
        "capture", "--rgbd", str(FIXTURE), "--joint-state", str(state), "--out", str(out),
        "--rerun", "off",
    )  # fmt: skip
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert "the robot's current pose touches obstacle_" in lines[0], lines[0]
    assert "overlay.png" in lines[0]
    assert (out / "overlay.png").is_file() and (out / "perception.json").is_file()
    assert not (out / "goal.png").exists() and not (out / "twin.xml").exists()


def test_a_guessed_placement_is_moved_clear_of_the_arms_by_the_least_shift(tmp_path: Path) -> None:
    """No camera pose: the target is put on the nominal table centre, a guess.

    A 150 mm can 10 cm left of and behind the target lands under HIRO's hanging left wrist;
    the scene is moved in the table plane, on a 10 mm grid, until MuJoCo finds the arm clear
    of it and the target's pre-grasp reachable: every shift of a smaller norm than the least
    clear one leaves the arm touching the can, and a larger one is taken only when that one
    leaves the target out of reach.
    """
    from twin.capture_rgbd import shifts
    from twin.errors import TwinError
    from twin.goal import goal_pose
    from twin.kinematics import ArmKinematics
    from twin.world import World

    truth = json.loads((FIXTURE / "truth.json").read_text())["scene"]
    target = {**truth["objects"][0], "position": [0.45, 0.0, -0.105]}
    can = {
        "id": "obstacle_0",
        "kind": "cylinder",
        "role": "obstacle",
        "radius": 0.03,
        "height": 0.15,
        "position": [0.35, 0.10, -0.045],
    }
    _write_folder(tmp_path / "scene", scene_from_dict({**truth, "objects": [target, can]}))
    out = tmp_path / "out"
    proc = run_twin("capture", "--rgbd", str(tmp_path / "scene"), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    (note,) = [ln for ln in proc.stdout.splitlines() if "clear of HIRO's arms" in ln]
    words = note.split("moved ")[1].split()
    dx, dy = float(words[0]) / 1000, float(words[4]) / 1000
    assert 0.01 <= np.hypot(dx, dy) <= 0.3
    scene = json.loads((out / "scene.json").read_text())
    assert not World(scene_from_dict(scene)).robot_contacts()

    def moved(sx: float, sy: float) -> World:
        back = json.loads(json.dumps(scene))
        back["table"]["center"][0] += sx - dx
        back["table"]["center"][1] += sy - dy
        for o in back["objects"]:
            o["position"][0] += sx - dx
            o["position"][1] += sy - dy
        return World(scene_from_dict(back))

    def reaches(world: World) -> bool:
        try:
            goal_pose(world, ArmKinematics(locked=world.data.qpos.copy()))
        except TwinError:
            return False
        return True

    grid = shifts()
    least = next(i for i, g in enumerate(grid) if not moved(*g).robot_contacts())
    assert least > 0 and np.hypot(*grid[least]) <= np.hypot(dx, dy) + 1e-6
    if not np.allclose(grid[least], (dx, dy)):  # the least clear shift leaves it out of reach
        assert not reaches(moved(*grid[least]))
    assert reaches(moved(dx, dy))


def _write_high_view(folder: Path, scene, position) -> np.ndarray:
    """``scene`` seen from ``position`` (no pose in camera.json); the camera's OpenCV pose."""
    mj = look_at(np.asarray(position), CAMERA_LOOK_AT)
    rgb, depth = render_view(scene, mj)
    folder.mkdir(parents=True)
    Image.fromarray(rgb).save(folder / "color.png")
    Image.fromarray(sensor_depth(depth, rgb, np.random.default_rng(1))).save(folder / "depth.png")
    camera = {"width": 640, "height": 480, **intrinsics(), "depth_scale": 1000.0}
    (folder / "camera.json").write_text(json.dumps(camera))
    mj[:3, :3] = mj[:3, :3] @ MJ_TO_CV
    return mj


def test_without_a_pose_what_rises_past_the_ceiling_at_the_robot_is_left_out(
    tmp_path: Path,
) -> None:
    """A 0.5 m post at the robot's edge of the table: the robot, when no pose says otherwise.

    Without a camera pose nothing filters the robot's own points; a real cell frame's arm at
    the back of the table otherwise became an obstacle inside HIRO's chest. Seen from a
    camera high enough to see it past the 35 cm ceiling, the post 12 cm from the table's
    robot edge is left out and named; the target stays, on the nominal centre. With the
    camera's pose the same frame keeps the post, an obstacle up to the ceiling.
    """
    truth = json.loads((FIXTURE / "truth.json").read_text())["scene"]
    post = {
        "id": "obstacle_0",
        "kind": "box",
        "role": "obstacle",
        "size": [0.08, 0.08, 0.5],
        "position": [0.27, -0.10, 0.13],
    }
    target = {**truth["objects"][0], "position": [0.52, -0.02, -0.105]}  # clear of the hands
    scene = scene_from_dict({**truth, "objects": [target, post]})
    pose = _write_high_view(tmp_path / "scene", scene, (1.2, 0.12, 0.6))
    frames = load_folder(tmp_path / "scene")
    p = perceive_frames(frames)
    (note,) = [n for n in p.notes if "taken as the robot" in n]
    assert "rising past 35 cm" in note
    assert p.scene.target.position[:2] == (0.4, 0.1)
    assert max(o.extents[2] for o in p.scene.objects) < 0.33  # HIRO's hanging arm stays
    u, v = (float(x) for x in note.split("at pixel ")[1].rstrip(")").split(", "))
    post_px = project(np.array([0.27, -0.10, 0.1]), frames[0], pose)[0]
    assert abs(u - post_px[0]) < 80  # the post's envelope holds HIRO's right hand beside it
    posed = perceive_frames(frames, world_T_camera=pose)
    (tall,) = [f for f in posed.fits if f.center[2] + f.size[2] / 2 > -0.12 + 0.33]
    assert tall.made == "envelope" and np.linalg.norm(tall.center[:2] - (0.27, -0.10)) < 0.15
    assert not any("taken as the robot" in n for n in posed.notes)
