"""Networks: one-shot accuracy per range, the data-size curve, CNN_avoid's MSE, inference time.

Usage: .venv/bin/python bench/networks.py [--model control/weights/cpu]
       [--curve runs/curve/6500 --curve runs/curve/13000] [--sessions 20]
       [--json bench/results/networks.json]

- One-shot accuracy: CNN_approach on the held-out pairs of ``twin dataset approach --set
  heldout`` (generated into data/heldout when missing: scenes never trained on), mean |error|
  per axis, per pair kind; and the fine CNN_approach (``approach_fine``, the one the learned
  policy uses near the goal) on the pairs of its range, all and per target kind (box,
  cylinder), read one way (``fine 1x``: Δx(1, 2)) and both ways as the policy reads it
  (``fine 2x``: the mean of Δx(1, 2) and the inverse of Δx(2, 1)). Target: <= 1 mm and
  <= 0.5 deg on Range 2b pairs.
- Data-size curve: each model folder given (and the shipped one) on the same held-out pairs,
  and servoed by ``control evaluate``'s protocol with that CNN_approach alone (no fine
  network: the curve is about one network's data), beside the paper's Table 2 (whose numbers
  are final servo errors).
- CNN_avoid: MSE of G_n on held-out safety maps (``twin dataset avoid --seed 1``; the paper's
  final training loss was 0.15).
- Inference: both networks at batch 1 on this machine's cores, median of 200 (target <= 5 ms):
  eager (both images through CNN_approach, then CNN_avoid), and the learned policy's two kinds
  of step in the servo's runtime (ONNX Runtime), the goal encoded once: the coarse network one
  way + CNN_avoid, the fine one both ways + CNN_avoid, CNN_avoid after CNN_approach or beside
  it on a second thread (as the policy runs it where there are obstacles; with one torch
  thread, as the policy sets it).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

from bench.results_io import write_json  # noqa: E402
from control.checkpoint import SHIPPED, has_network, load_network, model_summary  # noqa: E402
from control.config import ServoConfig  # noqa: E402
from control.evaluate import evaluate  # noqa: E402
from control.networks import ApproachNet, SessionApproach, session_avoid  # noqa: E402
from control.policies import LearnedPolicy  # noqa: E402
from control.samples import Split  # noqa: E402
from control.training import evaluate as one_shot  # noqa: E402
from twin.dataset import check_folder, generate, plan  # noqa: E402
from twin.pose import invert_difference  # noqa: E402
from twin.shards import DatasetError, shard_dir  # noqa: E402

PAPER_TABLE_2 = {52000: (4.5, 1.6), 26000: (19.8, 6.5), 13000: (22.3, 8.8), 6500: (39.3, 15.5)}


def ensure(folder: Path, set_name: str, size: int, seed: int) -> Path:
    """Generate a held-out set when it is not there yet."""
    try:
        check_folder(folder)
    except DatasetError:
        print(f"generating {folder} ({size} samples of set {set_name}, seed {seed})")
        generate(plan(folder, set_name, size, seed, 128, 96, 250), os.cpu_count() or 1)
    return folder


def groups(heldout: Path, split: Split) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Sample indices of each pair kind, and of Range 2b (all, then per target kind).

    ``heldout`` is complete (:func:`ensure` checks it), so its shards are all of split's.
    """
    manifest = split.sets[0].manifest
    names = manifest["pairs"]
    kinds = np.concatenate([np.asarray(p) for p in split.sets[0].pairs])
    targets = []
    for i in range(manifest["shards"]):
        scenes = json.loads((shard_dir(heldout, i) / "scenes.json").read_text())
        kind = [next(o["kind"] for o in s["objects"] if o["role"] == "target") for s in scenes]
        targets += [kind[j] for j in np.load(shard_dir(heldout, i) / "scenes.npy")]
    targets = np.asarray(targets)
    pairs = {name: split.train[kinds == k] for k, name in enumerate(names)}
    r2b = kinds == names.index("range2b")
    near = {"range2b": pairs["range2b"]} | {
        f"2b {t}": split.train[r2b & (targets == t)] for t in ("box", "cylinder")
    }
    return pairs, near


def errors_by_group(net: torch.nn.Module, split: Split, index: dict[str, np.ndarray]) -> dict:
    """Mean |error| per axis of a CNN_approach on each group of held-out pairs."""
    return {
        name: one_shot(net, split, idx, 64) | {"pairs": int(len(idx))}
        for name, idx in index.items()
    }


