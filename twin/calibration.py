"""The ChArUco board in the twin: rendered on the table or on the hand, to test calibration.

The board is a thin box whose top face carries the printed board as a texture, so the cell
camera (:mod:`twin.cell_camera`) sees what a real camera sees of a real print; a sensor model
(Gaussian blur, pixel noise) makes the render realistic. Truth is known exactly, so both
calibration procedures are measured against it.
"""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

from perception import CameraInfo, Scene
from perception.charuco import BoardSpec, board_on_table
from perception.geometry import quaternion

from .camera import MJ_TO_CV
from .cell_camera import add_cell_camera, render
from .rgbd_fixtures import look_at
from .robot import HOME_KEY
from .world import build_spec

BOARD_THICKNESS = 0.002  # [m]


def add_board(
    spec: mujoco.MjSpec,
    board: BoardSpec,
    world_T_board: np.ndarray,
    body: mujoco.MjsBody | None = None,
    pixels_per_square: int = 120,
) -> None:
    """A textured board at ``world_T_board`` (OpenCV board frame) on ``body`` (default: world).

    With ``body`` given, ``world_T_board`` is the board's pose in that body's frame.
    """
    img = board.image(pixels_per_square)
    tex = spec.add_texture(
        name="charuco",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=img.shape[1],
        height=img.shape[0],
        nchannel=3,
    )
    tex.data = np.repeat(img[..., None], 3, axis=2).tobytes()
    mat = spec.add_material(name="charuco")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "charuco"
    w, h = board.size
    # The printed face is the geom's +z face; the board's z points into the print.
    R = world_T_board[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    centre = world_T_board[:3, 3] + world_T_board[:3, :3] @ np.array([w / 2, h / 2, 0.0])
    quat = quaternion(R)
    (body or spec.worldbody).add_geom(
        name="charuco",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[w / 2, h / 2, BOARD_THICKNESS / 2],
        pos=(centre - R[:, 2] * BOARD_THICKNESS / 2).tolist(),
        quat=quat,
        material="charuco",
        contype=0,
        conaffinity=0,
    )


def sensor_colour(
    rgb: np.ndarray, rng: np.random.Generator, blur: float = 0.8, noise: float = 3.0
) -> np.ndarray:
    """A colour render as a camera delivers it: optical blur and pixel noise (sigma, 8-bit)."""
    out = cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), blur)
    out += rng.normal(0.0, noise, out.shape).astype(np.float32)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def cv_look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 pose (OpenCV axes, as calibration reports it) of a camera looking at ``target``."""
    T = look_at(position, target)
    T[:3, :3] = T[:3, :3] @ MJ_TO_CV
    return T


def render_cell(
    spec: mujoco.MjSpec,
    camera: CameraInfo,
    world_T_camera: np.ndarray,
    joint_state: dict[str, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour and depth [m] of ``spec`` seen by a cell camera at a pose.

    The robot stands at home, with the joints of ``joint_state`` [rad] where it says.
    """
    add_cell_camera(spec, camera, world_T_camera)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(HOME_KEY).id)
    for name, value in (joint_state or {}).items():
        data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_forward(model, data)
    return render(model, data, camera.width, camera.height)


def random_table_view(
    rng: np.random.Generator,
    scene: Scene,
    board: BoardSpec,
    camera: CameraInfo,
    table_top: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A board lying near the table's near corner, seen from a camera across the table.

    Both poses are drawn around the fixture camera's (position +-0.1 m, aim +-0.04 m; the
    board +-3 cm, +-5 cm, yaw +-0.3 rad). Returns (world_T_board, world_T_camera, colour as
    the sensor delivers it).
    """
    world_T_board = board_on_table(
        0.28 + rng.uniform(-0.03, 0.03),
        0.20 + rng.uniform(-0.05, 0.05),
        rng.uniform(-0.3, 0.3),
        table_top + BOARD_THICKNESS,
    )
    spec = build_spec(scene)
    add_board(spec, board, world_T_board)
    world_T_camera = cv_look_at(
        np.array([0.95, 0.10, 0.30]) + rng.uniform(-0.1, 0.1, 3),
        np.array([0.38, 0.08, table_top]) + rng.uniform(-0.04, 0.04, 3),
    )
    rgb, _ = render_cell(spec, camera, world_T_camera)
    return world_T_board, world_T_camera, sensor_colour(rgb, rng)
