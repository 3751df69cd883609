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
    if case == "upside-down":  # both images turned 180 deg, the pose kept
        for name in ("color.png", "depth.png"):
            img = np.asarray(Image.open(folder / name))
            Image.fromarray(np.ascontiguousarray(img[::-1, ::-1])).save(folder / name)
        return r"T_world_camera: under this pose the camera is below the table"
    if case == "tilted-pose":  # the pose turned 20 deg about WAIST's x
        T = np.asarray(cam["T_world_camera"])
        c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
        T[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ T[:3, :3]
        cam["T_world_camera"] = T.tolist()
        (folder / "camera.json").write_text(json.dumps(cam))
        return r"T_world_camera: under this pose the table tilts 20\.0 deg from level"
    if case in ("depth-scale-100", "depth-scale-10000"):  # millimetres read as cm, as 0.1 mm
        cam["depth_scale"] = float(case.rsplit("-", 1)[1])
        (folder / "camera.json").write_text(json.dumps(cam))
        if case == "depth-scale-100":
            return (
                r"no table: only 0 valid depth points; depth seen 4\.\d+-9\.\d+ m .*100% beyond "
                r"max_range 1\.6 m\) at depth_scale 100 units per metre"
            )
        return (
            r"no object found on the table .*depth seen 0\.0\d+-0\.0\d+ m .* at depth_scale "
            r"10000 units per metre: a wrong depth_scale"
        )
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
        "upside-down",
        "tilted-pose",
        "depth-scale-100",
        "depth-scale-10000",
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


def _found(folder: Path, out: Path, truth_id: str) -> bool:
    """Whether the scene in ``out`` has an object within 4 mm of ``truth_id`` in the truth."""
    truth = json.loads((folder / "truth.json").read_text())["scene"]["objects"]
    (want,) = [o["position"] for o in truth if o["id"] == truth_id]
    scene = json.loads((out / "scene.json").read_text())
    return any(np.allclose(o["position"], want, atol=0.004) for o in scene["objects"])


def test_workspace_without_a_camera_pose_is_an_error(tmp_path: Path) -> None:
    """single_cylinder has no pose: a WAIST box cannot apply to it; refused, not ignored."""
    folder = ROOT / "fixtures" / "rgbd" / "single_cylinder"
    ws = "0,-0.5,-0.3,1,0.5,0.4"
    proc = run_twin("perceive", "--rgbd", str(folder), "--workspace", ws, "--out", str(tmp_path))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert "workspace: a workspace box is in WAIST and needs the camera's pose" in line


def test_half_the_depth_missing_warns_with_its_share_and_keeps_the_rest(tmp_path: Path) -> None:
    """target_obstacles with the depth of its left half zeroed: exit 0 and a warning.

    The warning gives the hole's share (at least half the image); the box on the right
    (obstacle_0 of its truth, pixels 423-520) is still found where the truth puts it.
    """
    import re

    folder = tmp_path / "scene"
    shutil.copytree(ROOT / "fixtures" / "rgbd" / "target_obstacles", folder)
    depth = np.asarray(Image.open(folder / "depth.png")).copy()
    depth[:, :320] = 0
    Image.fromarray(depth).save(folder / "depth.png")
    proc = run_twin("perceive", "--rgbd", str(folder), "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    (warning,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("warning: ")]
    share = re.search(r"(\d+)% of the depth image is one region without readings", warning)
    assert share and int(share.group(1)) >= 50, warning
    assert _found(folder, tmp_path / "out", "obstacle_0")


def test_an_off_centre_crop_is_accepted_and_sees_the_same_target(tmp_path: Path) -> None:
    """The right 280 columns of target_obstacles: the principal point 40.5 px left of the crop.

    The box inside it (obstacle_0 of its truth, pixels 423-520) is found where the whole
    frame's truth puts it.
    """
    folder = tmp_path / "crop"
    shutil.copytree(ROOT / "fixtures" / "rgbd" / "target_obstacles", folder)
    for name in ("color.png", "depth.png"):
        img = np.asarray(Image.open(folder / name))
        Image.fromarray(np.ascontiguousarray(img[:, 360:])).save(folder / name)
    cam = json.loads((folder / "camera.json").read_text())
    cam["width"], cam["cx"] = 280, cam["cx"] - 360
    (folder / "camera.json").write_text(json.dumps(cam))
    proc = run_twin("perceive", "--rgbd", str(folder), "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    assert _found(folder, tmp_path / "out", "obstacle_0")
