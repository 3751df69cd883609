"""The real cell's front end: recordings, calibration, HD real frames.

Usage: .venv/bin/python bench/cell.py [--json bench/results/cell.json]

* Recording playback: each RGBD fixture written to a .db3 through the SDK's software device
  and played back through the live-camera path: worst difference to the folder's scene, time.
* Calibration: a ChArUco board on the table rendered by the twin (1280x720, blur, noise) from
  random camera poses: error against truth and time per frame.
* Real HD cell frames (M2T2 real_world 00, 01; ../shared/rgbd, skipped when absent): time per
  stage at 1280x720, and per frame the labelled objects matched by exactly one fit, split
  between several, missed, and spurious fits (the robot, the room).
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
from perception.external import m2t2_frame  # noqa: E402
from perception.pipeline import PerceptionConfig, perceive_frames, project  # noqa: E402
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


def real_cell(repeats: int) -> list[dict]:
    rows = []
    for folder in sorted(p for p in M2T2.glob("[0-9][0-9]") if p.is_dir()):
        frame, pose, bounds, seg = m2t2_frame(folder)
        cfg = PerceptionConfig(workspace=bounds)
        try:
            runs = [perceive_frames([frame], cfg, str(folder), pose) for _ in range(repeats)]
        except PerceptionError as err:
            rows.append({"frame": folder.name, "error": str(err)})
            continue
        p = runs[-1]
        labels = sorted(int(v) for v in np.unique(seg) if v != 0)
        hits: dict[int, int] = {}
        spurious = 0
        for f in p.fits:
            top = f.center + (0.0, 0.0, f.size[2] / 2)
            u, v = np.round(project(f.center, frame, p.table.world_T_camera)[0]).astype(int)
            ut, vt = np.round(project(top, frame, p.table.world_T_camera)[0]).astype(int)
            found = 0
            for uu, vv in ((u, v), (ut, vt)):
                if 0 <= vv < seg.shape[0] and 0 <= uu < seg.shape[1]:
                    patch = seg[max(vv - 4, 0) : vv + 5, max(uu - 4, 0) : uu + 5]
                    vals = patch[patch > 0]
                    if vals.size:
                        found = int(np.bincount(vals).argmax())
                        break
            if found:
                hits[found] = hits.get(found, 0) + 1
            else:
                spurious += 1
        stage = {k: float(np.median([r.timings_ms[k] for r in runs])) for k in p.timings_ms}
        rows.append(
            {
                "frame": folder.name,
                "labelled": len(labels),
                "matched_once": sum(1 for lab in labels if hits.get(lab) == 1),
                "split": sum(1 for lab in labels if hits.get(lab, 0) > 1),
                "missed": sum(1 for lab in labels if lab not in hits),
                "spurious": spurious,
                "fits": len(p.fits),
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
        f"  {'frame':>5} {'labelled':>8} {'matched 1x':>10} {'split':>5} {'missed':>6} "
        f"{'spurious':>8} {'stable':>6} {'objects ms':>10} {'total ms':>8}",
    ]
    for r in result["real_cell"]:
        if "error" in r:
            lines.append(f"  {r['frame']:>5} {r['error']}")
            continue
        lines.append(
            f"  {r['frame']:>5} {r['labelled']:8d} {r['matched_once']:10d} {r['split']:5d} "
            f"{r['missed']:6d} {r['spurious']:8d} "
            f"{'yes' if r['same_count_every_run'] else 'no':>6} "
            f"{r['timings_ms']['objects']:10.1f} {r['timings_ms']['total']:8.1f}"
        )
    lines.append("  target: every labelled object matched once, <= 1 spurious; <= 100 ms per frame")
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the tables and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "cell.json")
    parser.add_argument("--poses", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    pb = playback()
    cal = calibration(args.poses)
    real = real_cell(args.repeats) if M2T2.is_dir() else []
    result = {"benchmark": "cell", "playback": pb, "calibration": cal, "real_cell": real}
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
