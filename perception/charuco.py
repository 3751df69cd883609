"""Camera-to-robot calibration with a ChArUco board (OpenCV's ``aruco`` module).

Two procedures, both ending in ``T_world_camera`` (the camera in WAIST, OpenCV axes):

* **Board on the table** at a known pose in WAIST: each frame's board pose (``solvePnP``, then
  Levenberg-Marquardt refinement) gives the camera; several frames are averaged; the board's
  plane is checked against the depth image, which catches wrong intrinsics or depth scale.
* **Eye-to-hand**: the board rides on the hand and the robot moves it through >= 10 joint
  states; with the hand's poses from forward kinematics, ``cv2.calibrateRobotWorldHandEye``
  solves AX = ZB for the camera in WAIST and the board on the hand at once.

The board's frame is OpenCV's: origin at the outer corner next to the first chessboard
corner, x along the squares' rows, y along its columns, z into the board. Lying face up on the
table its z points down, so with the board's x axis along WAIST yaw ``a`` its rotation in
WAIST is Rz(a) diag(1, -1, -1).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.spatial.transform import Rotation

from .calibration import Calibration
from .errors import PerceptionError
from .rgbd import RGBDFrame
from .scene import CameraInfo, format_error


class CalibrationError(PerceptionError):
    """The board was not found, too few corners, or the motions do not determine the answer."""


class BoardSpec(BaseModel):
    """A printed ChArUco board."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    squares: tuple[int, int] = Field((7, 5), description="squares along x, y")
    square: float = Field(0.04, gt=0, description="chessboard square side [m]")
    marker: float = Field(0.03, gt=0, description="ArUco marker side [m]")
    dictionary: str = Field("DICT_4X4_50", description="cv2.aruco predefined dictionary")

    @model_validator(mode="after")
    def _printable(self) -> BoardSpec:
        """What OpenCV would refuse with a traceback, said in one line."""
        nx, ny = self.squares
        if nx < 2 or ny < 2:
            raise ValueError(f"squares {nx},{ny}: at least 2 along each side")
        if self.marker >= self.square:
            raise ValueError(
                f"marker {self.marker:g} m: must be smaller than the square ({self.square:g} m)"
            )
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"dictionary {self.dictionary!r}: not an OpenCV ArUco dictionary")
        size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList
        if nx * ny // 2 > len(size):
            raise ValueError(
                f"squares {nx},{ny}: {nx * ny // 2} markers, more than {self.dictionary}'s "
                f"{len(size)}"
            )
        return self

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board."""
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square, self.marker, d)

    @property
    def size(self) -> tuple[float, float]:
        """Extents along the board's x and y [m]."""
        return self.squares[0] * self.square, self.squares[1] * self.square

    def image(self, pixels_per_square: int = 100) -> np.ndarray:
        """(H, W) uint8 print of the board, no margin (for a printer or a twin texture)."""
        w, h = (s * pixels_per_square for s in self.squares)
        return self.board().generateImage((w, h), marginSize=0)


def board_spec(squares: tuple[int, int], square: float, marker: float) -> BoardSpec:
    """A board from command-line values.

    Raises:
        CalibrationError: one line naming the bad value.
    """
    try:
        return BoardSpec(squares=squares, square=square, marker=marker)
    except ValidationError as err:
        raise CalibrationError(format_error("board", err)) from None


class BoardView(NamedTuple):
    """The board as one frame sees it."""

    camera_T_board: np.ndarray  # 4x4
    corners: int  # chessboard corners found
    reprojection_px: float  # RMS after refinement


#: Fewer corners than this do not pin a pose down.
MIN_CORNERS = 6


