"""Real RGBD frames from ../shared/rgbd (development data, not shipped): skipped without it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception.external import graspnet_demo_to_folder, m2t2_frame, osd_to_folder
from perception.overlay import silhouette
from perception.pipeline import PerceptionConfig, perceive, perceive_frames

from .conftest import ROOT

GRASPNET = ROOT.parent / "shared" / "rgbd" / "6dof_graspnet_demo"
OSD = ROOT.parent / "shared" / "rgbd" / "osd_uoais_sample"
pytestmark = pytest.mark.skipif(not GRASPNET.is_dir(), reason="../shared/rgbd is not present")


def _iou(a, b) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.mark.parametrize("name", ["cheezit", "sugar", "cylinder", "pepper"])
def test_fitted_object_covers_the_true_object_pixels(tmp_path: Path, name: str) -> None:
    """The fitted primitive's silhouette overlaps the object's true pixels with IoU >= 0.8."""
    mask = graspnet_demo_to_folder(GRASPNET / f"{name}.npy", tmp_path / name)
    p = perceive(tmp_path / name)
    assert p.fits, "no object found"
    assert max(_iou(silhouette(p, i), mask) for i in range(len(p.fits))) >= 0.8


def test_open_mug_is_found_as_a_cylinder(tmp_path: Path) -> None:
    """The blue mug has no flat top (open, tapered, a handle): the second pass finds it.

    One cylinder cannot cover a tapered mug and its handle: IoU 0.77 is what it reaches, so
    the bound here is 0.75; its height above the table is 0.117 m (the frame's README).
    """
    mask = graspnet_demo_to_folder(GRASPNET / "blue_mug.npy", tmp_path / "mug")
    p = perceive(tmp_path / "mug")
    assert [f.kind for f in p.fits] == ["cylinder"]
    assert abs(p.fits[0].size[2] - 0.117) < 0.010
    assert _iou(silhouette(p, 0), mask) >= 0.75


def test_sugar_box_height(tmp_path: Path) -> None:
    """The Domino sugar box (YCB 004) stands 0.175 m tall, within 10 mm."""
    graspnet_demo_to_folder(GRASPNET / "sugar.npy", tmp_path / "sugar")
    p = perceive(tmp_path / "sugar")
    assert len(p.fits) == 1 and p.fits[0].kind == "box"
    assert abs(p.fits[0].size[2] - 0.175) < 0.010


@pytest.mark.parametrize("name", ["learn6", "test42", "test50", "test63", "test64"])
def test_clutter_gives_a_valid_scene_and_the_same_one_every_run(tmp_path: Path, name: str) -> None:
    """Stacked and cluttered OSD frames give a valid scene, the same fits on 5 runs.

    learn6 gives its two boxes.
    """
    osd_to_folder(OSD / "image_color" / f"{name}.png", OSD / "disparity" / f"{name}.png", tmp_path)
    runs = [perceive(tmp_path) for _ in range(5)]
    p = runs[0]
    assert p.scene.objects and all(min(f.size) > 0.005 for f in p.fits)
    for other in runs[1:]:
        assert len(other.fits) == len(p.fits)
        for a, b in zip(p.fits, other.fits, strict=True):
            assert a.kind == b.kind and np.allclose(a.center, b.center, atol=1e-9)
    if name == "learn6":
        assert [f.kind for f in p.fits] == ["box", "box"]


M2T2 = ROOT.parent / "shared" / "rgbd" / "m2t2_real_world"


@pytest.mark.skipif(not M2T2.is_dir(), reason="the M2T2 frames are not present")
@pytest.mark.parametrize("name", ["00", "01"])
def test_a_wide_hd_cell_frame_gives_the_same_scene_every_run(name: str) -> None:
    """1280x720, a robot and a room behind the table: 3 runs, the same fits to the nanometre.

    open3d's RANSAC is parallel; the table's refinement makes its plane a fixed point.
    """
    cell = m2t2_frame(M2T2 / name)
    cfg = PerceptionConfig(workspace=cell.workspace)
    runs = [perceive_frames([cell.frame], cfg, name, cell.world_T_camera) for _ in range(3)]
    labelled = len([v for v in np.unique(cell.labels) if v != 0])
    assert 0 < len(runs[0].fits) <= labelled + 1
    for other in runs[1:]:
        assert [f.kind for f in other.fits] == [f.kind for f in runs[0].fits]
        for a, b in zip(runs[0].fits, other.fits, strict=True):
            assert np.allclose(a.center, b.center, atol=1e-9) and np.allclose(a.size, b.size)


@pytest.mark.skipif(not M2T2.is_dir(), reason="the M2T2 frames are not present")
@pytest.mark.parametrize("name", ["00", "01"])
def test_every_object_on_a_wide_hd_cell_table_is_scored_by_its_mask_points(name: str) -> None:
    """bench/cell.py's score on the labelled HD cell frames (one fit holds 80 % of an object).

    The toy aeroplane, labelled in four parts, is one object and one envelope. In frame 00
    the cable coil hidden behind the mustard bottle is in the bottle's envelope (both merged,
    one box around several); in frame 01 the robot holds the granola box 0.23 m above the
    table (held) and the cable coil is missed. The Cheez-It box, seen from its side with little
    of its top, is a fitted box in both (from all its points); the one spurious fit is the
    Franka's base on the back table.
    """
    from bench.cell import M2T2_OBJECTS, score

    cell = m2t2_frame(M2T2 / name)
    p = perceive_frames(
        [cell.frame], PerceptionConfig(workspace=cell.workspace), name, cell.world_T_camera
    )
    s = score(cell.frame, cell.labels, M2T2_OBJECTS[name], p)
    assert s["labelled"] == (9 if name == "00" else 8), s
    assert s["matched_once"] == 7, s
    assert s["boxes_around_several"] == (1 if name == "00" else 0), s
    assert s["held"] == (1 if name == "01" else 0), s
    assert s["spurious"] <= 1, s
    cheezit = next(o for o in s["objects"] if o["object"] == ("102" if name == "00" else "101"))
    assert (cheezit["verdict"], cheezit["fit"], cheezit["kind"]) == ("once", "primitive", "box")
