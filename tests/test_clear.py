"""Clearing a table: the order the twin finds, and the cell's world emptied into the drop zone."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from control.clear import IN_ZONE, choose, slots
from control.embedded import free_loopback_endpoint
from perception import scene_from_dict
from twin.kinematics import ArmKinematics

from .conftest import ROOT, run_control


def _box(oid: str, x: float, y: float, size=(0.04, 0.06, 0.05), **extra) -> dict:
    z = -0.12 + size[2] / 2
    return {"id": oid, "kind": "box", "role": "obstacle", "size": list(size),
            "position": [x, y, z], "quaternion": [1, 0, 0, 0], **extra}  # fmt: skip


def test_the_least_obstructed_goes_first_and_what_cannot_be_taken_says_why(
    example_scene_dict: dict,
) -> None:
    """Two boxes 15 mm apart, one standing alone, one out of reach, an envelope, one in the zone.

    The lone box goes first (its nearest neighbour is farthest), then the pair; the one at
    (0.62, -0.25) is out of the left arm's reach and the envelope cannot be taken, each with
    the twin's reason; the box standing on a slot of the drop zone is not tried at all.
    """
    zone = slots((0.30, 0.38))
    d = dict(example_scene_dict)
    d["objects"] = [
        _box("pair_a", 0.40, 0.05, role="target"),
        _box("pair_b", 0.40, 0.05 + 0.06 + 0.015),  # 15 mm beside pair_a along y
        _box("alone", 0.34, -0.08),
        _box("far", 0.62, -0.25),
        _box("blob", 0.50, 0.25, size=(0.05, 0.05, 0.05), fit="envelope"),
        _box("dropped", *zone[0]),
    ]
    takes, left = choose(scene_from_dict(d), zone, ArmKinematics())
    assert [c.id for c in takes][0] == "alone"
    assert {c.id for c in takes} == {"alone", "pair_a", "pair_b"}
    assert takes[1].gap == pytest.approx(0.015, abs=1e-4)
    why = {item.id: item.reason for item in left}
    assert set(why) == {"far", "blob"}
    assert "not reachable" in why["far"] or "out of reach" in why["far"], why["far"]
    assert why["blob"].startswith("the hand cannot take it: an envelope")


def test_the_drop_zone_is_a_grid_of_slots_about_its_centre() -> None:
    """3 x 2 slots 110 mm apart about the centre, none nearer another than 110 mm."""
    zone = slots((0.32, 0.30))
    assert len(zone) == 6
    assert np.mean(zone, axis=0) == pytest.approx((0.32, 0.30))
    gaps = [math.dist(a, b) for i, a in enumerate(zone) for b in zone[i + 1 :]]
    assert min(gaps) == pytest.approx(0.11)


WHITE = [0.95, 0.95, 0.95, 1]
WORLD = {
    "board": {"origin": [0.22, 0.45], "yaw_deg": 0},
    "objects": [
        {"id": "white", "shape": "box", "size": [0.04, 0.08, 0.05], "position": [0.40, 0.10],
         "rgba": WHITE},
        {"id": "can", "shape": "cylinder", "radius": 0.025, "height": 0.10,
         "position": [0.45, -0.02]},
        {"id": "block", "shape": "box", "size": [0.04, 0.06, 0.05], "position": [0.42, 0.21],
         "yaw_deg": 30},
        {"id": "small", "shape": "box", "size": [0.04, 0.06, 0.05], "position": [0.36, 0.0]},
        {"id": "far", "shape": "box", "size": [0.04, 0.06, 0.05], "position": [0.60, -0.25]},
    ],
}  # fmt: skip


@pytest.mark.slow
def test_clear_empties_the_cells_table_into_the_drop_zone_but_what_is_out_of_reach(
    tmp_path: Path,
) -> None:
    """`control clear` against `cell serve --camera`, re-perceiving before every pick.

    The world's report: the four reachable objects stand on slots of the drop zone (within
    IN_ZONE of one), the robot touched nothing but what it picked; the fifth, out of reach,
    stands where it was, and clear.json names it with the twin's reason; exit 1.
    """
    world, report, cal = tmp_path / "world.json", tmp_path / "truth.json", tmp_path / "cal.json"
    world.write_text(json.dumps(WORLD))
    endpoint = free_loopback_endpoint()
    cell = subprocess.Popen(
        [sys.executable, "-m", "cell.cli", "serve", "--world", str(world), "--endpoint",
         endpoint, "--camera", "--camera-rate", "3", "--report", str(report)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    camera = ["--ros-camera", "/camera", "--ros-endpoint", endpoint]
    try:
        assert "listening" in cell.stdout.readline()
        calibrate = subprocess.run(
            [sys.executable, "-m", "twin.cli", "calibrate", *camera, "--board-origin",
             "0.22,0.45,0", "--out", str(cal)],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert calibrate.returncode == 0, calibrate.stderr
        proc = run_control(
            "clear", "--driver", "sim", "--connect", endpoint, *camera, "--calibration",
            str(cal), "--drop", "0.40,0.30", "--out", str(tmp_path / "clear"), timeout=900,
        )  # fmt: skip
    finally:
        cell.send_signal(signal.SIGTERM)
        cell.wait(30)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    truth = json.loads(report.read_text())
    zone = slots((0.40, 0.30))
    for oid in ("white", "can", "block", "small"):
        now = truth["objects"][oid]["now"]
        assert min(math.dist(now[:2], s) for s in zone) <= IN_ZONE, (oid, now)
    assert truth["objects"]["far"]["now"][:2] == pytest.approx([0.60, -0.25], abs=1e-3)
    picked = {"white", "can", "block", "small"}
    strays = [p for p in truth["collisions"]["pairs"] if p.split(" on ")[1] not in picked]
    assert strays == [], truth["collisions"]["pairs"]
    result = json.loads((tmp_path / "clear" / "clear.json").read_text())
    assert len(result["placed"]) == 4
    (left,) = result["left"]
    assert left["position"] == pytest.approx([0.60, -0.25], abs=0.005)
    assert "reach" in left["reason"], left["reason"]
    assert "left " in proc.stdout and "reach" in proc.stdout
