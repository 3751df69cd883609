"""``calibration.json``: where the cell camera is in WAIST, and how far to trust it.

Written by ``twin calibrate``, read by ``twin capture --calibration`` (a live capture looks in
:func:`default_path` when none is given). It names the camera (serial, intrinsics), so a
calibration is never applied to another camera or resolution, and it carries the residuals
and the date, so a poor or stale one is said so: a calibration older than the last camera bump
perception reported (``camera-bumps.json`` beside it) no longer describes the cell.
"""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .errors import PerceptionError
from .files import write_json
from .scene import CameraInfo, format_error

#: Above these a calibration is reported as poor (a pick needs a few mm at the target).
POOR_RESIDUAL_MM = 2.0
POOR_RESIDUAL_DEG = 0.3
POOR_REPROJECTION_PX = 0.5
POOR_PLANE_MM = 3.0
BUMPS_FILE = "camera-bumps.json"


class CalibrationFileError(PerceptionError):
    """A calibration file is missing, malformed, or for another camera."""


class Calibration(BaseModel):
    """One camera-to-robot calibration."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    version: Literal[1] = 1
    method: Literal["table", "eye-to-hand"]
    camera: CameraInfo = Field(description="intrinsics and T_world_camera (the result)")
    serial: str | None = Field(None, description="the camera's serial number, when known")
    residual_mm: float = Field(ge=0, description="worst per-frame or per-pose disagreement")
    residual_deg: float = Field(ge=0)
    reprojection_px: float = Field(ge=0, description="worst RMS corner reprojection")
    per_pose: list[tuple[float, float]] = Field(
        default_factory=list, description="eye-to-hand: mm, deg between seen and predicted board"
    )
    plane_mm: float | None = Field(None, description="depth on the board vs its plane (median)")
    frames: int = Field(ge=1)
    date: dt.datetime

    @field_validator("date")
    @classmethod
    def _not_in_the_future(cls, v: dt.datetime) -> dt.datetime:
        now = dt.datetime.now(v.tzinfo) if v.tzinfo else dt.datetime.now()
        if v > now + dt.timedelta(days=1):
            raise ValueError("in the future: this host's clock or the file is wrong")
        return v

    @property
    def world_T_camera(self) -> np.ndarray:
        """4x4 camera pose in WAIST (OpenCV axes)."""
        assert self.camera.T_world_camera is not None
        return np.asarray(self.camera.T_world_camera, dtype=float)

    def warnings(self, bumps: list[dt.datetime] | None = None) -> list[str]:
        """What a user should know before trusting this calibration."""
        out = []
        if self.residual_mm > POOR_RESIDUAL_MM or self.residual_deg > POOR_RESIDUAL_DEG:
            out.append(
                f"calibration residual {self.residual_mm:.2f} mm / {self.residual_deg:.2f} deg is "
                f"poor (above {POOR_RESIDUAL_MM} mm / {POOR_RESIDUAL_DEG} deg): recalibrate"
            )
        if self.reprojection_px > POOR_REPROJECTION_PX:
            out.append(
                f"board corners reproject with {self.reprojection_px:.2f} px RMS (above "
                f"{POOR_REPROJECTION_PX} px): check the intrinsics and the board's print size"
            )
        if self.plane_mm is not None and self.plane_mm > POOR_PLANE_MM:
            out.append(
                f"the depth on the board lies {self.plane_mm:.1f} mm off its plane (above "
                f"{POOR_PLANE_MM} mm): check the depth scale and the board's flatness"
            )
        later = [b for b in bumps or [] if b > self.date]
        if later:
            out.append(
                f"calibration of {self.date:%Y-%m-%d %H:%M} predates the camera bump reported "
                f"at {max(later):%Y-%m-%d %H:%M}: recalibrate"
            )
        return out

    def check_camera(self, camera: CameraInfo, origin: str, serial: str | None = None) -> None:
        """Refuse frames of another camera, resolution or pinhole than the one calibrated.

        Raises:
            CalibrationFileError: the frames' camera has another serial number (where both are
                known), or intrinsics that differ by more than 0.5 px.
        """
        if self.serial and serial and self.serial != serial:
            raise CalibrationFileError(
                f"{origin}: the frames come from camera {serial}, the calibration is of camera "
                f"{self.serial}: calibrate this camera (twin calibrate)"
            )
        mine = self.camera
        a = np.array([mine.width, mine.height, mine.fx, mine.fy, mine.cx, mine.cy])
        b = np.array([camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy])
        if np.any(np.abs(a - b) > 0.5):
            raise CalibrationFileError(
                f"{origin}: the frames' camera ({camera.width}x{camera.height}, fx "
                f"{camera.fx:.1f}) is not the calibrated one ({mine.width}x{mine.height}, fx "
                f"{mine.fx:.1f})"
            )


def default_path() -> Path:
    """Where a cell's calibration lives unless told.

    ``$TWINSERVO_CALIBRATION``, else ``~/.config/twinservo/calibration.json``.
    """
    env = os.environ.get("TWINSERVO_CALIBRATION")
    return Path(env) if env else Path.home() / ".config" / "twinservo" / "calibration.json"


def load_calibration(path: Path) -> Calibration:
    """Read and validate a calibration file.

    Raises:
        CalibrationFileError: one line naming the file, the field and the value.
    """
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise CalibrationFileError(f"{path}: cannot read: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise CalibrationFileError(
            f"{path}: not valid JSON: {err.msg} at line {err.lineno}"
        ) from None
    try:
        cal = Calibration.model_validate(data)
    except ValidationError as err:
        raise CalibrationFileError(format_error(str(path), err)) from None
    if cal.camera.T_world_camera is None:
        raise CalibrationFileError(f"{path}: camera.T_world_camera: missing")
    return cal


def save_calibration(cal: Calibration, path: Path) -> None:
    """Write ``cal`` to ``path`` atomically."""
    write_json(path, cal.model_dump(mode="json", exclude_none=True))


def camera_bumps(calibration: Path) -> list[dt.datetime]:
    """Times of the camera bumps reported beside ``calibration``."""
    path = calibration.parent / BUMPS_FILE
    try:
        return [dt.datetime.fromisoformat(t) for t in json.loads(path.read_text())["bumps"]]
    except (OSError, ValueError, KeyError, TypeError):
        return []


def report_bump(calibration: Path, when: dt.datetime) -> None:
    """Record that perception saw the camera move (so the calibration is now stale)."""
    bumps = [*camera_bumps(calibration), when]
    write_json(calibration.parent / BUMPS_FILE, {"bumps": [b.isoformat() for b in bumps]})
