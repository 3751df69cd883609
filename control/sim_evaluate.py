"""The pick evaluated against the simulated cell: a fresh world each session, judged by the world.

Each session runs what a cell engineer runs, each step its own process: ``cell snapshot`` of the
seed's world (the camera's true pose only in the cell's report), ``twin calibrate`` from the
board, ``twin capture`` with that calibration, then ``control pick --driver sim`` against
``cell serve`` of the same world. The stack never reads the world: whether the target rose
with the hand, and where the camera truly was, come from the cell's reports alone.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from perception.calibration import load_calibration
from perception.charuco import pose_error

from .embedded import free_loopback_endpoint

#: Where the cell's random worlds lay the ChArUco board (x, y, yaw of its origin corner).
BOARD_ORIGIN = "0.22,0.45,0"
#: Grasped in the world: the target rose at least this much with the hand [mm].
MIN_RISE_MM = 45.0


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True)


def _why(proc: subprocess.CompletedProcess) -> str:
    lines = [ln.removeprefix("error: ") for ln in proc.stderr.splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit {proc.returncode}"


def session(seed: int, work: Path) -> dict:
    """One session of the seed's world; its row (the stack's status and the world's verdict)."""
    world, frame, cal, cap = work / "world.json", work / "frame", work / "cal.json", work / "cap"
    camera_truth, truth, out = work / "camera.json", work / "truth.json", work / "pick"
    row: dict = {"seed": seed}
    steps = [
        ("cell.cli", "world", "--seed", str(seed), "--out", str(world)),
        ("cell.cli", "snapshot", "--world", str(world), "--out", str(frame),
         "--report", str(camera_truth)),
        ("twin.cli", "calibrate", "--rgbd", str(frame), "--board-origin", BOARD_ORIGIN,
         "--out", str(cal)),
        ("twin.cli", "capture", "--rgbd", str(frame), "--calibration", str(cal),
         "--out", str(cap)),
    ]  # fmt: skip
    for step in steps:
        proc = _run(*step)
        if proc.returncode != 0:
            return {**row, "status": f"{step[1]}-failed", "reason": _why(proc)}
    true_pose = np.asarray(json.loads(camera_truth.read_text())["T_world_camera"])
    mm, deg = pose_error(true_pose, load_calibration(cal).world_T_camera)
    row |= {"calibration_error_mm": mm, "calibration_error_deg": deg}
    endpoint = free_loopback_endpoint()
    cell = subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--world", str(world), "--endpoint",
         endpoint, "--report", str(truth)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        if "listening" not in (cell.stdout.readline() if cell.stdout else ""):
            return {**row, "status": "cell-failed", "reason": "cell serve did not start"}
        pick = _run(
            "control.cli", "pick", "--driver", "sim", "--connect", endpoint,
            "--scene", str(cap / "scene.json"), "--out", str(out), "--rerun", "off",
        )  # fmt: skip
    finally:
        cell.send_signal(signal.SIGTERM)
        cell.wait(30)
    result = json.loads((out / "pick.json").read_text()) if (out / "pick.json").is_file() else {}
    report = json.loads(truth.read_text())
    rose = report["objects"]["target"]["rose_mm"]
    row |= {
        "collisions": report["collisions"]["steps"] > 0,
        "collision_pairs": report["collisions"]["pairs"],
        "status": result.get("status", f"exit {pick.returncode}"),
        "reason": result.get("reason") or _why(pick),
        "rose_mm": rose,
        "grasped": rose >= MIN_RISE_MM,
        "pick_seconds": result.get("robot_seconds"),
        "wall_seconds": result.get("wall_seconds"),
    }
    return row


def evaluate(sessions: int, seed: int, progress: Callable[[dict], None]) -> dict:
    """``sessions`` sessions from ``seed`` on; rows and the summary."""
    rows = []
    for k in range(sessions):
        with tempfile.TemporaryDirectory() as tmp:
            rows.append(session(seed + k, Path(tmp)))
        progress(rows[-1])
    return {"rows": rows, "summary": summary(rows)}


def summary(rows: list[dict]) -> dict:
    """What the world says of the sessions."""
    picked = [r for r in rows if "grasped" in r]
    lost = [r for r in picked if not r["grasped"]]
    timed = [r for r in picked if r["pick_seconds"] is not None]
    cal = [r for r in rows if "calibration_error_mm" in r]

    def median(key: str, of: list[dict]) -> float | None:
        return float(np.median([r[key] for r in of])) if of else None

    return {
        "sessions": len(rows),
        "grasped": sum(r["grasped"] for r in picked),
        "collisions": sum(r["collisions"] for r in picked),
        "missed": len(lost),
        "missed_detected": sum(r["status"] != "grasped" for r in lost),
        "false_alarms": sum(r["status"] != "grasped" for r in picked if r["grasped"]),
        "calibration_error_mm": median("calibration_error_mm", cal),
        "calibration_error_deg": median("calibration_error_deg", cal),
        "pick_seconds_median": median("pick_seconds", timed),
        "compute_seconds_median": float(
            np.median([r["wall_seconds"] - r["pick_seconds"] for r in timed])
        )
        if timed
        else None,
        "failures": {
            r["seed"]: f"{r['status']}: {r['reason']}" for r in rows if not r.get("grasped")
        },
    }
