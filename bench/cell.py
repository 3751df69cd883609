"""The real cell's front end: recordings, calibration, labelled real frames.

Usage: .venv/bin/python bench/cell.py [--json bench/results/cell.json]

* Recording playback: each RGBD fixture written to a .db3 through the SDK's software device
  and played back through the live-camera path: worst difference to the folder's scene, time.
* Calibration: a ChArUco board on the table rendered by the twin (1280x720, blur, noise) from
  random camera poses: error against truth and time per frame.
* Labelled real frames (../shared/rgbd beside the repository, skipped when absent): the M2T2
  robot cell at 1280x720 (00, 01) and the 6-DOF GraspNet demo tables at 640x480: time per
  stage, and per frame each labelled object matched once, merged, split or missed by its mask
  points, envelopes, boxes around several objects, primitives fitted to box- and
  cylinder-shaped objects and their size error, spurious fits (the robot, the room); see
  :func:`score`.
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
from perception.external import graspnet_demo_to_folder, m2t2_frame  # noqa: E402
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
#: One fit matches an object when it holds this share of the object's points...
HOLDS = 0.8
#: ... and at most this share of the labelled points it holds are another object's.
OTHERS = 0.2
#: A fit holding this share of each of two or more objects is a box around several.
SEVERAL = 0.5

#: What each labelled object is, by our look at the frames: "box" and "cylinder" are the
#: shapes a primitive should fit; a tuple of labels is one thing the set labels in parts (the
#: M2T2 toy aeroplane's fuselage, wings and tail). Unlisted labels are "other".
M2T2_OBJECTS = {
    "00": {101: "box", 102: "box", 107: "cylinder", (106, 110, 111, 112): "other"},
    "01": {101: "box", 104: "cylinder", 109: "box", (108, 110, 111, 112): "other"},
}
GRASPNET = M2T2.parent / "6dof_graspnet_demo"
GRASPNET_OBJECTS = {
    "cheezit": "box",
    "sugar": "box",
    "cylinder": "cylinder",
    "pepper": "cylinder",
    "blue_mug": "cylinder",
}


def _inside(f, w: np.ndarray, margin: float = 0.01) -> np.ndarray:
    """Which WAIST points ``w`` lie in fit ``f`` grown by ``margin``."""
    u = (w[:, :2] - f.center[:2]) @ yaw_matrix(f.yaw)[:2, :2]
    ok = np.abs(w[:, 2] - f.center[2]) <= f.size[2] / 2 + margin
    if f.kind == "cylinder":
        return ok & (np.linalg.norm(u, axis=1) <= f.size[0] / 2 + margin)
    return ok & np.all(np.abs(u) <= np.asarray(f.size[:2]) / 2 + margin, axis=1)


def _objects(labels: np.ndarray, shapes: dict) -> dict[tuple[int, ...], str]:
    """Each physical object as its labels, with its shape."""
    grouped = {k if isinstance(k, tuple) else (k,): v for k, v in shapes.items()}
    taken = {lab for k in grouped for lab in k}
    for lab in sorted(int(x) for x in np.unique(labels) if x != 0 and x not in taken):
        grouped[(lab,)] = "other"
    return dict(sorted(grouped.items()))


def _size_error(f, pts: np.ndarray, table_z: float) -> float:
    """Largest difference [mm] of a fit's extents to the object's measured ones.

    Measured along the fit's axes: the 2nd to 98th percentile of the object's points in the
    table plane (a cylinder's diameter: the wider of the two) and its 98th percentile height.
    """
    u = (pts[:, :2] - f.center[:2]) @ yaw_matrix(f.yaw)[:2, :2]
    ext = np.percentile(u, 98, axis=0) - np.percentile(u, 2, axis=0)
    if f.kind == "cylinder":
        ext = np.full(2, ext.max())
    height = np.percentile(pts[:, 2], 98) - table_z
    return float(np.abs(np.append(np.subtract(f.size[:2], ext), f.size[2] - height)).max() * 1000)


def score(frame, labels: np.ndarray, shapes: dict, p: Perceived) -> dict:
    """Labelled objects against fits, by the 3-D points each fit holds.

    Every valid pixel is put in WAIST; an object's points more than 1 cm above the table
    count. An object is matched once when one fit holds HOLDS of its points and at most OTHERS
    of that fit's labelled points are other objects'; merged when a fit holds SEVERAL of it
    and of another object; split when two or more fits hold a fifth of it each; missed
    otherwise. An object whose lowest points are HELD above the table hangs in the robot's
    hand (not on the table: perception leaves it to the robot). A fit is spurious when less
    than a quarter of the points it holds are labelled (the robot, the room).
    """
    cam, uv = back_project(frame)
    w = transform(p.table.world_T_camera, cam)
    lab = labels[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    above = w[:, 2] - p.table.height > 0.01
    holds = np.array([_inside(f, w) & above for f in p.fits]).reshape(len(p.fits), -1)
    objects = _objects(labels, shapes)
    mine = {k: np.isin(lab, k) & above for k in objects}
    held = [
        k
        for k, m in mine.items()
        if m.sum() == 0 or np.percentile(w[m, 2], 5) - p.table.height > HELD
    ]
    on = [k for k in objects if k not in held]
    share = {k: holds[:, mine[k]].mean(axis=1) if len(p.fits) else np.zeros(0) for k in on}
    several = [i for i in range(len(p.fits)) if sum(share[k][i] >= SEVERAL for k in on) >= 2]
    labelled = [lab[h & (lab > 0)] for h in holds]  # each fit's labelled points' labels
    rows = []
    for k in on:
        others = [float((~np.isin(held, k)).sum() / max(1, len(held))) for held in labelled]
        once = [i for i in range(len(p.fits)) if share[k][i] >= HOLDS and others[i] <= OTHERS]
        if any(share[k][i] >= SEVERAL for i in several):
            verdict = "merged"
        elif once:
            verdict = "once"
        elif (share[k] >= 0.2).sum() >= 2:
            verdict = "split"
        else:
            verdict = "missed"
        f = p.fits[once[0]] if verdict == "once" else None
        rows.append(
            {
                "object": "+".join(map(str, k)),
                "shape": objects[k],
                "verdict": verdict,
                "fit": f.made if f else None,
                "kind": f.kind if f else None,
                "size_error_mm": _size_error(f, w[mine[k]], p.table.height)
                if f and f.made == "primitive"
                else None,
            }
        )
    spurious = sum(1 for h in holds if h.sum() == 0 or (lab[h] > 0).mean() < 0.25)
    verdicts = [r["verdict"] for r in rows]
    shaped = [r for r in rows if r["shape"] != "other"]
    errors = [r["size_error_mm"] for r in rows if r["size_error_mm"] is not None]
    return {
        "labelled": len(rows),
        "held": len(held),
        "matched_once": verdicts.count("once"),
        "merged": verdicts.count("merged"),
        "split": verdicts.count("split"),
        "missed": verdicts.count("missed"),
        "envelopes": sum(1 for r in rows if r["fit"] == "envelope"),
        "boxes_around_several": len(several),
        "shaped": len(shaped),
        "shaped_as_primitive": sum(1 for r in shaped if r["fit"] == "primitive"),
        "max_size_error_mm": max(errors) if errors else None,
        "spurious": spurious,
        "fits": len(p.fits),
        "objects": rows,
    }


def _timed(frame, cfg, origin, pose, repeats):
    """``repeats`` runs of perception: the last one, every run's fit count, median stages."""
    runs = [perceive_frames([frame], cfg, origin, pose) for _ in range(repeats)]
    p = runs[-1]
    stage = {k: float(np.median([r.timings_ms[k] for r in runs])) for k in p.timings_ms}
    return p, len({len(r.fits) for r in runs}) == 1, stage


def real_cell(repeats: int) -> list[dict]:
    """Per labelled real frame: the score, whether every run gives the same fits, stage times.

    The M2T2 cell frames come with their camera pose and workspace; the GraspNet demo frames
    with neither (the table placed at the nominal pose), their object's mask from its cloud.
    """
    frames = []
    for folder in sorted(p for p in M2T2.glob("[0-9][0-9]") if p.is_dir()):
        cell = m2t2_frame(folder)
        frames.append(
            (
                f"m2t2/{folder.name}",
                cell.frame,
                cell.labels,
                M2T2_OBJECTS.get(folder.name, {}),
                PerceptionConfig(workspace=cell.workspace),
                cell.world_T_camera,
            )
        )
    with tempfile.TemporaryDirectory() as tmp:
        for name, shape in GRASPNET_OBJECTS.items():
            npy = GRASPNET / f"{name}.npy"
            if not npy.is_file():
                continue
            mask = graspnet_demo_to_folder(npy, Path(tmp) / name)
            frame = load_folder(Path(tmp) / name)[0]
            frames.append(
                (
                    f"graspnet/{name}",
                    frame,
                    mask.astype(np.uint8),
                    {1: shape},
                    PerceptionConfig(),
                    None,
                )
            )
    rows = []
    for name, frame, labels, shapes, cfg, pose in frames:
        try:
            p, stable, stage = _timed(frame, cfg, name, pose, repeats)
        except PerceptionError as err:
            rows.append({"frame": name, "error": str(err)})
            continue
        rows.append(
            {
                "frame": name,
                "resolution": f"{frame.color.shape[1]}x{frame.color.shape[0]}",
                **score(frame, labels, shapes, p),
                "same_count_every_run": stable,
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
        return "\n".join([*lines, "\nlabelled real frames: not present beside the repository"])
    lines += [
        "\nlabelled real frames (M2T2 cell: its camera pose and workspace; GraspNet demo: neither)",
        f"  {'frame':>18} {'res':>8} {'on table':>8} {'once':>4} {'merged':>6} {'split':>5} "
        f"{'missed':>6} {'envelope':>8} {'several':>7} {'primitive':>9} {'size mm':>7} "
        f"{'spurious':>8} {'held':>4} {'stable':>6} {'objects ms':>10} {'total ms':>8}",
    ]
    for r in result["real_cell"]:
        if "error" in r:
            lines.append(f"  {r['frame']:>18} {r['error']}")
            continue
        size = "-" if r["max_size_error_mm"] is None else f"{r['max_size_error_mm']:.1f}"
        lines.append(
            f"  {r['frame']:>18} {r['resolution']:>8} {r['labelled']:8d} {r['matched_once']:4d} "
            f"{r['merged']:6d} {r['split']:5d} {r['missed']:6d} {r['envelopes']:8d} "
            f"{r['boxes_around_several']:7d} "
            f"{str(r['shaped_as_primitive']) + '/' + str(r['shaped']):>9} {size:>7} "
            f"{r['spurious']:8d} {r['held']:4d} {'yes' if r['same_count_every_run'] else 'no':>6} "
            f"{r['timings_ms']['objects']:10.1f} {r['timings_ms']['total']:8.1f}"
        )
    lines.append("\n  per object (labels, shape by eye: verdict, how its fit was made, size error)")
    for r in result["real_cell"]:
        for o in r.get("objects", []):
            made = "" if o["fit"] is None else f" {o['fit']} {o['kind']}"
            err = "" if o["size_error_mm"] is None else f" {o['size_error_mm']:.1f} mm"
            lines.append(
                f"  {r['frame']:>18} {o['object']:>15} {o['shape']:>8}: {o['verdict']}{made}{err}"
            )
    lines += [
        f"  once: one fit holds {HOLDS:.0%} of the object's points, <= {OTHERS:.0%} of its "
        "labelled points another's;",
        f"  merged: a fit holds {SEVERAL:.0%} of it and of another (several: such fits); "
        "split: two fits hold a fifth each;",
        "  primitive: box- and cylinder-shaped objects matched once by a fitted primitive; size: "
        "largest extent error of those",
        "  against the object's measured extent; held: in the robot's hand, not on the table",
        "  target: every object once, 0 several, >= 80 % primitive, size <= 10 mm; "
        "1280x720 <= 200 ms, 640x480 <= 100 ms",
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
    real = real_cell(args.repeats) if M2T2.parent.is_dir() else []
    result = {"benchmark": "cell", "playback": pb, "calibration": cal, "real_cell": real}
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
