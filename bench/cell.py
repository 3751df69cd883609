"""The real cell's front end: recordings, calibration, HD real frames.

Usage: .venv/bin/python bench/cell.py [--json bench/results/cell.json]

* Recording playback: each RGBD fixture written to a .db3 through the SDK's software device
  and played back through the live-camera path: worst difference to the folder's scene, time.
* Calibration: a ChArUco board on the table rendered by the twin (1280x720, blur, noise) from
  random camera poses: error against truth and time per frame.
* Real HD cell frames (M2T2 real_world 00, 01; ../shared/rgbd, skipped when absent): time per
  stage at 1280x720, and per frame the labelled objects matched by exactly one fit, split
  between several, missed, and spurious fits (the robot, the room); see :func:`score`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from perception import PerceptionError  # noqa: E402
from perception.cloud import back_project, transform  # noqa: E402
from perception.external import CellFrame, m2t2_frame  # noqa: E402
from perception.geometry import yaw_matrix  # noqa: E402
from perception.pipeline import Perceived, PerceptionConfig, perceive_frames  # noqa: E402
from perception.realsense import read_recording, record_frames  # noqa: E402
from perception.rgbd import CameraJson, load_folder  # noqa: E402

M2T2 = ROOT.parent / "shared" / "rgbd" / "m2t2_real_world"


def playback() -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for folder in sorted((ROOT / "fixtures" / "rgbd").glob("*/truth.json")):
            folder = folder.parent
            frames = load_folder(folder)
            pose = np.asarray(json.loads((folder / "truth.json").read_text())["T_world_camera"])
            rec = record_frames(frames, Path(tmp) / f"{folder.name}.db3")
            t0 = time.perf_counter()
            played, _ = read_recording(rec)
            t_read = (time.perf_counter() - t0) * 1000
            a = {o.id: o for o in perceive_frames(frames, None, "f", pose).scene.objects}
            b = {o.id: o for o in perceive_frames(played, None, "r", pose).scene.objects}
            mm = max(
                max(
                    np.abs(np.subtract(o.position, b[k].position)).max(),
                    np.abs(np.subtract(o.extents, b[k].extents)).max(),
                )
                * 1000
                for k, o in a.items()
                if k in b
            )
            deg = max(
                [
                    abs((np.degrees(o.yaw - b[k].yaw) + 90) % 180 - 90)
                    for k, o in a.items()
                    if k in b and o.kind == "box"
                ]
                or [0.0]
            )
            rows.append(
                {
                    "fixture": folder.name,
                    "frames": len(played),
                    "same_ids": a.keys() == b.keys(),
                    "worst_mm": mm,
                    "worst_box_yaw_deg": deg,
                    "read_ms": t_read,
                }
            )
    return rows


def calibration(n: int) -> dict:
    from perception import scene_from_dict
    from perception.charuco import BoardSpec, board_pose, pose_error
    from twin.calibration import random_table_view

    truth = json.loads((ROOT / "fixtures/rgbd/single_box/truth.json").read_text())
    scene, board_spec = scene_from_dict(truth["scene"]), BoardSpec()
    camera = CameraJson(
        width=1280, height=720, fx=910.0, fy=910.0, cx=645.3, cy=361.8, depth_scale=1000.0
    )
    K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])
    rng = np.random.default_rng(11)
    errors, times = [], []
    for _ in range(n):
        board, truth_pose, img = random_table_view(rng, scene, board_spec, camera, -0.12)
        t0 = time.perf_counter()
        view = board_pose(img, K, None, board_spec, "render")
        times.append((time.perf_counter() - t0) * 1000)
        errors.append(pose_error(board @ np.linalg.inv(view.camera_T_board), truth_pose))
    e = np.array(errors)
    return {
        "poses": n,
        "resolution": f"{camera.width}x{camera.height}",
        "max_mm": float(e[:, 0].max()),
        "median_mm": float(np.median(e[:, 0])),
        "max_deg": float(e[:, 1].max()),
        "median_deg": float(np.median(e[:, 1])),
        "ms_per_frame": float(np.median(times)),
    }


#: A labelled object whose lowest points are this far above the table is held, not on it [m].
HELD = 0.10


def _inside(f, w: np.ndarray, margin: float = 0.01) -> np.ndarray:
    """Which WAIST points ``w`` lie in fit ``f`` grown by ``margin``."""
    u = (w[:, :2] - f.center[:2]) @ yaw_matrix(f.yaw)[:2, :2]
    ok = np.abs(w[:, 2] - f.center[2]) <= f.size[2] / 2 + margin
    if f.kind == "cylinder":
        return ok & (np.linalg.norm(u, axis=1) <= f.size[0] / 2 + margin)
    return ok & np.all(np.abs(u) <= np.asarray(f.size[:2]) / 2 + margin, axis=1)


def score(cell: CellFrame, p: Perceived) -> dict:
    """Labelled objects against fits, by the 3-D points each fit holds.

    Every valid pixel is put in WAIST; a labelled object's points more than 1 cm above the
    table count. An object is matched once when one fit holds at least half of its points
    and no other holds a quarter, split when two or more hold a quarter each, missed
    otherwise; merged counts objects whose fit also matches another. An object whose lowest
    points are HELD above the table hangs in the robot's hand (not on the table: perception
    leaves it to the robot). A fit is spurious when less than a quarter of the points it
    holds are labelled (the robot, the room).
    """
    cam, uv = back_project(cell.frame)
    w = transform(p.table.world_T_camera, cam)
    labels = cell.labels[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    above = w[:, 2] - p.table.height > 0.01
    holds = np.array([_inside(f, w) & above for f in p.fits]).reshape(len(p.fits), -1)
    rows, held, matched_by = [], [], {}
    for lab in sorted(int(x) for x in np.unique(cell.labels) if x != 0):
        mine = (labels == lab) & above
        if mine.sum() == 0 or np.percentile(w[mine, 2], 5) - p.table.height > HELD:
            held.append(lab)
            continue
        share = holds[:, mine].mean(axis=1) if len(p.fits) else np.zeros(0)
        big = np.flatnonzero(share >= 0.25)
        if len(big) >= 2:
            rows.append("split")
        elif len(big) == 1 and share[big[0]] >= 0.5:
            rows.append("once")
            matched_by[lab] = int(big[0])
        else:
            rows.append("missed")
    spurious = sum(1 for h in holds if h.sum() == 0 or (labels[h] > 0).mean() < 0.25)
    fits = list(matched_by.values())
    return {
        "labelled": len(rows),
        "held": len(held),
        "matched_once": rows.count("once"),
        "split": rows.count("split"),
        "missed": rows.count("missed"),
        "merged": sum(1 for i in fits if fits.count(i) > 1),
        "spurious": spurious,
        "fits": len(p.fits),
    }


def real_cell(repeats: int) -> list[dict]:
    """Per M2T2 frame: the score, whether every run gives the same fits, time per stage."""
    rows = []
    for folder in sorted(p for p in M2T2.glob("[0-9][0-9]") if p.is_dir()):
        cell = m2t2_frame(folder)
        cfg = PerceptionConfig(workspace=cell.workspace)
        try:
            runs = [
                perceive_frames([cell.frame], cfg, str(folder), cell.world_T_camera)
                for _ in range(repeats)
            ]
        except PerceptionError as err:
            rows.append({"frame": folder.name, "error": str(err)})
            continue
        p = runs[-1]
        stage = {k: float(np.median([r.timings_ms[k] for r in runs])) for k in p.timings_ms}
        rows.append(
            {
                "frame": folder.name,
                **score(cell, p),
                "same_count_every_run": len({len(r.fits) for r in runs}) == 1,
                "timings_ms": stage,
            }
        )
    return rows


def table(result: dict) -> str:
    """The printed tables of a result."""
    lines = [
        "recording playback (fixture -> .db3 -> SDK) vs the folder's scene",
        f"  {'fixture':>17} {'frames':>6} {'ids':>4} {'worst mm':>9} {'box yaw deg':>11} "
        f"{'read ms':>8}",
    ]
    for r in result["playback"]:
        lines.append(
            f"  {r['fixture']:>17} {r['frames']:6d} {'ok' if r['same_ids'] else 'NO':>4} "
            f"{r['worst_mm']:9.3f} {r['worst_box_yaw_deg']:11.3f} {r['read_ms']:8.1f}"
        )
    cal = result["calibration"]
    lines += [
        f"\nChArUco on the table, {cal['poses']} twin-rendered poses at {cal['resolution']} "
        "(blur 0.8 px, noise 3/255); target 1 mm / 0.1 deg",
        f"  max {cal['max_mm']:.3f} mm / {cal['max_deg']:.4f} deg, median "
        f"{cal['median_mm']:.3f} mm / {cal['median_deg']:.4f} deg, "
        f"{cal['ms_per_frame']:.1f} ms per frame",
    ]
    if not result["real_cell"]:
        return "\n".join([*lines, "\nreal HD cell frames: not present beside the repository"])
    lines += [
        "\nreal HD cell frames (M2T2 real_world, 1280x720, workspace = its scene_bounds)",
        f"  {'frame':>5} {'on table':>8} {'matched 1x':>10} {'split':>5} {'missed':>6} "
        f"{'merged':>6} {'spurious':>8} {'held':>4} {'stable':>6} {'objects ms':>10} "
        f"{'total ms':>8}",
    ]
    for r in result["real_cell"]:
        if "error" in r:
            lines.append(f"  {r['frame']:>5} {r['error']}")
            continue
        lines.append(
            f"  {r['frame']:>5} {r['labelled']:8d} {r['matched_once']:10d} {r['split']:5d} "
            f"{r['missed']:6d} {r['merged']:6d} {r['spurious']:8d} {r['held']:4d} "
            f"{'yes' if r['same_count_every_run'] else 'no':>6} "
            f"{r['timings_ms']['objects']:10.1f} {r['timings_ms']['total']:8.1f}"
        )
    lines += [
        "  target: every labelled object on the table matched once, <= 1 spurious; <= 100 ms",
        "  (matched: one fit holds half its points; merged: that fit also matches another object;",
        "  held: hangs in the robot's hand, not on the table)",
    ]
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the tables and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "cell.json")
    parser.add_argument("--poses", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    pb = playback()
    cal = calibration(args.poses)
    real = real_cell(args.repeats) if M2T2.is_dir() else []
    result = {"benchmark": "cell", "playback": pb, "calibration": cal, "real_cell": real}
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
