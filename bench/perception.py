"""Perception: time per stage on 640x480 frames, accuracy on every fixture and real frame.

Usage: .venv/bin/python bench/perception.py [--repeats 5] [--json bench/results/perception.json]
Fixtures run as ``twin capture --rgbd`` runs them (the self-filter first where the camera pose is
known). Target (issue 15): <= 50 ms per 640x480 frame on one core. Real frames come from
../shared/rgbd when it is present (development data, not shipped).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from perception import PerceptionError  # noqa: E402
from perception.external import graspnet_demo_to_folder, osd_to_folder  # noqa: E402
from perception.overlay import silhouette  # noqa: E402
from perception.pipeline import Perceived, perceive_frames  # noqa: E402
from perception.rgbd import load_folder  # noqa: E402
from twin.cell_camera import robot_mask  # noqa: E402

SHARED = ROOT.parent / "shared" / "rgbd"
STAGES = ("load", "self-filter", "cloud+motion", "table", "objects", "roles+scene", "total")


def perceive(folder: Path) -> Perceived:
    """Perception of ``folder`` as ``twin capture --rgbd`` runs it.

    With a camera pose the twin's self-filter first masks HIRO's own pixels (HIRO at home
    rendered from that pose); its time is the ``self-filter`` stage, part of the total.
    """
    t0 = time.perf_counter()
    frames = load_folder(folder)
    t1 = time.perf_counter()
    pose = frames[0].camera.T_world_camera
    exclude = None
    if pose is not None:
        exclude = robot_mask(frames[0].depth, frames[0].camera, np.asarray(pose), None)
    t2 = time.perf_counter()
    p = perceive_frames(
        frames, None, str(folder), None if pose is None else np.asarray(pose), exclude
    )
    p.timings_ms["load"] = (t1 - t0) * 1000
    p.timings_ms["self-filter"] = (t2 - t1) * 1000
    p.timings_ms["total"] += (t2 - t0) * 1000
    return p


def _yaw(q) -> float:
    return 2 * math.atan2(q[3], q[0])


def fixture_errors(folder: Path) -> dict:
    """Worst size, position and yaw error over the fixture's objects."""
    truth = json.loads((folder / "truth.json").read_text())
    p = perceive(folder)
    size = pos = yaw = 0.0
    kinds_ok = len(p.scene.objects) == len(truth["scene"]["objects"])
    for t in truth["scene"]["objects"]:
        f = min(
            p.scene.objects,
            key=lambda o: np.linalg.norm(np.subtract(o.position[:2], t["position"][:2])),
        )
        kinds_ok &= f.kind == t["kind"]
        want = t["size"] if t["kind"] == "box" else [2 * t["radius"], 2 * t["radius"], t["height"]]
        got = list(f.extents)
        swap = abs(got[0] - want[1]) < abs(got[0] - want[0]) and f.kind == "box"
        if swap:
            got[0], got[1] = got[1], got[0]
        size = max(size, float(np.max(np.abs(np.subtract(got, want)))))
        if not p.table.derived:
            pos = max(pos, float(np.linalg.norm(np.subtract(f.position, t["position"]))))
        if f.kind == "box":
            period = 90.0 if abs(want[0] - want[1]) < 0.005 else 180.0
            e = math.degrees(f.yaw + (math.pi / 2 if swap else 0) - _yaw(t["quaternion"]))
            yaw = max(yaw, abs((e + period / 2) % period - period / 2))
    n = p.table.world_T_camera[:3, :3] @ p.table.normal_cam
    return {
        "objects": len(p.scene.objects),
        "kinds_ok": bool(kinds_ok),
        "size_mm": 1000 * size,
        "position_mm": None if p.table.derived else 1000 * pos,
        "yaw_deg": yaw,
        "normal_deg": math.degrees(math.acos(min(1.0, n[2]))),
    }


def sequence(folder: Path, repeats: int) -> dict:
    """The camera-motion check on a sequence: time per registered frame, the bump's estimate.

    The ``cloud+motion`` stage of the whole sequence, less its clouds' own time (the stage of
    the first frame alone), per frame after the first.
    """
    bump = json.loads((folder / "truth.json").read_text())["bump"]
    frames = load_folder(folder)
    per_frame, moved = [], []
    for _ in range(repeats):
        alone = perceive_frames(frames[:1], None, str(folder)).timings_ms["cloud+motion"]
        p = perceive_frames(frames, None, str(folder))
        per_frame.append((p.timings_ms["cloud+motion"] - len(frames) * alone) / (len(frames) - 1))
        moved = [m for m in p.motions if m.frame >= bump["from_frame"]]
    return {
        "frames": len(frames),
        "ms_per_registered_frame": float(np.median(per_frame)),
        "bump_mm": 1000 * bump["translation_m"],
        "bump_deg": bump["rotation_deg"],
        "estimated_mm": [m.translation_mm for m in moved],
        "estimated_deg": [m.rotation_deg for m in moved],
    }