@torch.inference_mode()
def symmetric(net: ApproachNet, split: Split, index: np.ndarray) -> dict:
    """Mean |error| per axis of (Δx(1, 2) + Δx(2, 1)⁻¹) / 2 on the given pairs.

    Both images are encoded once, then compared in each order: what the learned policy's
    fine step computes (``LearnedPolicy._fine_delta``, the same numbers to 1e-6,
    tests/test_policies.py).
    """
    errors = []
    for start in range(0, len(index), 64):
        images, labels = split.batch(index[start : start + 64])
        f1, f2 = net.encode(torch.cat([images[:, 0], images[:, 1]])).chunk(2)
        forward = (net.compare(f1, f2) * net.scale).double().numpy()
        backward = (net.compare(f2, f1) * net.scale).double().numpy()
        errors.append((forward + invert_difference(backward)) / 2 - labels.double().numpy())
    mae = np.abs(np.concatenate(errors)).mean(0)
    return {
        "mae_mm": (mae[:3] * 1000).round(3).tolist(),
        "mae_deg": np.degrees(mae[3:]).round(3).tolist(),
        "pairs": len(index),
    }


def _inference(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    with torch.inference_mode():  # per thread
        return fn(x)


def inference_ms(model: Path, threads: int) -> dict[str, float]:
    """Median time of CNN_approach and CNN_avoid together on one 128x96 frame [ms], per step.

    Steps: eager (both images through CNN_approach, then CNN_avoid), and the learned policy's
    steps in the servo's runtime with the goal encoded once: the coarse network one way and,
    when the model has ``approach_fine``, the fine one both ways, each with CNN_avoid after it
    and, as the learned policy runs them in a scene with obstacles, beside it (``avoid
    beside``: CNN_avoid on a worker thread). The steps take turns within one loop, so a slow
    spell of the machine slows them alike. ``threads`` is torch's (the runtime's sessions take
    one thread each, as the policy runs them): with more than one the steps with CNN_avoid
    beside are left out, because torch's pool, still spinning after eager's step, took the
    second core from CNN_avoid's worker (2.0-2.4 ms for the coarse step beside it, against
    1.5 with one torch thread), which the policy, at one torch thread, never meets.
    """
    torch.set_num_threads(threads)
    v, coarse = load_network(model, "avoid"), load_network(model, "approach")
    x, goal = torch.from_numpy(
        np.random.default_rng(0).integers(0, 255, (2, 1, 96, 128, 3), np.uint8)
    )
    fv, session = session_avoid(v), SessionApproach(coarse)
    session.set_goal(goal)
    worker = ThreadPoolExecutor(1)

    def beside(approach: Callable[[], torch.Tensor]) -> None:
        ahead = worker.submit(_inference, fv, x)
        approach()
        ahead.result()

    steps = {
        "eager": lambda: (coarse.predict(x, goal), v.predict(x)),
        "coarse step": lambda: (session.one_way(x), fv(x)),
        "coarse step, avoid beside": lambda: beside(lambda: session.one_way(x)),
    }
    if has_network(model, "approach_fine"):
        fine = SessionApproach(load_network(model, "approach", "approach_fine"))
        fine.set_goal(goal)
        steps["fine step"] = lambda: (fine.both_ways(x), fv(x))
        steps["fine step, avoid beside"] = lambda: beside(lambda: fine.both_ways(x))
    if threads > 1:
        steps = {name: step for name, step in steps.items() if "beside" not in name}
    times: dict[str, list[float]] = {name: [] for name in steps}
    with torch.inference_mode():
        for i in range(220):
            for name, step in steps.items():
                t = time.perf_counter()
                step()
                if i >= 20:
                    times[name].append(time.perf_counter() - t)
    return {f"{name} {threads} thread(s)": float(np.median(t) * 1000) for name, t in times.items()}


def servo(model: Path, sessions: int) -> dict:
    """``control evaluate --policy learned`` with MODEL's CNN_approach and the shipped CNN_avoid."""
    config = ServoConfig.for_policy("learned")
    policy = LearnedPolicy(load_network(model, "approach"), load_network(SHIPPED, "avoid"))
    return evaluate(sessions, 0, config, make_policy=lambda goal: policy)["summary"]


def table(result: dict) -> str:
    """The printed tables of a result."""
    lines = [
        f"CNN_approach one-shot on held-out pairs ({result['model']})",
        f"{'network':>8}{'pairs':>12}{'n':>6}"
        + "".join(f"{a:>9}" for a in ("x mm", "y mm", "z mm"))
        + "".join(f"{a:>9}" for a in ("phi deg", "theta", "psi")),
    ]
    rows = [("coarse", result["one_shot"])]
    if result["one_shot_fine"]:
        rows += [
            ("fine 1x", result["one_shot_fine"]),
            ("fine 2x", result["one_shot_fine_symmetric"]),
        ]
    for net_name, results in rows:
        for name, r in results.items():
            lines.append(
                f"{net_name:>8}{name:>12}{r['pairs']:6d}"
                + "".join(f"{e:9.2f}" for e in r["mae_mm"])
                + "".join(f"{e:9.2f}" for e in r["mae_deg"])
            )
    maps = result.get("avoid_maps", 1000)
    lines += [
        f"\nCNN_avoid MSE on {maps} held-out maps: {result['avoid_mse']:.4f} (paper: 0.15)",
        "\ninference, both networks, batch 1, taking turns in one loop (target <= 5 ms):",
        *(f"  {name:>24} {ms:6.2f} ms" for name, ms in result["inference_ms"].items()),
        *(
            f"  {step} step / eager, {n} thread(s), same run: "
            f"{ms[f'{step} step {n} thread(s)'] / ms[f'eager {n} thread(s)']:.2f}x"
            for ms in [result["inference_ms"]]
            for n in sorted({int(k.split()[-2]) for k in ms})
            for step in ("coarse", "fine")
        ),
        "\ndata-size curve (servo: control evaluate protocol, seed 0)",
        f"{'pairs':>8}{'one-shot mm':>13}{'deg':>7}{'servo mm':>10}{'deg':>7}{'converged':>11}",
    ]
    for r in result["curve"]:
        lines.append(
            f"{r['train_pairs']:8d}{r['one_shot_position_mm']:13.2f}"
            f"{r['one_shot_orientation_deg']:7.2f}{r['servo_position_mm']:10.2f}"
            f"{r['servo_orientation_deg']:7.2f}{r['servo_converged']:>11}"
        )
    paper = result["paper_table_2"]
    lines.append(
        "paper's Table 2 (servo): "
        + ", ".join(f"{n}: {mm} mm {deg} deg" for n, (mm, deg) in paper.items())
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=SHIPPED)
    parser.add_argument("--curve", type=Path, action="append", default=[])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--json", type=Path, default=ROOT / "bench/results/networks.json")
    args = parser.parse_args()
    heldout = ensure(ROOT / "data/heldout", "heldout", 1500, 0)
    avoid_heldout = ensure(ROOT / "data/avoid_heldout", "avoid", 1000, 1)

    split = Split([heldout], 0.0, None, 0)
    ranges_index, near = groups(heldout, split)
    ranges = errors_by_group(load_network(args.model, "approach"), split, ranges_index)
    fine = both = None
    if has_network(args.model, "approach_fine"):
        fine_net = load_network(args.model, "approach", "approach_fine")
        fine = errors_by_group(fine_net, split, near)
        both = {name: symmetric(fine_net, split, idx) for name, idx in near.items()}

    avoid_net = load_network(args.model, "avoid")
    avoid_split = Split([avoid_heldout], 0.0, None, 0)
    mse = one_shot(avoid_net, avoid_split, avoid_split.train, 64)["mse"]

    timing = inference_ms(args.model, 1) | inference_ms(args.model, os.cpu_count() or 1)

    curve = []
    for folder in [*args.curve, args.model]:
        meta = model_summary(folder, "approach")
        shot = (
            ranges
            if folder == args.model
            else errors_by_group(load_network(folder, "approach"), split, ranges_index)
        )
        all_err = [shot[k] for k in shot]
        s = servo(folder, args.sessions)
        curve.append(
            {
                "model": str(folder),
                "train_pairs": meta["samples"]["train"],
                "epochs": meta["best"]["epoch"],
                "train_seconds": meta["best"]["seconds"],
                "one_shot_position_mm": float(np.mean([e["position_mm"] for e in all_err])),
                "one_shot_orientation_deg": float(np.mean([e["orientation_deg"] for e in all_err])),
                "servo_position_mm": s["position_error_mm"],
                "servo_orientation_deg": s["orientation_error_deg"],
                "servo_converged": f"{s['converged']}/{s['sessions']}",
                "servo_collisions": s["collisions"],
            }
        )
    curve.sort(key=lambda r: r["train_pairs"])
    result = write_json(
        args.json,
        {
            "benchmark": "networks",
            "model": str(args.model),
            "one_shot": ranges,
            "one_shot_fine": fine,
            "one_shot_fine_symmetric": both,
            "avoid_mse": mse,
            "avoid_maps": len(avoid_split.train),
            "inference_ms": timing,
            "curve": curve,
            "paper_table_2": {str(k): v for k, v in PAPER_TABLE_2.items()},
            "servo_sessions": args.sessions,
        },
    )
    print(table(result))


if __name__ == "__main__":
    main()
