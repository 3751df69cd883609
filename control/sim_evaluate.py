"""The pick evaluated against the simulated cell: a fresh world each session, judged by the world.

Each session runs what a cell engineer runs, each step its own process: ``cell serve
--camera`` of the seed's world (HIRO on the bus, its RGB-D camera on realsense-ros's ROS 2
topics), ``twin calibrate --ros-camera`` from the board, ``twin capture --ros-camera`` with
that calibration, then ``control pick --driver sim``. The stack never reads the world:
whether the target rose with the hand, where the camera truly was, and where the hand was
against the target, come from the cell's report alone.

The pick commands the fingers three times: open at the start, to the grasp's pre-grasp
width where the servo converged, and closed at the bottom of the descent. The hand's pose at
the second is the world's pre-grasp, held against the goal the twin defines (twin.goal) for
the target where the world had it.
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
from pydantic import ValidationError

from perception import SceneObject
from perception.calibration import load_calibration
from perception.charuco import pose_error
from perception.geometry import yaw_matrix
from twin.goal import goal_height, grasp_yaw

from .embedded import free_loopback_endpoint

#: Where the cell's random worlds lay the ChArUco board (x, y, yaw of its origin corner).
BOARD_ORIGIN = "0.22,0.45,0"
#: The cell camera's frame rate [Hz]: what the stack reads before the pick, and light enough
#: beside the pick on a small machine.
CAMERA_RATE = 3.0
#: A box whose footprint's sides differ by less than this is square to the pre-grasp error:
#: perception cannot tell its short side, and a grasp across either is the goal's [m].
SQUARE = 0.005
#: Grasped in the world: the target rose at least this much with the hand [mm].
MIN_RISE_MM = 45.0


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True)


def _why(proc: subprocess.CompletedProcess) -> str:
    lines = [ln.removeprefix("error: ") for ln in proc.stderr.splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit {proc.returncode}"


def pregrasp_error(report: dict) -> tuple[float, float] | None:
    """The world's pre-grasp hand pose against the goal over the true target [mm, deg].

    None when the pick stopped before the pre-grasp (fewer than two hand commands) or the
    target no longer stood upright there. The target's yaw counts modulo its symmetry: a
    box's two grasps across its short side (four for a square one, SQUARE), any yaw about a
    cylinder.
    """
    commands = report["hand_commands"]
    if len(commands) < 2 or commands[1]["target"] is None:
        return None
    wrist, pose = np.asarray(commands[1]["wrist_cam"]), commands[1]["target"]
    t = report["objects"]["target"]
    kind = "box" if t["shape"] == "box" else "cylinder"
    x, y, h = t["extents"]
    dims = {"size": (x, y, h)} if kind == "box" else {"radius": x / 2, "height": h}
    try:
        truth = SceneObject(
            id="target", kind=kind, role="target", position=pose[:3], quaternion=pose[3:], **dims
        )
    except ValidationError:  # knocked over before the pre-grasp: no goal to hold it against
        return None
    current = float(np.arctan2(wrist[1, 0], wrist[0, 0]))
    yaws = [grasp_yaw(truth, current)]
    if kind == "box" and abs(x - y) < SQUARE:
        yaws.append(grasp_yaw(truth.model_copy(update={"size": (y, x, h)}), current))
    goal = np.eye(4)
    goal[:3, 3] = np.add(pose[:3], (0.0, 0.0, goal_height(truth)))
    errors = []
    for yaw in yaws:
        goal[:3, :3] = yaw_matrix(yaw)
        errors.append(pose_error(goal, wrist))
    return min(errors, key=lambda e: e[1])


def session(seed: int, work: Path) -> dict:
    """One session of the seed's world; its row (the stack's status and the world's verdict)."""
    world, cal, cap = work / "world.json", work / "cal.json", work / "cap"
    truth, out = work / "truth.json", work / "pick"
    row: dict = {"seed": seed}
    made = _run("cell.cli", "world", "--seed", str(seed), "--out", str(world))
    if made.returncode != 0:
        return {**row, "status": "world-failed", "reason": _why(made)}
    endpoint = free_loopback_endpoint()
    camera = ("--ros-camera", "/camera", "--ros-endpoint", endpoint)
    cell = subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--world", str(world), "--endpoint",
         endpoint, "--camera", "--camera-rate", str(CAMERA_RATE), "--report", str(truth)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        if "listening" not in (cell.stdout.readline() if cell.stdout else ""):
            return {**row, "status": "cell-failed", "reason": "cell serve did not start"}
        steps = [
            ("twin.cli", "calibrate", *camera, "--board-origin", BOARD_ORIGIN, "--out", str(cal)),
            ("twin.cli", "capture", *camera, "--calibration", str(cal), "--out", str(cap),
             "--rerun", "off"),
        ]  # fmt: skip
        for step in steps:
            proc = _run(*step)
            if proc.returncode != 0:
                return {**row, "status": f"{step[1]}-failed", "reason": _why(proc)}
        pick = _run(
            "control.cli", "pick", "--driver", "sim", "--connect", endpoint,
            "--scene", str(cap / "scene.json"), "--out", str(out), "--rerun", "off",
        )  # fmt: skip
    finally:
        cell.send_signal(signal.SIGTERM)
        cell.wait(30)
    if not truth.is_file():
        return {**row, "status": "cell-failed", "reason": f"cell serve exited {cell.returncode}"}
    report = json.loads(truth.read_text())
    true_pose = np.asarray(report["camera"]["T_world_camera"])
    mm, deg = pose_error(true_pose, load_calibration(cal).world_T_camera)
    row |= {"calibration_error_mm": mm, "calibration_error_deg": deg}
    result = json.loads((out / "pick.json").read_text()) if (out / "pick.json").is_file() else {}
    rose = report["objects"]["target"]["rose_mm"]
    if (pregrasp := pregrasp_error(report)) is not None:
        row |= {"pregrasp_error_mm": pregrasp[0], "pregrasp_error_deg": pregrasp[1]}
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
    pre = [r for r in rows if "pregrasp_error_mm" in r]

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
        "world_pregrasp_error_mm": median("pregrasp_error_mm", pre),
        "world_pregrasp_error_deg": median("pregrasp_error_deg", pre),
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
