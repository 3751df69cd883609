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

from perception.charuco import BoardSpec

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
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.flatten())
    (body or spec.worldbody).add_geom(
        name="charuco",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[w / 2, h / 2, BOARD_THICKNESS / 2],
        pos=(centre - R[:, 2] * BOARD_THICKNESS / 2).tolist(),
        quat=quat.tolist(),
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
