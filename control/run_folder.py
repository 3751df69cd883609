"""A run's folder: effective config, per-step CSV, the driver's reports, images and a plot.

A servo run's ``ticks.csv`` has one row per iteration; a pick's has a leading ``phase`` column
and a row per streamed step of every phase (approach, servo, descend, close, lift, hold), with
the hand's commanded width in the last column. Each row holds the measured joints (``q_``), the
target as the controller sent it (``sent_``) and that command's ``sequence`` number.

What the driver did with each command is in the driver's own words: ``commands.csv`` has one
row per report (its sequence, outcome, the joints it clipped and the target it took, ``applied_``),
and ``config.json``'s ``commands`` counts them: ``sent``, ``reported`` and the outcomes. A
command the driver never reported (lost on the way) is sent and not reported.
"""

from __future__ import annotations

import csv
import json
from collections import Counter
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from drivers.protocol import CommandReport
from perception.files import staged_folder
from twin.robot import ARM_JOINTS

from .config import ServoConfig
from .servo import ServoResult
from .tick import Tick


class PhaseRow(NamedTuple):
    """One streamed step of a pick phase outside the servo loop."""

    step: int
    q: tuple[float, ...]  # measured [rad]
    command: tuple[float, ...]  # the target sent [rad]
    sequence: int  # its number
    hand_mm: float  # commanded pad gap [mm]


COLUMNS = (
    [
        "iteration",
        "dx_mm",
        "dy_mm",
        "dz_mm",
        "dphi_deg",
        "dtheta_deg",
        "dpsi_deg",
        "step_mm",
        "step_deg",
        "image_diff",
        "threshold",
        "qp",
        "sequence",
    ]
    + [f"q_{n}" for n in ARM_JOINTS]
    + [f"sent_{n}" for n in ARM_JOINTS]
    + ["render_ms", "policy_ms", "qp_ms", "io_ms", "telemetry_ms"]
)


def _row(t: Tick) -> list:
    return [
        t.iteration,
        *t.error_mm,
        *t.error_deg,
        t.step_mm,
        t.step_deg,
        t.image_diff,
        t.threshold,
        t.qp,
        t.sequence,
        *t.q,
        *t.command,
        t.render_ms,
        t.policy_ms,
        t.qp_ms,
        t.io_ms,
        t.telemetry_ms,
    ]


def _phase_row(phase: str, r: Tick | PhaseRow, hand_mm: float) -> list:
    if isinstance(r, Tick):
        return [phase, *_row(r), hand_mm]
    blank = [""] * 11
    return [phase, r.step, *blank, r.sequence, *r.q, *r.command, *[""] * 5, r.hand_mm]


def command_account(sent: int, reports: list[CommandReport]) -> dict:
    """How many commands were sent, how many the driver reported, and their outcomes."""
    outcomes = Counter(r.outcome for r in reports)
    return {"sent": sent, "reported": len(reports), "outcomes": dict(sorted(outcomes.items()))}


def _write_reports(path: Path, reports: list[CommandReport]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sequence", "outcome", "clipped", *(f"applied_{n}" for n in ARM_JOINTS)])
        for r in reports:
            w.writerow([r.sequence, r.outcome, " ".join(r.clipped), *r.position])


def _plot(ticks: list[Tick], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [t.iteration for t in ticks]
    fig, (a, b) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    for k, name in enumerate(("x", "y", "z")):
        a.plot(it, [t.error_mm[k] for t in ticks], label=f"Δ{name}")
    for k, name in enumerate(("φ", "θ", "ψ")):
        b.plot(it, [t.error_deg[k] for t in ticks], label=f"Δ{name}")
    a.set_ylabel("position error [mm]")
    b.set_ylabel("orientation error [deg]")
    b.set_xlabel("iteration")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_run(
    out: Path,
    config: ServoConfig,
    extra: dict,
    result: ServoResult | None,
    goal_image: np.ndarray | None,
    phases: list[tuple[str, Tick | PhaseRow]] | None = None,
    commands: tuple[int, list[CommandReport]] | None = None,
) -> None:
    """Write the run folder; staged, then renamed into place file by file.

    Args:
        out: the folder (replaced file by file).
        config: the servo's configuration, written to config.json.
        extra: more of config.json (scene, policy, driver, ...).
        result: the servo's result (its images, iterations and status); None for a pick
            that stopped before the servo (its phases are still written).
        goal_image: the goal image the servo matched (None for a place).
        phases: a pick's steps in order, each with its phase name (servo rows are its Ticks);
            None for a servo run.
        commands: the number of arm commands sent and the driver's reports of them
            (commands.csv); None in process, where what was sent is what the arm executed.
    """
    with staged_folder(out) as stage:
        summary = None
        if result is not None:
            summary = {
                "status": result.status,
                "reason": result.reason,
                "iterations": len(result.ticks),
            }
        about = {"servo": config.model_dump(), **extra, "result": summary}
        if commands is not None:
            about["commands"] = command_account(*commands)
            _write_reports(stage / "commands.csv", commands[1])
        (stage / "config.json").write_text(json.dumps(about, indent=2) + "\n")
        with (stage / "ticks.csv").open("w", newline="") as f:
            w = csv.writer(f)
            if phases is None:
                w.writerow(COLUMNS)
                w.writerows(_row(t) for t in result.ticks)
            else:
                w.writerow(["phase", *COLUMNS, "hand_mm"])
                hand = float("nan")
                for phase, r in phases:
                    hand = r.hand_mm if isinstance(r, PhaseRow) else hand
                    w.writerow(_phase_row(phase, r, hand))
        first, final = (None, None) if result is None else (result.first_image, result.final_image)
        for name, img in (("first.png", first), ("goal.png", goal_image), ("final.png", final)):
            if img is not None:
                Image.fromarray(img).save(stage / name)
        if result is not None and result.ticks:
            _plot(result.ticks, stage / "pose_error.png")
