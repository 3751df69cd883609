"""Eye-to-hand calibration with the robot: the board on HIRO's hand, moved by the driver.

The cell engineer fixes the ChArUco board to the left hand and jogs the arm so the camera sees
it; from there the arm visits ``poses`` joint states around that one (the wrist turned up to
±26° about its three axes, the shoulder and elbow up to 6°), each reached by a
collision-free move in the twin through the servo's QP and the driver's safety clamp. At each,
once the arm has settled, the measured joint state gives the hand's pose (the twin's
kinematics) and the camera gives the board's; ``cv2.calibrateRobotWorldHandEye`` solves both
the camera in WAIST and the board on the hand, with a residual per pose.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from drivers.base import Driver
from perception.calibration import Calibration
from perception.charuco import (
    MIN_HAND_POSES,
    BoardSpec,
    CalibrationError,
    HandEyeCalibration,
    board_pose,
    calibrate_eye_to_hand,
    calibrated_camera,
)
from perception.rgbd import RGBDFrame
from twin.errors import TwinError
from twin.kinematics import ArmKinematics
from twin.world import World

from .approach import plan_approach, stream_approach
from .config import ServoConfig

#: Half-ranges of the joint offsets around the engineer's pose [rad]: J0-J2 move the wrist a
#: few cm, J3-J5 turn it (rotations about several axes make the solution unique).
SPREAD = np.array([0.1, 0.1, 0.1, 0.45, 0.45, 0.45])
#: Time the arm is left to settle before a pose is measured [s]; then the joint state is the
#: mean of STATE_SAMPLES readings STATE_GAP apart (the encoders' noise averages out).
SETTLE_SECONDS = 0.5
STATE_SAMPLES = 20
STATE_GAP = 0.01  # [s]


class HandPoseRecord(NamedTuple):
    """One visited pose: where the arm was and what the camera saw."""

    q: tuple[float, ...]  # measured [rad]
    corners: int
    reprojection_px: float


def hand_poses(
    world: World, kin: ArmKinematics, q0: np.ndarray, n: int, seed: int = 0
) -> list[np.ndarray]:
    """``n`` collision-free joint states within SPREAD of ``q0`` (its own first).

    Raises:
        TwinError: fewer than ``n`` found in 50 n draws.
    """
    rng = np.random.default_rng(seed)
    home = world.arm_q
    out = [np.asarray(q0, dtype=float)]
    try:
        for _ in range(50 * n):
            if len(out) == n:
                return out
            q = q0 + rng.uniform(-1.0, 1.0, 6) * SPREAD
            if not kin.within_limits(q, tol=-0.02):
                continue
            world.set_arm(q)
            if not world.robot_contacts():
                out.append(q)
    finally:
        world.set_arm(home)
    raise TwinError(f"only {len(out)} collision-free poses near the start (need {n})")


def _still_state(driver: Driver) -> np.ndarray:
    """The mean of STATE_SAMPLES joint states of an arm at rest [rad]."""
    samples = []
    for _ in range(STATE_SAMPLES):
        samples.append(driver.read_state())
        driver.advance(STATE_GAP)
    return np.mean(samples, axis=0)


def calibrate_hand(
    driver: Driver,
    world: World,
    kin: ArmKinematics,
    grab: Callable[[], RGBDFrame],
    board: BoardSpec,
    poses: int = 15,
    config: ServoConfig | None = None,
    say: Callable[[str], None] = lambda _: None,
) -> tuple[HandEyeCalibration, list[HandPoseRecord], RGBDFrame]:
    """Visit ``poses`` joint states around where the arm is, then solve eye-to-hand.

    Args:
        driver: the arm (over the bus, or in process).
        world: the twin, for collision-free moves and the hand's kinematics.
        kin: the hand's kinematics (any frame fixed to the hand: the board is solved on it).
        grab: one camera frame now (a live RealSense fuses several).
        board: the board on the hand.
        poses: joint states to visit (at least MIN_HAND_POSES must see the board).
        config: the motion's pacing (the servo's period and velocity fraction).
        say: receives one line per pose.

    Raises:
        CalibrationError: fewer than MIN_HAND_POSES poses saw the board, or degenerate motions.
        twin.errors.TwinError: no collision-free poses or moves.
    """
    config = config or ServoConfig()
    targets = hand_poses(world, kin, driver.read_state(), poses)
    hands, views, records, frame = [], [], [], None
    for i, target in enumerate(targets):
        q = driver.read_state()
        stream_approach(driver, world, kin, plan_approach(world, kin, q, target), config)
        driver.advance(SETTLE_SECONDS)
        q = _still_state(driver)
        frame = grab()
        try:
            view = board_pose(frame.color, frame.K, frame.camera.distortion, board, frame.source)
        except CalibrationError as err:
            say(f"pose {i + 1}/{len(targets)}: skipped: {err}")
            continue
        hands.append(kin.pose(q))
        views.append(view.camera_T_board)
        records.append(HandPoseRecord(tuple(q), view.corners, view.reprojection_px))
        say(f"pose {i + 1}/{len(targets)}: {view.corners} corners, {view.reprojection_px:.2f} px")
    if len(views) < MIN_HAND_POSES:
        raise CalibrationError(
            f"the board was seen at {len(views)} of {len(targets)} poses (need "
            f"{MIN_HAND_POSES}): mount it facing the camera and start with it in full view"
        )
    assert frame is not None
    return calibrate_eye_to_hand(hands, views), records, frame


def hand_calibration_record(
    result: HandEyeCalibration,
    records: list[HandPoseRecord],
    frame: RGBDFrame,
    serial: str | None,
) -> Calibration:
    """The calibration file's content for an eye-to-hand result."""
    return Calibration(
        method="eye-to-hand",
        camera=calibrated_camera(frame, result.world_T_camera),
        serial=serial,
        residual_mm=max(r[0] for r in result.residuals),
        residual_deg=max(r[1] for r in result.residuals),
        reprojection_px=max(r.reprojection_px for r in records),
        per_pose=[(float(a), float(b)) for a, b in result.residuals],
        frames=len(records),
        date=dt.datetime.now(dt.UTC),
    )
