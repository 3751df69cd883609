"""Camera-to-robot calibration against the twin's truth: a rendered ChArUco board."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from control.calibrate_hand import calibrate_hand, hand_calibration_record
from control.embedded import embedded_mock, free_loopback_endpoint
from drivers.bus import BusConfig
from drivers.client import BusDriver
from perception import CameraInfo, scene_from_dict
from perception.calibration import Calibration, load_calibration
from perception.charuco import (
    BoardSpec,
    CalibrationError,
    board_on_table,
    board_pose,
    calibrate_eye_to_hand,
    pose_error,
)
from perception.rgbd import CameraJson, RGBDFrame
from twin.calibration import add_board, cv_look_at, random_table_view, render_cell, sensor_colour
from twin.examples import TARGET_ONLY_SCENE
from twin.goal import goal_pose
from twin.ik import solve_ik
from twin.kinematics import ArmKinematics
from twin.robot import ARM_JOINTS
from twin.world import World, build_spec

from .conftest import ROOT, run_twin

BOARD = BoardSpec()
CAMERA = CameraInfo(width=1280, height=720, fx=910.0, fy=910.0, cx=645.3, cy=361.8)
K = np.array([[CAMERA.fx, 0, CAMERA.cx], [0, CAMERA.fy, CAMERA.cy], [0, 0, 1.0]])
TABLE_TOP = -0.12


def _scene():
    truth = json.loads((ROOT / "fixtures/rgbd/single_box/truth.json").read_text())
    return scene_from_dict(truth["scene"])


def _render(spec: mujoco.MjSpec, camera_pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    rgb, _ = render_cell(spec, CAMERA, camera_pose)
    return sensor_colour(rgb, rng)


def test_board_on_the_table_gives_the_camera_within_1mm_01deg() -> None:
    """20 random camera poses, blur and noise: every one within 1 mm / 0.1 deg of truth."""
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(20):
        board, truth, image = random_table_view(rng, _scene(), BOARD, CAMERA, TABLE_TOP)
        view = board_pose(image, K, None, BOARD, "render")
        errors.append(pose_error(board @ np.linalg.inv(view.camera_T_board), truth))
    errors = np.array(errors)
    assert errors[:, 0].max() < 1.0, errors
    assert errors[:, 1].max() < 0.1, errors


def test_eye_to_hand_within_2mm_02deg() -> None:
    """The board on a hand moved through 15 poses, 0.5 mm / 0.05 deg noise on each hand pose."""
    rng = np.random.default_rng(3)
    camera = cv_look_at(np.array([0.95, 0.10, 0.30]), np.array([0.38, 0.10, -0.05]))
    hand_T_board = np.eye(4)
    hand_T_board[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    hand_T_board[:3, 3] = (-0.02, -0.14, -0.10)
    view_dir = np.array([0.38, 0.10, -0.05]) - camera[:3, 3]
    z = view_dir / np.linalg.norm(view_dir)  # the board's z points away from the camera
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    facing = Rotation.from_matrix(np.column_stack([x, np.cross(z, x), z]))
    w, h = BOARD.size
    hands, views = [], []
    for _ in range(15):
        # the board's centre near (0.38, 0.1, 0.0), facing the camera, turned up to 20 deg
        R = (facing * Rotation.from_rotvec(rng.uniform(-0.35, 0.35, 3))).as_matrix()
        board = np.eye(4)
        board[:3, :3] = R
        centre = np.array([0.38, 0.10, 0.0]) + rng.uniform(-0.05, 0.05, 3)
        board[:3, 3] = centre - R @ np.array([w / 2, h / 2, 0.0])
        hand = board @ np.linalg.inv(hand_T_board)
        spec = build_spec(_scene())
        add_board(spec, BOARD, hand @ hand_T_board)
        view = board_pose(_render(spec, camera, rng), K, None, BOARD, "render")
        noisy = hand.copy()
        noisy[:3, 3] += rng.normal(0, 0.0005 / np.sqrt(3), 3)
        noisy[:3, :3] = (
            Rotation.from_rotvec(rng.normal(0, np.radians(0.05) / np.sqrt(3), 3)).as_matrix()
            @ hand[:3, :3]
        )
        hands.append(noisy)
        views.append(view.camera_T_board)
    result = calibrate_eye_to_hand(hands, views)
    mm, deg = pose_error(result.world_T_camera, camera)
    assert mm < 2.0 and deg < 0.2, (mm, deg)
    assert max(r[0] for r in result.residuals) < 5.0


def test_degenerate_motions_and_too_few_poses_are_refused() -> None:
    """Pure translations do not determine the hand-eye rotation: refused, as are 9 poses."""
    hands, views = [], []
    for i in range(12):
        T = np.eye(4)
        T[:3, 3] = (0.3 + 0.01 * i, 0.1, 0.0)
        hands.append(T)
        views.append(T)
    with pytest.raises(CalibrationError, match="degenerate motions"):
        calibrate_eye_to_hand(hands, views)
    with pytest.raises(CalibrationError, match="9 poses: eye-to-hand needs at least 10"):
        calibrate_eye_to_hand(hands[:9], views[:9])


def _folder_with_board(folder: Path, with_board: bool) -> None:
    """An RGBD folder seen by the cell camera: the table, a box and (maybe) the board."""
    rng = np.random.default_rng(0)
    spec = build_spec(_scene())
    if with_board:
        add_board(spec, BOARD, board_on_table(0.28, 0.22, 0.1, TABLE_TOP + 0.002))
    pose = cv_look_at(np.array([0.95, 0.12, 0.30]), np.array([0.38, 0.10, TABLE_TOP]))
    rgb, depth = render_cell(spec, CAMERA, pose)
    folder.mkdir(parents=True)
    Image.fromarray(sensor_colour(rgb, rng)).save(folder / "color.png")
    Image.fromarray(np.round(np.where(depth < 5, depth, 0) * 1000).astype(np.uint16)).save(
        folder / "depth.png"
    )
    cam = CAMERA.model_dump(exclude_none=True) | {"depth_scale": 1000.0}
    (folder / "camera.json").write_text(json.dumps(cam))
    (folder / "truth.json").write_text(json.dumps({"T_world_camera": pose.tolist()}))


def test_twin_calibrate_writes_a_calibration_capture_uses(tmp_path: Path) -> None:
    """`twin calibrate` on a board frame: within 1 mm / 0.1 deg, plane agrees with depth.

    `twin perceive --calibration` then puts the scene's camera where the calibration says.
    """
    _folder_with_board(tmp_path / "board", True)
    out = tmp_path / "calibration.json"
    proc = run_twin(
        "calibrate",
        "--rgbd",
        str(tmp_path / "board"),
        "--board-origin",
        "0.28,0.22,5.7296",
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    cal = load_calibration(out)
    truth = np.asarray(json.loads((tmp_path / "board/truth.json").read_text())["T_world_camera"])
    mm, deg = pose_error(cal.world_T_camera, truth)
    assert mm < 1.0 and deg < 0.1, (mm, deg)
    assert cal.plane_mm is not None and cal.plane_mm < 1.0
    assert cal.camera.width == 1280 and cal.method == "table" and cal.warnings() == []
    proc = run_twin(
        "perceive",
        "--rgbd",
        str(tmp_path / "board"),
        "--calibration",
        str(out),
        "--out",
        str(tmp_path / "p"),
    )
    assert proc.returncode == 0, proc.stderr
    scene = json.loads((tmp_path / "p/scene.json").read_text())
    assert np.allclose(scene["camera"]["T_world_camera"], cal.world_T_camera)


def test_no_board_is_one_line_exit_2(tmp_path: Path) -> None:
    """A frame without the board: one line naming the frame, exit 2, no file."""
    _folder_with_board(tmp_path / "empty", False)
    out = tmp_path / "calibration.json"
    proc = run_twin(
        "calibrate",
        "--rgbd",
        str(tmp_path / "empty"),
        "--board-origin",
        "0.28,0.22,0",
        "--out",
        str(out),
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "color.png: no ChArUco board (7, 5) found" in lines[0], lines
    assert not out.exists()


def _table_calibration(**fields) -> Calibration:
    """A table calibration of CAMERA at the identity pose, dated 2026-01-01, with ``fields``."""
    import datetime as dt

    return Calibration(
        **{
            "method": "table",
            "camera": CAMERA.model_copy(update={"T_world_camera": np.eye(4).tolist()}),
            "residual_mm": 0.5,
            "residual_deg": 0.05,
            "reprojection_px": 0.1,
            "frames": 1,
            "date": dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
            **fields,
        }
    )


def test_calibration_warnings_for_poor_and_stale() -> None:
    """A poor residual and a camera bump after the date are both said."""
    import datetime as dt

    cal = _table_calibration(residual_mm=3.0)
    bump = dt.datetime(2026, 2, 1, tzinfo=dt.UTC)
    w = cal.warnings([bump])
    assert len(w) == 2 and "3.00 mm" in w[0] and "predates the camera bump" in w[1]
    assert cal.model_copy(update={"residual_mm": 0.5}).warnings([]) == []


@pytest.mark.slow  # 25 s: `make test-all`; the solve itself is tested fast above
def test_eye_to_hand_with_the_robot_over_the_bus_within_2mm_02deg() -> None:
    """A board on HIRO's hand, 15 joint states visited by the mock over zenoh.

    The mock's joint states carry encoder-level noise; the board is rendered where the arm
    truly is. The camera comes out within 2 mm / 0.2 deg of truth, every pose's residual named.
    """
    scene = scene_from_dict(json.loads(TARGET_ONLY_SCENE.read_text()))
    world = World(scene)
    kin = ArmKinematics(locked=world.data.qpos.copy())
    goal = goal_pose(world, kin)
    above = goal.camera_pose.copy()
    above[2, 3] += 0.12  # the engineer's pose: the hand well above the table, board in view
    q0 = solve_ik(kin, above, seeds=[goal.q]).q
    world.set_arm(q0)
    link = world.model.body("LARM_JOINT5_Link").id
    world_T_link = np.eye(4)
    world_T_link[:3, :3] = world.data.xmat[link].reshape(3, 3)
    world_T_link[:3, 3] = world.data.xpos[link]
    world.reset()
    board = BoardSpec(squares=(6, 4), square=0.035, marker=0.026)
    camera = cv_look_at(np.array([0.95, 0.10, 0.30]), world_T_link[:3, 3])
    z = world_T_link[:3, 3] - camera[:3, 3]
    z /= np.linalg.norm(z)  # the board faces the camera: its z points away from it
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    world_T_board = np.eye(4)
    world_T_board[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    w, h = board.size
    centre = world_T_link[:3, 3] + np.array([0.07, 0.0, 0.02])
    world_T_board[:3, 3] = centre - world_T_board[:3, :3] @ np.array([w / 2, h / 2, 0.0])
    link_T_board = np.linalg.inv(world_T_link) @ world_T_board
    rng = np.random.default_rng(5)
    cfg = BusConfig(endpoint=free_loopback_endpoint())
    cam = CameraJson(**CAMERA.model_dump(exclude={"T_world_camera"}), depth_scale=1000.0)
    with embedded_mock(q0, cfg, noise=5e-4) as server, BusDriver(cfg) as arm:

        def grab() -> RGBDFrame:
            spec = build_spec(scene)
            add_board(spec, board, link_T_board, body=spec.body("LARM_JOINT5_Link"))
            state = dict(zip(ARM_JOINTS, server.driver.position, strict=True))
            rgb, depth = render_cell(spec, CAMERA, camera, state)
            return RGBDFrame(sensor_colour(rgb, rng), depth, cam, "render")

        lines: list[str] = []
        result, records, frame = calibrate_hand(arm, world, kin, grab, board, 15, say=lines.append)
    mm, deg = pose_error(result.world_T_camera, camera)
    assert mm < 2.0 and deg < 0.2, (mm, deg)
    assert len(records) == 15 and len(lines) == 15
    cal = hand_calibration_record(result, records, frame, "sim")
    assert cal.method == "eye-to-hand" and len(cal.per_pose) == 15
    assert cal.residual_mm == max(r[0] for r in cal.per_pose) < 5.0


@pytest.mark.parametrize("turn_deg", [0.0, 3.0])
def test_a_bumped_camera_is_noticed_and_recorded_beside_the_calibration(tmp_path, turn_deg) -> None:
    """A camera calibrated 3 deg off where it now is: noticed, recorded, the calibration stale.

    The same frames through the right calibration: no bump. Through one 3 deg off (the camera
    turned since) the table is not level in WAIST; the run says so and camera-bumps.json makes
    the calibration stale.
    """
    folder = ROOT / "fixtures/rgbd/single_box"
    cam = json.loads((folder / "camera.json").read_text())
    T = np.array(cam["T_world_camera"])
    T[:3, :3] = Rotation.from_euler("x", turn_deg, degrees=True).as_matrix() @ T[:3, :3]
    cal = Calibration(
        method="table",
        camera=CameraInfo(**{k: cam[k] for k in ("width", "height", "fx", "fy", "cx", "cy")},
                          T_world_camera=T.tolist()),
        residual_mm=0.3,
        residual_deg=0.03,
        reprojection_px=0.2,
        frames=3,
        date="2026-12-01T00:00:00+00:00",
    )  # fmt: skip
    path = tmp_path / "calibration.json"
    path.write_text(cal.model_dump_json())
    proc = run_twin(
        "perceive", "--rgbd", str(folder), "--calibration", str(path), "--out", str(tmp_path / "p")
    )
    bumps = tmp_path / "camera-bumps.json"
    if turn_deg == 0:
        assert proc.returncode == 0, proc.stderr
        assert "camera bump" not in proc.stdout and "was bumped" not in proc.stderr
        assert not bumps.exists()
        return
    assert "note: camera bump: the table is tilted 3.0 deg in WAIST" in proc.stdout
    assert "the camera was bumped (recorded in camera-bumps.json)" in proc.stderr
    assert len(json.loads(bumps.read_text())["bumps"]) == 1
    later = load_calibration(path).warnings(
        [dt.datetime.fromisoformat(b) for b in json.loads(bumps.read_text())["bumps"]]
    )
    assert any("bump" in w for w in later)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"date": "2099-01-01T00:00:00+00:00"}, '"2099-01-01T00:00:00+00:00": in the future'),
        ({"plane_mm": float("nan")}, "plane_mm"),
        ({"residual_mm": float("nan")}, "residual_mm"),
    ],
)
def test_a_calibration_from_the_future_or_with_nan_is_refused(tmp_path, change, message) -> None:
    """A date in 2099 or a NaN anywhere: one line naming the file and the field, not accepted."""
    import json

    from perception.calibration import CalibrationFileError, load_calibration

    good = _table_calibration()
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps({**good.model_dump(mode="json"), **change}))
    with pytest.raises(CalibrationFileError) as err:
        load_calibration(path)
    assert str(err.value).startswith(str(path)) and message in str(err.value)
    assert "\n" not in str(err.value)


def test_another_cameras_calibration_is_refused() -> None:
    """Frames of camera B with camera A's calibration: refused naming both serials."""
    from perception.calibration import CalibrationFileError

    cal = _table_calibration(serial="123456789012")
    cal.check_camera(CAMERA, "rec.db3", "123456789012")
    cal.check_camera(CAMERA, "folder", None)  # a folder of frames names no camera
    with pytest.raises(CalibrationFileError, match="camera 987654321098, the calibration is of"):
        cal.check_camera(CAMERA, "rec.db3", "987654321098")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["board", "--squares", "0,0"], "error: board: squares 0,0: at least 2 along each side"),
        (["board", "--squares", "20,20"], "200 markers, more than DICT_4X4_50's 50"),
        (["board", "--marker", "0.05"], "marker 0.05 m: must be smaller than the square (0.04 m)"),
        (["board", "--dpi", "0"], "Invalid value for '--dpi'"),
        (
            [
                "calibrate",
                "--rgbd",
                "fixtures/rgbd/target_obstacles",
                "--board-origin",
                "0.28,0.22,0",
                "--marker",
                "0.05",
            ],
            "marker 0.05 m: must be smaller than the square",
        ),
    ],
)
def test_a_board_opencv_cannot_make_is_one_line_exit_2(tmp_path, args, message) -> None:
    """What OpenCV would refuse with a traceback: one line naming the value, exit 2."""
    from typer.testing import CliRunner

    from twin.cli import app

    result = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()
