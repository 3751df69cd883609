"""The pick judged by the simulated cell: `control evaluate --task pick --world sim`.

Usage: .venv/bin/python bench/sim.py [--sessions 20] [--seed 9000] [--json bench/results/sim.json]

Each session a fresh random cell world (a white target, 0-4 other objects, mugs and touching
boxes among them, a ChArUco board): the cell's camera frame, `twin calibrate` from the board,
`twin capture` with it, and `control pick --driver sim` against `cell serve`, each its own
process; the world's report decides.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from control.sim_evaluate import evaluate  # noqa: E402


def table(result: dict) -> str:
    """The printed table of a result."""
    s = result["summary"]
    lines = [
        f"simulated cell, {s['sessions']} sessions from seed {result['seed']} (learned servo)",
        f"  {'seed':>6} {'stack says':>14} {'world: rose mm':>14} {'cal mm':>7} {'cal deg':>7} "
        f"{'pre mm':>6} {'pre deg':>7} {'pick s':>6}",
    ]
    for r in result["rows"]:
        rose = f"{r['rose_mm']:.1f}" if "rose_mm" in r else "-"
        cal = (
            (f"{r['calibration_error_mm']:.2f}", f"{r['calibration_error_deg']:.3f}")
            if "calibration_error_mm" in r
            else ("-", "-")
        )
        pre = (
            (f"{r['pregrasp_error_mm']:.2f}", f"{r['pregrasp_error_deg']:.2f}")
            if "pregrasp_error_mm" in r
            else ("-", "-")
        )
        secs = f"{r['pick_seconds']:.1f}" if r.get("pick_seconds") is not None else "-"
        lines.append(
            f"  {r['seed']:6d} {r['status']:>14} {rose:>14} {cal[0]:>7} {cal[1]:>7} "
            f"{pre[0]:>6} {pre[1]:>7} {secs:>6}"
        )
    lines += [
        f"  grasped {s['grasped']}/{s['sessions']} (the world's target rose >= 45 mm), "
        f"collisions {s['collisions']}, missed "
        f"{s['missed']} ({s['missed_detected']} detected), false alarms {s['false_alarms']}",
        f"  calibration median {s['calibration_error_mm']:.2f} mm / "
        f"{s['calibration_error_deg']:.3f} deg; world pre-grasp error median "
        f"{s['world_pregrasp_error_mm']:.2f} mm / {s['world_pregrasp_error_deg']:.2f} deg "
        "(calibration, perception and servo together)",
        f"  pick median {s['pick_seconds_median']:.1f} s "
        "robot time, compute the arm waits for "
        f"{s['compute_seconds_median']:.2f} s",
    ]
    lines += [f"  seed {k}: {v}" for k, v in s["failures"].items()]
    return "\n".join(lines)


def main() -> None:
    """Run the sessions, print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--seed", type=int, default=9000)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "sim.json")
    args = parser.parse_args()
    result = evaluate(args.sessions, args.seed, lambda r: print(r["seed"], r["status"], flush=True))
    print(table(write_json(args.json, {"benchmark": "sim", "seed": args.seed, **result})))


if __name__ == "__main__":
    main()
