"""One iteration of the servo loop, as the run folder and the telemetry record it."""

from __future__ import annotations

from typing import NamedTuple


class Tick(NamedTuple):
    """One iteration of the loop, as written to the run's CSV."""

    iteration: int
    error_mm: tuple[float, float, float]  # camera position - goal, WAIST axes
    error_deg: tuple[float, float, float]  # rotation vector of R_goal^T R, WAIST axes
    step_mm: float
    step_deg: float
    image_diff: float
    threshold: float
    qp: str
    q: tuple[float, ...]  # measured [rad]
    command: tuple[float, ...]  # the target sent (q when the QP had no step) [rad]
    sequence: int  # the sent command's number (0: none sent)
    render_ms: float
    policy_ms: float
    qp_ms: float
    io_ms: float
    telemetry_ms: float = 0.0