def board_pose(
    color: np.ndarray, K: np.ndarray, distortion: np.ndarray | None, spec: BoardSpec, origin: str
) -> BoardView:
    """The board's pose in one colour image.

    Raises:
        CalibrationError: no board, or fewer than :data:`MIN_CORNERS` corners.
    """
    board = spec.board()
    gray = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    found = 0 if ids is None else len(ids)
    if found == 0:
        raise CalibrationError(f"{origin}: no ChArUco board {spec.squares} found")
    if found < MIN_CORNERS:
        raise CalibrationError(
            f"{origin}: only {found} board corners seen (need {MIN_CORNERS}): move the board "
            "into full view"
        )
    obj, img = board.matchImagePoints(corners, ids)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=float)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError(f"{origin}: solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img.reshape(-1, 2)) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return BoardView(T, found, rms)


def board_on_table(x: float, y: float, yaw: float, z: float) -> np.ndarray:
    """WAIST pose of a board lying face up, its origin corner at (x, y, z), its x at ``yaw``."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, y, z)
    return T


def mean_pose(poses: Sequence[np.ndarray]) -> np.ndarray:
    """The mean of rigid transforms: mean translation, chordal mean rotation."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_matrix([p[:3, :3] for p in poses]).mean().as_matrix()
    T[:3, 3] = np.mean([p[:3, 3] for p in poses], axis=0)
    return T


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation [mm] and rotation [deg] between two poses."""
    d = np.linalg.inv(a) @ b
    angle = Rotation.from_matrix(d[:3, :3]).magnitude()
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1000), float(np.degrees(angle))


class TableCalibration(NamedTuple):
    """The camera from a board on the table."""

    world_T_camera: np.ndarray
    views: list[BoardView]
    spread_mm: float  # largest distance of one frame's camera position from the mean
    spread_deg: float  # largest angle of one frame's camera rotation from the mean
    plane_mm: float  # median distance of the depth points on the board from its plane


def _plane_residual(frame: RGBDFrame, view: BoardView, spec: BoardSpec) -> float:
    """Median distance [mm] of the depth points inside the board's outline from its plane."""
    from .cloud import back_project

    pts, _ = back_project(frame, 2)
    local = (pts - view.camera_T_board[:3, 3]) @ view.camera_T_board[:3, :3]
    w, h = spec.size
    inside = (local[:, 0] > 0.1 * w) & (local[:, 0] < 0.9 * w)
    inside &= (local[:, 1] > 0.1 * h) & (local[:, 1] < 0.9 * h) & (np.abs(local[:, 2]) < 0.05)
    if inside.sum() < 50:
        return float("nan")
    return float(np.median(np.abs(local[inside, 2])) * 1000)


def calibrate_table(
    frames: Sequence[RGBDFrame], world_T_board: np.ndarray, spec: BoardSpec
) -> TableCalibration:
    """``T_world_camera`` from frames of a still camera seeing the board at a known pose.

    Raises:
        CalibrationError: a frame without the board or with too few corners.
    """
    views = [board_pose(f.color, f.K, _dist(f), spec, f.source) for f in frames]
    cams = [world_T_board @ np.linalg.inv(v.camera_T_board) for v in views]
    T = mean_pose(cams)
    errors = np.array([pose_error(T, c) for c in cams])
    planes = [_plane_residual(f, v, spec) for f, v in zip(frames, views, strict=True)]
    plane = float(np.nanmedian(planes)) if np.isfinite(planes).any() else float("nan")
    return TableCalibration(T, views, float(errors[:, 0].max()), float(errors[:, 1].max()), plane)


def _dist(frame: RGBDFrame) -> np.ndarray | None:
    d = frame.camera.distortion
    return None if d is None else np.asarray(d, dtype=float)


class HandEyeCalibration(NamedTuple):
    """The camera and the board on the hand from eye-to-hand motions."""

    world_T_camera: np.ndarray
    hand_T_board: np.ndarray
    residuals: list[tuple[float, float]]  # per pose: mm, deg between seen and predicted board


#: Fewest robot poses the eye-to-hand procedure accepts.
MIN_HAND_POSES = 10


def calibrate_eye_to_hand(
    world_T_hand: Sequence[np.ndarray], camera_T_board: Sequence[np.ndarray]
) -> HandEyeCalibration:
    """Solve the camera in WAIST and the board on the hand (``cv2.calibrateRobotWorldHandEye``).

    OpenCV solves cTw wTb = cTg gTb (AX = ZB). With the board (k) on the hand (g) and the camera (c)
    fixed in WAIST (b), kTc cTb = kTg gTb has that form: OpenCV's "camera" is our board and
    its "world" our camera, so its base-to-world is cTb, the inverse of the camera in WAIST.

    Raises:
        CalibrationError: fewer than :data:`MIN_HAND_POSES` poses, or rotations about fewer
            than two independent axes (the solution is then not unique).
    """
    n = len(world_T_hand)
    if n != len(camera_T_board):
        raise CalibrationError(f"{n} hand poses but {len(camera_T_board)} board views")
    if n < MIN_HAND_POSES:
        raise CalibrationError(f"{n} poses: eye-to-hand needs at least {MIN_HAND_POSES}")
    rel = [
        Rotation.from_matrix(world_T_hand[0][:3, :3].T @ h[:3, :3]).as_rotvec()
        for h in world_T_hand[1:]
    ]
    sv = np.linalg.svd(np.asarray(rel), compute_uv=False)
    if len(sv) < 2 or sv[1] < np.radians(5.0):
        raise CalibrationError(
            "degenerate motions: the hand must rotate about at least two different axes by "
            f"5 deg or more (second singular value {np.degrees(sv[1] if len(sv) > 1 else 0):.1f} "
            "deg)"
        )
    k_T_c = [np.linalg.inv(t) for t in camera_T_board]
    g_T_b = [np.linalg.inv(t) for t in world_T_hand]
    R_bc, t_bc, R_kg, t_kg = cv2.calibrateRobotWorldHandEye(
        [t[:3, :3].copy() for t in k_T_c],
        [t[:3, 3:4].copy() for t in k_T_c],
        [t[:3, :3].copy() for t in g_T_b],
        [t[:3, 3:4].copy() for t in g_T_b],
        method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    )
    camera_T_world = np.eye(4)  # OpenCV's base-to-world maps WAIST into our camera's frame
    camera_T_world[:3, :3], camera_T_world[:3, 3] = R_bc, t_bc.ravel()
    world_T_camera = np.linalg.inv(camera_T_world)
    board_T_hand = np.eye(4)
    board_T_hand[:3, :3], board_T_hand[:3, 3] = R_kg, t_kg.ravel()
    hand_T_board = np.linalg.inv(board_T_hand)
    residuals = [
        pose_error(np.linalg.inv(world_T_camera) @ h @ hand_T_board, seen)
        for h, seen in zip(world_T_hand, camera_T_board, strict=True)
    ]
    return HandEyeCalibration(world_T_camera, hand_T_board, residuals)


def calibrated_camera(frame: RGBDFrame, world_T_camera: np.ndarray) -> CameraInfo:
    """The pinhole of ``frame`` at the calibrated pose, as calibration.json holds it."""
    c = frame.camera
    return CameraInfo(
        width=c.width,
        height=c.height,
        fx=c.fx,
        fy=c.fy,
        cx=c.cx,
        cy=c.cy,
        T_world_camera=world_T_camera.tolist(),
    )


def table_calibration_record(
    result: TableCalibration, frame: RGBDFrame, serial: str | None
) -> Calibration:
    """The calibration file's content for a board-on-the-table result."""
    return Calibration(
        method="table",
        camera=calibrated_camera(frame, result.world_T_camera),
        serial=serial,
        residual_mm=result.spread_mm,
        residual_deg=result.spread_deg,
        reprojection_px=max(v.reprojection_px for v in result.views),
        plane_mm=None if np.isnan(result.plane_mm) else result.plane_mm,
        frames=len(result.views),
        date=dt.datetime.now(dt.UTC),
    )
