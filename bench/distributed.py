"""Beyond one process: data generation on Ray against the process pool, DDP against one rank.

Usage: .venv/bin/python bench/distributed.py [--pairs 1500] [--json bench/results/distributed.json]

* Data: ``twin dataset approach --set fine`` of ``--pairs`` pairs (shards of 50) by the process
  pool and by a local Ray instance, at 1, 2 and (where the host has them) more workers: pairs
  per second, Ray's start-up and shutdown included (what a user waits for).
* Training: one epoch of CNN_approach (cpu preset) over the pool's pairs, global batch 64, in
  one process with every core and in 2 ranks (gloo) with half the cores each: the epoch's
  time (rank 0's validation included) per step, as a ratio to one process in the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402

TWIN = [sys.executable, "-m", "twin.cli"]
CONTROL = [sys.executable, "-m", "control.cli"]


def run_cli(cmd: list[str]) -> float:
    """Wall seconds of ``cmd``; its failure stops the benchmark."""
    t = time.perf_counter()
    done = subprocess.run(
        cmd, capture_output=True, text=True, env=os.environ | {"MUJOCO_GL": "egl"}
    )
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {done.stderr.strip().splitlines()[-1]}")
    return time.perf_counter() - t


def data_rows(pairs: int, root: Path) -> list[dict]:
    """Pairs per second of the pool and of Ray at each worker count."""
    counts = sorted({1, 2, os.cpu_count() or 1})
    rows = []
    for workers in counts:
        for engine in ("pool", "ray"):
            out = root / f"{engine}{workers}"
            cmd = [*TWIN, "dataset", "approach", "--set", "fine", "--size", str(pairs)]
            cmd += ["--shard-size", "50", "--workers", str(workers), "--out", str(out)]
            seconds = run_cli(cmd + (["--ray"] if engine == "ray" else []))
            rows.append({"engine": engine, "workers": workers, "seconds": seconds})
    return rows


def training_rows(data: Path, root: Path) -> list[dict]:
    """Seconds per step of one epoch in one process and in two ranks, same global batch."""
    rows = []
    for nproc in (1, 2):
        out = root / f"train{nproc}"
        cmd = [*CONTROL, "train", "approach", "--data", str(data), "--epochs", "1"]
        cmd += [
            "--batch-size",
            "64",
            "--val-fraction",
            "0",
            "--nproc",
            str(nproc),
            "--out",
            str(out),
        ]
        seconds = run_cli(cmd)
        state = json.loads((out / "checkpoint.json").read_text())["state"]
        steps = math.ceil(json.loads((out / "approach.json").read_text())["samples"]["train"] / 64)
        epoch_s = state["history"][0]["seconds"]
        rows.append({"ranks": nproc, "steps": steps, "epoch_s": epoch_s, "wall_s": seconds})
    return rows


def table(result: dict) -> str:
    """The printed tables of a result."""
    lines = [f"data generation: {result['pairs']} fine pairs (128x96), pairs per second"]
    lines.append(f"  {'workers':>7} {'pool':>8} {'ray':>8}   (Ray's start and shutdown included)")
    by = {(r["engine"], r["workers"]): result["pairs"] / r["seconds"] for r in result["data"]}
    for w in sorted({r["workers"] for r in result["data"]}):
        lines.append(f"  {w:>7} {by[('pool', w)]:8.1f} {by[('ray', w)]:8.1f}")
    lines.append("training: CNN_approach (cpu preset), one epoch, global batch 64")
    one = result["training"][0]["epoch_s"] / result["training"][0]["steps"]
    for r in result["training"]:
        step = r["epoch_s"] / r["steps"]
        lines.append(
            f"  {r['ranks']} rank(s): {step * 1000:7.1f} ms per step, {step / one:.2f}x one "
            f"process (same run), {r['wall_s']:.0f} s with start-up"
        )
    return "\n".join(lines)


def main() -> None:
    """Run both comparisons; print and write them."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=1500)
    parser.add_argument(
        "--json", type=Path, default=ROOT / "bench" / "results" / "distributed.json"
    )
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="twinservo-distributed-"))
    try:
        data = data_rows(args.pairs, root)
        train = training_rows(root / "pool1", root)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    result = {"benchmark": "distributed", "pairs": args.pairs, "data": data, "training": train}
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
