"""``twin capture`` end to end, and its refusals: exit 2, one line, nothing written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from twin.capture import OUTPUTS
from twin.goal import GOAL_STANDOFF

from .conftest import EXAMPLE_SCENE, ROOT


def run_twin(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-m", "twin.cli", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_capture_writes_every_output(tmp_path: Path, arm_kinematics, example_scene) -> None:
    """The example scene gives all five files; the goal is 80 mm above the target, looking down."""
    out = tmp_path / "cap"
    proc = run_twin(
        "capture", "--scene", str(EXAMPLE_SCENE), "--out", str(out), "--size", "320x240"
    )
    assert proc.returncode == 0, proc.stderr
    assert "goal image:" in proc.stdout and str(out / "goal.png") in proc.stdout
    assert sorted(p.name for p in out.iterdir()) == sorted([*OUTPUTS, "capture.rrd"])
    for name in ("goal.png", "current.png"):
        img = np.asarray(Image.open(out / name))
        assert img.shape == (240, 320, 3) and img.std() > 5
    meta = json.loads((out / "meta.json").read_text())
    assert meta["camera"]["width"] == 320 and meta["camera"]["fx"] > 0
    goal_T = np.array(meta["goal"]["camera_pose"])
    np.testing.assert_allclose(arm_kinematics.pose(meta["goal"]["joint_angles"]), goal_T, atol=1e-5)
    target = np.array(example_scene.target.position)
    np.testing.assert_allclose(goal_T[:3, 3], target + (0, 0, GOAL_STANDOFF), atol=1e-5)
    np.testing.assert_allclose(goal_T[:3, 2], (0, 0, 1), atol=1e-6)
    # the camera x axis (the closing direction) lies across the box's short side (its x, yaw 15 deg)
    assert abs(goal_T[:3, 0] @ (np.cos(np.radians(15)), np.sin(np.radians(15)), 0)) > 1 - 1e-6
    assert json.loads((out / "scene.json").read_text())["objects"][0]["id"] == "target"
    assert "<mujoco" in (out / "twin.xml").read_text()


def test_goal_image_shows_the_cross_at_the_centre(tmp_path: Path) -> None:
    """At the goal the red cross sits in the middle of the wrist view."""
    out = tmp_path / "cap"
    assert run_twin("capture", "--out", str(out), "--preset", "cpu").returncode == 0
    rgb = np.asarray(Image.open(out / "goal.png")).astype(int)
    assert rgb.shape == (96, 128, 3)
    red = (rgb[..., 0] > 150) & (rgb[..., 1] < 100) & (rgb[..., 2] < 100)
    v, u = np.nonzero(red)
    assert abs(u.mean() - 63.5) < 1.5 and abs(v.mean() - 47.5) < 1.5


def test_capture_uses_a_given_joint_state(tmp_path: Path) -> None:
    """current.png follows --joint-state; an unknown joint is refused by name."""
    state = tmp_path / "q.json"
    state.write_text(json.dumps({"LARM_JOINT0": 0.2}))
    out = tmp_path / "cap"
    assert run_twin("capture", "--out", str(out), "--joint-state", str(state)).returncode == 0
    meta = json.loads((out / "meta.json").read_text())
    names = meta["current"]["joint_names"]
    assert meta["current"]["joint_angles"][names.index("LARM_JOINT0")] == pytest.approx(0.2)
    state.write_text(json.dumps({"LARM_JOINT9": 0.2}))
    proc = run_twin("capture", "--out", str(tmp_path / "bad"), "--joint-state", str(state))
    assert proc.returncode == 2 and "unknown joint 'LARM_JOINT9'" in proc.stderr


BAD_SCENES = {
    "not-json": ("{ this is not json", r"not valid JSON"),
    "unknown-field": (
        lambda s: s["objects"][0].update(colour="red"),
        r"objects\[0\]\.colour: unknown field",
    ),
    "negative-size": (
        lambda s: s["objects"][0].update(size=[0.05, -0.1, 0.04]),
        r"objects\[0\]\.size\[1\] = -0\.1",
    ),
    "below-table": (
        lambda s: s["objects"][1].update(position=[0.36, 0.07, -0.09]),
        r"below the table top",
    ),
    "out-of-reach": (
        lambda s: (
            s["table"].update(center=[1.0, 0.1]),
            s["objects"][0].update(position=[1.1, 0.18, -0.10]),
            s["objects"][1].update(position=[0.95, 0.0, -0.06]),
        ),
        r"objects\[0\] \(target\) .* not reachable",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_bad_scene_exits_2_with_one_line_and_writes_nothing(tmp_path: Path, case: str) -> None:
    """Corrupt, malformed and impossible scenes: one line on stderr, exit 2, no output folder."""
    edit, pattern = BAD_SCENES[case]
    path = tmp_path / "scene.json"
    if isinstance(edit, str):
        path.write_text(edit)
    else:
        scene = json.loads(EXAMPLE_SCENE.read_text())
        edit(scene)
        path.write_text(json.dumps(scene))
    out = tmp_path / "out"
    proc = run_twin("capture", "--scene", str(path), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    import re

    assert re.search(pattern, lines[0]), lines[0]
    assert not out.exists()
    assert not list(tmp_path.glob(".out.staging-*"))


def test_a_failed_capture_leaves_a_previous_one_intact(tmp_path: Path) -> None:
    """Re-running into a folder with a bad scene keeps the earlier files unchanged."""
    out = tmp_path / "cap"
    assert run_twin("capture", "--out", str(out), "--preset", "cpu").returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    bad = tmp_path / "bad.json"
    bad.write_text("[]")
    assert run_twin("capture", "--scene", str(bad), "--out", str(out)).returncode == 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_bad_options_are_bad_input_and_a_bug_is_not(tmp_path: Path, monkeypatch) -> None:
    """A bad --target or two sources: one line, exit 2.

    A ValueError from inside perception (a numerical bug) is not bad input: it leaves as
    itself, exit 1, and nothing is written.
    """
    from typer.testing import CliRunner

    import perception.pipeline
    from twin.cli import app

    folder = str(ROOT / "fixtures" / "rgbd" / "single_box")
    out = tmp_path / "p"
    runner = CliRunner()
    for args, says in (
        (["--target", "bogus"], "--target 'bogus': use colour, largest, index:N or pixel:U,V"),
        (["--realsense"], "give exactly one of --rgbd, --realsense, --recording, --ros-camera"),
    ):
        bad = runner.invoke(app, ["perceive", "--rgbd", folder, *args, "--out", str(out)])
        assert bad.exit_code == 2 and bad.output.strip() == f"error: {says}", bad.output
    assert not out.exists()

    def broken(*args, **kwargs):
        raise ValueError("operands could not be broadcast together with shapes (3,) (4,)")

    monkeypatch.setattr(perception.pipeline, "fit_objects", broken)
    result = runner.invoke(app, ["perceive", "--rgbd", folder, "--out", str(out)])
    assert result.exit_code == 1 and isinstance(result.exception, ValueError), result.output
    assert not (out / "scene.json").exists()
