"""Bad RGBD folders: one line naming the file, exit 2, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from .conftest import ROOT, run_twin

SOURCE = ROOT / "fixtures" / "rgbd" / "single_box"


def _break(folder: Path, case: str) -> str:
    cam = json.loads((folder / "camera.json").read_text())
    if case == "missing-depth":
        (folder / "depth.png").unlink()
        return r"depth\.png: missing"
    if case == "corrupt-png":
        (folder / "color.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
        return r"color\.png: not a readable PNG"
    if case == "size-mismatch":
        Image.fromarray(np.zeros((240, 320), np.uint16)).save(folder / "depth.png")
        return r"depth\.png: 320x240 but color\.png is 640x480"
    if case == "zero-depth":
        Image.fromarray(np.zeros((480, 640), np.uint16)).save(folder / "depth.png")
        return r"depth\.png: no valid depth \(all zero\)"
    if case == "intrinsics":
        cam["width"] = 1280
        (folder / "camera.json").write_text(json.dumps(cam))
        return r"camera\.json: intrinsics are for 1280x480 but the images are 640x480"
    if case == "bad-camera-json":
        cam["fx"] = -5
        (folder / "camera.json").write_text(json.dumps(cam))
        return r"camera\.json: fx = -5: Input should be greater than 0"
    if case == "8-bit-depth":
        Image.fromarray(np.full((480, 640), 200, np.uint8)).save(folder / "depth.png")
        return r"depth\.png: expected 16-bit single-channel depth, got uint8"
    if case == "reflection":
        T = np.asarray(cam["T_world_camera"])
        T[:3, 0] *= -1  # a mirrored x axis: orthonormal, determinant -1
        cam["T_world_camera"] = T.tolist()
        (folder / "camera.json").write_text(json.dumps(cam))
        return r"camera\.json: T_world_camera = .*reflection \(determinant -1\.000\)"
    if case == "no-table":  # a cloud with no plane: every pixel at a random depth
        rng = np.random.default_rng(0)
        depth = rng.integers(400, 1500, (480, 640)).astype(np.uint16)
        Image.fromarray(depth).save(folder / "depth.png")
        return r"no table found: the largest plane holds \d+ of \d+ points"
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case",
    [
        "missing-depth",
        "corrupt-png",
        "size-mismatch",
        "zero-depth",
        "intrinsics",
        "bad-camera-json",
        "8-bit-depth",
        "reflection",
        "no-table",
    ],
)
def test_bad_folder_gives_one_line_and_exit_2(tmp_path: Path, case: str) -> None:
    """Each broken input names its file in one line; no output folder appears."""
    import re

    folder = tmp_path / "scene"
    shutil.copytree(SOURCE, folder)
    pattern = _break(folder, case)
    out = tmp_path / "out"
    proc = run_twin("capture", "--rgbd", str(folder), "--out", str(out), timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert re.search(pattern, lines[0]), lines[0]
    assert not out.exists()


def test_a_folder_without_scenes_is_an_error(tmp_path: Path) -> None:
    """An empty folder: the error says no scene folder was found."""
    proc = run_twin("capture", "--rgbd", str(tmp_path), timeout=120)
    assert proc.returncode == 2 and "no RGBD scene folder" in proc.stderr


def test_capture_rgbd_fixtures_as_typed(tmp_path: Path) -> None:
    """`twin capture --rgbd fixtures/` virtualises every fixture, each with an overlay."""
    out = tmp_path / "runs"
    proc = run_twin("capture", "--rgbd", "fixtures/", "--out", str(out), timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in ("single_box", "single_cylinder", "target_obstacles", "touching", "bump_sequence"):
        for f in ("scene.json", "goal.png", "overlay.png", "perception.json", "twin.xml"):
            assert (out / name / f).is_file(), (name, f)
    report = json.loads((out / "bump_sequence" / "perception.json").read_text())
    assert any(m["moved"] for m in report["camera_motion"])
