"""Real frames without a calibration: does each give a twin, and does the twin's pick grasp?

Usage: .venv/bin/python bench/twins.py [--json bench/results/twins.json]

Every real frame beside the repository (../shared/rgbd, skipped when absent: the 6-DOF GraspNet
demo tables, the OSD clutter, the M2T2 robot cell with its pose left out) is written as a scene
folder with no camera pose and run as a user would: ``twin capture --rgbd DIR``, then, when a
twin came out, ``control pick --scene DIR/scene.json`` (learned servo, embedded mock arm; the
twin's physics judges the grasp). Per frame: the objects, the target, the twin or why not, the
pick or why not.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from perception.external import graspnet_demo_to_folder, m2t2_frame, osd_to_folder  # noqa: E402
from perception.files import write_json as write_camera  # noqa: E402

SHARED = ROOT.parent / "shared" / "rgbd"


def _m2t2_without_pose(folder: Path, out: Path) -> None:
    cell = m2t2_frame(folder)
    out.mkdir(parents=True)
    Image.fromarray(cell.frame.color).save(out / "color.png")
    depth = np.round(np.nan_to_num(cell.frame.depth) * 1000).astype(np.uint16)
    Image.fromarray(depth).save(out / "depth.png")
    write_camera(out / "camera.json", cell.frame.camera.model_dump(exclude_none=True))


def frames(into: Path) -> list[tuple[str, Path]]:
    """Every real frame present, as (name, scene folder without a camera pose)."""
    out = []
    for npy in sorted((SHARED / "6dof_graspnet_demo").glob("*.npy")):
        graspnet_demo_to_folder(npy, into / npy.stem)
        out.append((f"graspnet/{npy.stem}", into / npy.stem))
    osd = SHARED / "osd_uoais_sample"
    for color in sorted((osd / "image_color").glob("*.png")):
        osd_to_folder(color, osd / "disparity" / color.name, into / color.stem)
        out.append((f"osd/{color.stem}", into / color.stem))
    for folder in sorted((SHARED / "m2t2_real_world").glob("[0-9][0-9]")):
        _m2t2_without_pose(folder, into / f"m2t2_{folder.name}")
        out.append((f"m2t2/{folder.name}", into / f"m2t2_{folder.name}"))
    return out


def _run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args], capture_output=True, text=True, cwd=ROOT
    )


def _error(proc: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error: ")]
    text = lines[-1].removeprefix("error: ") if lines else proc.stderr.strip()[-200:]
    return text.split(" (perception's overlay")[0].split(": ", 1)[-1]


def run_frame(name: str, folder: Path, work: Path) -> dict:
    """One frame through `twin capture` and, when it gives a twin, `control pick`."""
    out = work / "capture" / folder.name
    cap = _run("twin.cli", "capture", "--rgbd", str(folder), "--out", str(out))
    row: dict = {"frame": name, "twin": cap.returncode == 0}
    if (out / "scene.json").is_file():
        scene = json.loads((out / "scene.json").read_text())
        target = next(o for o in scene["objects"] if o["role"] == "target")
        row["objects"] = len(scene["objects"])
        row["envelopes"] = sum(o.get("fit") == "envelope" for o in scene["objects"])
        row["target"] = f"{target['kind']} {target.get('fit', '')}".strip()
    if cap.returncode != 0:
        row["why"] = _error(cap)
        return row
    pick_dir = work / "pick" / folder.name
    pick = _run(
        "control.cli", "pick", "--scene", str(out / "scene.json"), "--out", str(pick_dir),
        "--rerun", "off",
    )  # fmt: skip
    result = json.loads((pick_dir / "pick.json").read_text()) if pick_dir.is_dir() else {}
    row["pick"] = result.get("status", f"exit {pick.returncode}")
    row["why"] = result.get("reason") or (_error(pick) if pick.returncode else "")
    return row


def table(result: dict) -> str:
    """The printed table of a result."""
    rows = result["rows"]
    if not rows:
        return "real frames: not present beside the repository"
    lines = [
        "real frames without a calibration: twin capture --rgbd, then control pick --scene",
        f"  {'frame':>18} {'objects':>7} {'envelopes':>9} {'target':>18} {'twin':>4} "
        f"{'pick':>12}  why",
    ]
    for r in rows:
        lines.append(
            f"  {r['frame']:>18} {r.get('objects', '-')!s:>7} {r.get('envelopes', '-')!s:>9} "
            f"{r.get('target', '-'):>18} {'yes' if r['twin'] else 'no':>4} "
            f"{r.get('pick', '-'):>12}  {r.get('why', '')[:110]}"
        )
    twins = sum(r["twin"] for r in rows)
    grasped = sum(r.get("pick") == "grasped" for r in rows)
    lines.append(f"  {twins}/{len(rows)} frames gave a twin, {grasped}/{len(rows)} a grasp")
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "twins.json")
    args = parser.parse_args()
    rows = []
    if SHARED.is_dir():
        with tempfile.TemporaryDirectory() as tmp:
            for name, folder in frames(Path(tmp) / "frames"):
                rows.append(run_frame(name, folder, Path(tmp)))
                print(table({"rows": rows}).splitlines()[-2], flush=True)
    print(table(write_json(args.json, {"benchmark": "twins", "rows": rows})))


if __name__ == "__main__":
    main()
