"""The paper preset on an accelerator: its servo step, and CNN_approach trained for a bounded time.

Usage: python bench/paper_training.py [--device cuda] [--minutes 5] [--pairs 2000]
       [--workers N] [--batch-size 32] [--work DIR] [--json bench/results/paper_cuda.json]

One prepared run for a machine with a GPU (the project installed there, ``MUJOCO_GL=egl``):

1. the servo step at the paper preset (640x480 renders, FlowNet-sized networks, untrained:
   the time is measured) with the networks on ``--device`` and on the CPU, in the same run;
2. ``--pairs`` Range 1 pairs at 640x480 (``twin dataset approach --set A --preset paper``,
   resumable in ``--work``): pairs per second;
3. ``control train approach --preset paper`` on them: one epoch, timed, then as many more as
   fit in ``--minutes`` in one resumed run. The first epoch is the warm-up, whatever the
   total, so resuming it with the total that fits is the run that total would have been.

It writes the curve (``--work``/train/curve.png and, per epoch, the training loss and the
held-out position and orientation error in the JSON) and the timings. Without the device: one
line, exit 2. ``--device cpu --pairs 40 --minutes 0.2`` runs the same path on a CPU, in a few
minutes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.distributed import CONTROL, TWIN, run_cli  # noqa: E402
from bench.results_io import write_json  # noqa: E402


def servo_ms(device: str, work: Path) -> float:
    """Median compute per servo iteration at the paper preset [ms], networks on ``device``."""
    out = work / f"servo_{device}.json"
    run_cli(
        [sys.executable, str(ROOT / "bench" / "servo.py"), "--preset", "paper"]
        + ["--sessions", "3", "--device", device, "--json", str(out)]
    )
    return json.loads(out.read_text())["compute_ms_median"]


def train(args: argparse.Namespace, data: Path) -> tuple[list[dict], float, int]:
    """One timed epoch, then the epochs that fit the budget; (history, epoch s, epochs)."""
    out = args.work / "train"
    base = [*CONTROL, "train", "approach", "--preset", "paper", "--data", str(data)]
    base += ["--device", args.device, "--batch-size", str(args.batch_size), "--out", str(out)]
    run_cli([*base, "--epochs", "1"])
    history = json.loads((out / "checkpoint.json").read_text())["state"]["history"]
    epoch_s = history[0]["seconds"]
    epochs = max(1, math.floor(args.minutes * 60 / max(epoch_s, 1e-9)))
    if epochs > 1:
        run_cli([*base, "--epochs", str(epochs)])
        history = json.loads((out / "checkpoint.json").read_text())["state"]["history"]
    return history, epoch_s, epochs


def table(result: dict) -> str:
    """The printed table of a result."""
    r = result
    lines = [
        f"paper preset on {r['device_name']} ({r['device']})",
        f"  servo step (640x480, FlowNet-sized nets): {r['servo_ms_device']:.1f} ms with the "
        f"networks on {r['device']}, {r['servo_ms_cpu']:.1f} ms on the CPU "
        f"({r['servo_ms_cpu'] / r['servo_ms_device']:.1f}x)",
        f"  data: {r['pairs']} pairs at 640x480, "
        + (
            "reused from an earlier run"
            if r["data_s"] is None
            else f"{r['data_s']:.0f} s ({r['pairs'] / r['data_s']:.1f} pairs/s, "
            f"{r['workers']} workers)"
        ),
        f"  training: {r['epoch_s']:.1f} s per epoch ({r['samples_per_s']:.1f} samples/s, batch "
        f"{r['batch_size']}), {r['epochs']} epochs in {r['minutes']} min",
        f"  {'epoch':>5} {'train loss':>11} {'val mm':>8} {'val deg':>8} {'s':>7}",
    ]
    for h in r["curve"]:
        lines.append(
            f"  {h['epoch']:5d} {h['train_loss']:11.4f} {h['val']['position_mm']:8.2f} "
            f"{h['val']['orientation_deg']:8.2f} {h['seconds']:7.1f}"
        )
    return "\n".join(lines)


def main() -> None:
    """Check the device, run the three parts, print and write the result."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--minutes", type=float, default=5.0, help="training budget")
    parser.add_argument("--pairs", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 2) - 2))
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "paper_training")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit(f"error: --device {args.device}: no CUDA device is visible to torch")
    if args.pairs < 20 or args.minutes <= 0:
        raise SystemExit("error: --pairs must be at least 20 and --minutes above 0")
    args.work.mkdir(parents=True, exist_ok=True)
    name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "the CPU"
    ms_device = servo_ms(args.device, args.work)
    ms_cpu = ms_device if args.device == "cpu" else servo_ms("cpu", args.work)
    data = args.work / "data"
    reused = data.exists()  # a rerun resumes the set: its time is then not the set's
    cmd = [*TWIN, "dataset", "approach", "--set", "A", "--preset", "paper"]
    # ten shards at least: --val-fraction's tenth of them is then one held-out shard
    cmd += ["--size", str(args.pairs), "--shard-size", str(min(500, args.pairs // 10))]
    data_s = run_cli([*cmd, "--workers", str(args.workers), "--out", str(data)])
    shutil.rmtree(args.work / "train", ignore_errors=True)  # the timed run starts afresh
    history, epoch_s, epochs = train(args, data)
    samples = json.loads((args.work / "train" / "approach.json").read_text())["samples"]
    result = {
        "benchmark": "paper_training",
        "device": args.device,
        "device_name": name,
        "servo_ms_device": ms_device,
        "servo_ms_cpu": ms_cpu,
        "pairs": args.pairs,
        "workers": args.workers,
        "data_s": None if reused else data_s,
        "batch_size": args.batch_size,
        "epoch_s": epoch_s,
        "samples_per_s": samples["train"] / epoch_s,
        "epochs": epochs,
        "minutes": args.minutes,
        "curve": history,
    }
    out = args.json or ROOT / "bench" / "results" / f"paper_{args.device.split(':')[0]}.json"
    print(table(write_json(out, result)))


if __name__ == "__main__":
    main()
