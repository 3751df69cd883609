"""Training data from the twin: labels, reachability, view, eq. (1) labels, resume, errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from perception import scene_from_dict
from twin.avoid import hand_safety, world_elements
from twin.camera import intrinsics, project
from twin.dataset import VIEW_MARGIN, check_folder, generate, plan
from twin.goal import target_reference
from twin.kinematics import ArmKinematics
from twin.pose import apply_difference, pose_difference
from twin.shards import DatasetError, open_shards, shard_dir
from twin.world import World

from .conftest import ROOT

SIZE, SHARD = 8, 4


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> dict[str, Path]:
    """A tiny folder of every set, generated in this process."""
    root = tmp_path_factory.mktemp("data")
    out = {}
    for name in ("A", "B", "C", "heldout", "avoid", "fine"):
        out[name] = root / name
        generate(plan(out[name], name, SIZE, 0, 128, 96, SHARD), workers=1)
    return out


def _load(folder: Path, key: str) -> np.ndarray:
    return np.concatenate(
        [np.load(shard_dir(folder, i) / f"{key}.npy") for i in range(SIZE // SHARD)]
    )


def _scenes(folder: Path):
    """(scene, sample) for every sample of a folder, scenes rebuilt from the shard's JSON."""
    for i in range(SIZE // SHARD):
        d = shard_dir(folder, i)
        scenes = json.loads((d / "scenes.json").read_text())
        for k, s in enumerate(np.load(d / "scenes.npy")):
            yield scene_from_dict(scenes[s]), i * SHARD + k


@pytest.mark.parametrize("name", ["A", "B", "C", "heldout", "fine"])
def test_label_moves_pose_1_to_pose_2(sets, name):
    """Applying the label to pose 1 reaches pose 2 to 1e-6, and the poses are the FK of q."""
    poses, labels = _load(sets[name], "poses"), _load(sets[name], "labels")
    joints = _load(sets[name], "joints")
    kin = ArmKinematics()
    assert labels.shape == (SIZE, 6) and labels.dtype == np.float32
    for T, dx, q in zip(poses, labels, joints, strict=True):
        exact = pose_difference(T[0], T[1])
        np.testing.assert_allclose(apply_difference(T[0], exact), T[1], atol=1e-9)
        np.testing.assert_allclose(dx, exact, atol=1e-6)  # float32 storage
        for v in range(2):
            np.testing.assert_allclose(kin.pose(q[v]), T[v], atol=1e-6)


@pytest.mark.parametrize("name", ["A", "B", "C", "heldout", "avoid", "fine"])
def test_every_sample_reachable_collision_free_and_sees_target(sets, name):
    """Joints within limits, no robot contact, and the red cross's centre inside the margin."""
    joints = _load(sets[name], "joints")
    kin = ArmKinematics()
    for scene, n in _scenes(sets[name]):
        world = World(scene)
        k = intrinsics(world.model, world.camera_id, 128, 96)
        for q in joints[n]:
            assert kin.within_limits(q)
            world.set_arm(q)
            assert world.robot_contacts() == []
            u, v, z = project(target_reference(world), world.camera_pose(), k)[0]
            assert z > 0
            assert VIEW_MARGIN * 128 <= u <= 128 * (1 - VIEW_MARGIN)
            assert VIEW_MARGIN * 96 <= v <= 96 * (1 - VIEW_MARGIN)


def test_ranges_of_set_a(sets):
    """Set A's poses lie in their ranges: Range 1 at 150 mm ± 100 mm, Range 2b within 10 mm."""
    poses, pairs = _load(sets["A"], "poses"), _load(sets["A"], "pairs")
    heights = {0: (0.05, 0.25), 1: (0.05, 0.11)}  # above the target's centre [m]
    for scene, n in _scenes(sets["A"]):
        centre = np.asarray(scene.target.position)
        for v in range(2):
            offset = poses[n, v, :3, 3] - centre
            if pairs[n] == 0 or v == 0:
                lo, hi = heights[int(pairs[n])]
                assert lo - 1e-9 <= offset[2] <= hi + 1e-9
            else:  # Range 2b: within ±10 mm of the point 80 mm above the centre
                assert np.all(np.abs(offset - (0, 0, 0.08)) <= 0.010 + 1e-9)


def test_fine_pairs_end_in_range_2b_or_at_the_goal(sets):
    """Set fine: both views within Range 2b, and the second kind's Image 2 is the goal pose."""
    poses, pairs = _load(sets["fine"], "poses"), _load(sets["fine"], "pairs")
    assert set(pairs.tolist()) <= {0, 1}
    for scene, n in _scenes(sets["fine"]):
        above = np.asarray(scene.target.position) + (0, 0, 0.08)
        assert np.all(np.abs(poses[n, :, :3, 3] - above) <= 0.010 + 1e-6)
        if pairs[n] == 1:
            np.testing.assert_allclose(poses[n, 1, :3, 3], above, atol=1e-4)  # IK tolerance
            assert poses[n, 1, 2, 2] == pytest.approx(1.0, abs=1e-6)  # looking straight down


def test_avoid_labels_are_eq1_with_obstacles_70_to_120_mm_away(sets):
    """CNN_avoid labels equal eq. (1) at the stored hand pose; obstacles lie 70-120 mm away."""
    labels, joints = _load(sets["avoid"], "labels"), _load(sets["avoid"], "joints")
    assert labels.shape == (SIZE, 180)
    for scene, n in _scenes(sets["avoid"]):
        world = World(scene)
        world.set_arm(joints[n, 0])
        np.testing.assert_allclose(labels[n], hand_safety(world, world_elements(world)), atol=1e-6)
        hand = world.camera_pose()[:3, 3]
        for o in scene.objects:
            if o.role == "obstacle":
                d = np.hypot(*(np.asarray(o.position[:2]) - hand[:2]))
                assert 0.070 <= d <= 0.120


def test_images_are_uint8_views_of_the_target(sets):
    """Images are uint8 (N, V, H, W, 3) and show the white target with its red cross."""
    images = _load(sets["B"], "images")
    assert images.shape == (SIZE, 2, 96, 128, 3) and images.dtype == np.uint8
    red = (images[..., 0] > 150) & (images[..., 1] < 80) & (images[..., 2] < 80)
    assert red.reshape(SIZE * 2, -1).sum(1).min() > 20  # every view sees the cross


def test_resume_regenerates_only_missing_shards_identically(sets, tmp_path):
    """A deleted shard is the only one planned again, and it comes back byte for byte."""
    folder = tmp_path / "B"
    shutil.copytree(sets["B"], folder)
    before = np.load(shard_dir(folder, 1) / "images.npy")
    shutil.rmtree(shard_dir(folder, 1))
    with pytest.raises(DatasetError, match="1 of 2 shards missing"):
        check_folder(folder)
    tasks = plan(folder, "B", SIZE, 0, 128, 96, SHARD)
    assert [t.index for t in tasks] == [1]
    generate(tasks, workers=1)
    np.testing.assert_array_equal(np.load(shard_dir(folder, 1) / "images.npy"), before)
    assert check_folder(folder)["size"] == SIZE
    assert len(open_shards(folder)) == SIZE


def test_other_settings_refuse_to_resume(sets, tmp_path):
    """A folder made with another seed or image size is refused with the field named."""
    folder = tmp_path / "A"
    shutil.copytree(sets["A"], folder)
    with pytest.raises(DatasetError, match="seed is 0, this run asks 1"):
        plan(folder, "A", SIZE, 1, 128, 96, SHARD)
    with pytest.raises(DatasetError, match="width is 128, this run asks 64"):
        plan(folder, "A", SIZE, 0, 64, 48, SHARD)
    with pytest.raises(DatasetError, match="set 'D'"):
        plan(tmp_path / "D", "D", SIZE, 0, 128, 96, SHARD)


def test_parallel_workers_give_the_same_data(sets, tmp_path):
    """Two worker processes write the same shards as one process does."""
    folder = tmp_path / "B2"
    generate(plan(folder, "B", SIZE, 0, 128, 96, SHARD), workers=2)
    for i in range(SIZE // SHARD):
        for key in ("images", "labels", "joints"):
            np.testing.assert_array_equal(
                np.load(shard_dir(folder, i) / f"{key}.npy"),
                np.load(shard_dir(sets["B"], i) / f"{key}.npy"),
            )


def test_ray_writes_the_bytes_the_pool_writes(sets, tmp_path):
    """Ray with two workers writes every shard file byte for byte as one process does.

    A rerun generates nothing.
    """
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    args = ("dataset", "approach", "--set", "B", "--size", str(SIZE), "--shard-size", str(SHARD))
    r = _twin(*args, "--out", str(out), "--workers", "2", "--ray")
    assert r.returncode == 0, r.stderr
    assert f"{SIZE // SHARD} shards new, 0 kept" in r.stdout
    for i in range(SIZE // SHARD):
        files = sorted(p.name for p in shard_dir(sets["B"], i).iterdir())
        assert files == sorted(p.name for p in shard_dir(out, i).iterdir())
        for name in files:
            assert (shard_dir(out, i) / name).read_bytes() == (
                shard_dir(sets["B"], i) / name
            ).read_bytes(), (i, name)
    r = _twin(*args, "--out", str(out), "--ray")
    assert r.returncode == 0 and f"0 shards new, {SIZE // SHARD} kept" in r.stdout


def _twin(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "twin.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_cli_generates_and_resumes(tmp_path):
    """`twin dataset` writes the shards, and a rerun keeps them."""
    out = str(tmp_path / "x")
    args = ("dataset", "approach", "--set", "B", "--size", "3", "--out", out, "--workers", "1")
    r = _twin(*args)
    assert r.returncode == 0, r.stderr
    assert "1 shards new, 0 kept" in r.stdout
    r = _twin(*args)
    assert r.returncode == 0 and "0 shards new, 1 kept" in r.stdout


def test_cli_errors(tmp_path):
    """Bad flags give one line and exit 2."""
    r = _twin("dataset", "approach", "--set", "avoid", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "approach data has sets A, B, C, heldout" in r.stderr
    r = _twin("dataset", "walk", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "'walk' is not one of 'approach', 'avoid'" in r.stderr


def test_ray_from_an_interpreter_path_with_a_space_refuses_at_once(tmp_path):
    """The venv reached through a folder with a space: --ray is one line and exit 2 at once.

    Ray's local workers never start from such an interpreter; before, the command hung until
    killed. The process pool from the same interpreter still works.
    """
    venv = Path(sys.prefix)
    spaced = tmp_path / "with space"
    (spaced / "bin").mkdir(parents=True)
    (spaced / "lib").symlink_to(venv / "lib")
    (spaced / "pyvenv.cfg").write_text((venv / "pyvenv.cfg").read_text())
    (spaced / "bin" / "python").symlink_to(venv / "bin" / "python")
    args = ("dataset", "approach", "--set", "B", "--size", str(SHARD), "--shard-size", str(SHARD))
    run = [str(spaced / "bin" / "python"), "-m", "twin.cli", *args]
    r = subprocess.run(
        [*run, "--out", str(tmp_path / "ray"), "--ray"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "interpreter whose path has a space" in r.stderr
    assert not (tmp_path / "ray").exists()
    r = subprocess.run(
        [*run, "--out", str(tmp_path / "pool")], capture_output=True, text=True, timeout=120,
        cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