def real_frames(tmp: Path) -> list[dict]:
    """IoU and size on the 6-DOF GraspNet demo frames."""
    rows = []
    folder = SHARED / "6dof_graspnet_demo"
    for npy in sorted(folder.glob("*.npy")) if folder.is_dir() else []:
        mask = graspnet_demo_to_folder(npy, tmp / npy.stem)
        try:
            p = perceive(tmp / npy.stem)
        except PerceptionError as err:
            rows.append({"frame": npy.stem, "error": str(err)})
            continue
        ious = [
            float((silhouette(p, i) & mask).sum() / (silhouette(p, i) | mask).sum())
            for i in range(len(p.fits))
        ]
        best = int(np.argmax(ious))
        f = p.fits[best]
        rows.append(
            {
                "frame": npy.stem,
                "objects": len(p.fits),
                "kind": f.kind,
                "iou": ious[best],
                "height_mm": 1000 * f.size[2],
                "total_ms": p.timings_ms["total"],
            }
        )
    return rows


def clutter_frames(tmp: Path) -> list[dict]:
    """Objects found and time on the OSD frames (stacked and cluttered; no ground truth)."""
    rows = []
    folder = SHARED / "osd_uoais_sample"
    for color in sorted((folder / "image_color").glob("*.png")) if folder.is_dir() else []:
        osd_to_folder(color, folder / "disparity" / color.name, tmp / color.stem)
        try:
            p = perceive(tmp / color.stem)
        except PerceptionError as err:
            rows.append({"frame": color.stem, "error": str(err)})
            continue
        kinds = [f.kind for f in p.fits]
        rows.append(
            {
                "frame": color.stem,
                "objects": len(p.fits),
                "boxes": kinds.count("box"),
                "cylinders": kinds.count("cylinder"),
                "merged_or_unfitted": sum(f.confidence == 0 for f in p.fits),
                "total_ms": p.timings_ms["total"],
            }
        )
    return rows


def _frames(title: str, rows: list[dict], describe) -> list[str]:
    """One line per frame: its error, or ``describe(row)`` and the time."""
    lines = [f"\n{title}"] if rows else []
    for r in rows:
        text = r["error"] if "error" in r else f"{describe(r)}  {r['total_ms']:6.1f} ms"
        lines.append(f"  {r['frame']:>10}  {text}")
    return lines


def table(result: dict) -> str:
    """The printed tables of a result."""
    med, p90, seq = result["timings_ms"], result["timings_ms_p90"], result["sequence"]
    est = ", ".join(
        f"{mm:.2f} mm / {deg:.2f} deg"
        for mm, deg in zip(seq["estimated_mm"], seq["estimated_deg"], strict=True)
    )
    lines = [
        f"perception time per 640x480 frame, median over {result['frames_timed']} runs (ms)",
        *(f"  {s:>14} {med[s]:7.1f}  (p90 {p90[s]:6.1f})" for s in med),
        "  target: total <= 50 ms per frame on one core",
        f"\ncamera motion in a sequence (bump_sequence, {seq['frames']} frames): "
        f"{seq['ms_per_registered_frame']:.1f} ms per frame registered; the bump "
        f"({seq['bump_mm']:g} mm / {seq['bump_deg']:g} deg) estimated {est}",
        "\naccuracy on fixtures (worst object): tolerances 5 mm, 5 mm, 3 deg, 1 deg",
        f"  {'fixture':>17} {'objects':>7} {'kinds':>5} {'size mm':>8} {'pos mm':>7} "
        f"{'yaw deg':>7} {'normal':>6}",
    ]
    for name, a in result["fixtures"].items():
        pos = "n/a" if a["position_mm"] is None else f"{a['position_mm']:.1f}"
        lines.append(
            f"  {name:>17} {a['objects']:>7} {'ok' if a['kinds_ok'] else 'WRONG':>5} "
            f"{a['size_mm']:8.1f} {pos:>7} {a['yaw_deg']:7.2f} {a['normal_deg']:6.2f}"
        )
    if not result["real_frames"]:
        lines.append("\nreal frames: not present beside the repository, skipped")
    lines += _frames(
        "real frames (6-DOF GraspNet demo): IoU target >= 0.8, sugar height 175 +- 10 mm",
        result["real_frames"],
        lambda r: f"{r['kind']:>9} IoU {r['iou']:.3f} height {r['height_mm']:6.1f} mm",
    )
    lines += _frames(
        "clutter (OSD, no ground truth; merged: stacked or overlapping fits as one box)",
        result["clutter_frames"],
        lambda r: (
            f"{r['objects']:3d} objects ({r['boxes']} boxes, {r['cylinders']} cylinders, "
            f"{r['merged_or_unfitted']} merged or unfitted)"
        ),
    )
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the tables and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "perception.json")
    args = parser.parse_args()
    fixtures = sorted(
        p for p in (ROOT / "fixtures" / "rgbd").iterdir() if (p / "camera.json").is_file()
    )
    single = [f for f in fixtures if (f / "color.png").is_file()]
    timings = {s: [] for s in STAGES}
    for _ in range(args.repeats):
        for f in single:
            t = perceive(f).timings_ms
            for s in STAGES:
                timings[s].append(t[s])
    acc = {f.name: fixture_errors(f) for f in fixtures}
    seq = sequence(ROOT / "fixtures" / "rgbd" / "bump_sequence", args.repeats)
    with tempfile.TemporaryDirectory() as tmp:
        real = real_frames(Path(tmp))
        clutter = clutter_frames(Path(tmp))
    result = {
        "benchmark": "perception",
        "frames_timed": len(single) * args.repeats,
        "timings_ms": {s: float(np.median(v)) for s, v in timings.items()},
        "timings_ms_p90": {s: float(np.percentile(v, 90)) for s, v in timings.items()},
        "sequence": seq,
        "fixtures": acc,
        "real_frames": real,
        "clutter_frames": clutter,
    }
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
