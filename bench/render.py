"""Wrist-camera render time at the preset sizes: median of 200 frames, table and JSON.

Usage: .venv/bin/python bench/render.py [--frames 200] [--json bench/results/render.json]
Targets (2-core CPU, Mesa llvmpipe): <= 2 ms at the cpu preset, <= 10 ms at 640x480.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the project before bench/ (bench/perception.py shadows it)

import numpy as np  # noqa: E402

from bench.results_io import write_json  # noqa: E402
from perception import load_scene  # noqa: E402
from twin.camera import CameraRenderer  # noqa: E402
from twin.examples import EXAMPLE_SCENE  # noqa: E402
from twin.robot import CAMERA_NAME  # noqa: E402
from twin.world import World  # noqa: E402

SIZES = [(128, 96, "cpu preset"), (320, 240, ""), (640, 480, "paper preset")]
TARGET_MS = {(128, 96): 2.0, (640, 480): 10.0}


def time_renders(world: World, width: int, height: int, frames: int) -> dict[str, float]:
    """Median and p90 of update_scene + render [ms], with the arm moving a little every frame."""
    rng = np.random.default_rng(0)
    q0 = world.arm_q
    out = {}
    with CameraRenderer(world.model, CAMERA_NAME, width, height) as cam:
        for kind in ("rgb", "depth"):
            render = cam.rgb if kind == "rgb" else cam.depth
            for _ in range(10):
                render(world.data)
            times = []
            for _ in range(frames):
                world.set_arm(q0 + rng.normal(0, 0.01, q0.size))
                t = time.perf_counter()
                render(world.data)
                times.append((time.perf_counter() - t) * 1000)
            out[f"{kind}_median_ms"] = float(np.median(times))
            out[f"{kind}_p90_ms"] = float(np.percentile(times, 90))
    world.set_arm(q0)
    return out


def table(result: dict) -> str:
    """The printed table of a result."""
    lines = [
        f"wrist-camera render, median of {result['frames']} frames (ms)",
        f"{'size':>9} {'rgb':>7} {'rgb p90':>8} {'depth':>7} {'target':>7}  note",
    ]
    for r in result["rows"]:
        target = f"{r['target_ms']:.1f}" if r["target_ms"] else "-"
        lines.append(
            f"{r['width']:>4}x{r['height']:<4} {r['rgb_median_ms']:7.2f} {r['rgb_p90_ms']:8.2f} "
            f"{r['depth_median_ms']:7.2f} {target:>7}  {r['note']}"
        )
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "render.json")
    args = parser.parse_args()
    world = World(load_scene(EXAMPLE_SCENE))
    rows = []
    for w, h, note in SIZES:
        r = time_renders(world, w, h, args.frames)
        target = TARGET_MS.get((w, h))
        rows.append({"width": w, "height": h, "note": note, "target_ms": target, **r})
    result = {"benchmark": "render", "frames": args.frames, "rows": rows}
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
