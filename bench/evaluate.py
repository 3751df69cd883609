"""The evaluation protocol (paper §6.3, Table 1) for each policy: errors, iterations, compute.

Usage: .venv/bin/python bench/evaluate.py [--sessions 40] [--seed 0]
       [--policies learned,oracle,ibvs]

Runs ``control evaluate``'s sessions (control.evaluate) for each policy on the same sessions:
random §6.2 targets, 0-3 obstacles 70-120 mm from the target (§6.3), Range 1 starts, the mock
driver's joint-level arm in process. The policies take turns session by session, so a slow
spell of the machine slows them alike and each policy's compute per iteration is also given
as a ratio to the oracle's in the same run (the learned policy's target: <= 1.7x). Writes
``bench/results/evaluate_<policy>.json``. Targets: the learned policy converges in every
session without contact and beats the paper's Table 1 (4.5 mm / 1.6°).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

from bench.results_io import write_json  # noqa: E402
from control.checkpoint import SHIPPED  # noqa: E402
from control.config import ServoConfig  # noqa: E402
from control.evaluate import run_session, summarise  # noqa: E402
from control.evaluate import table as table_1  # noqa: E402
from control.policies import policy_factory  # noqa: E402


def table(result: dict) -> str:
    """The printed table of a result: Table 1 beside the paper's, and the ratio to the oracle."""
    out = table_1(result["summary"], result["policy"])
    ratio = result["summary"].get("ms_per_iteration_to_oracle")
    if ratio is not None:
        out += f"\ncompute per iteration {ratio:.2f}x the oracle's (sessions taking turns)"
    return out


def main() -> None:
    """Run every policy; print each table, write each JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policies", default="learned,oracle,ibvs")
    args = ap.parse_args()
    policies = {}
    for name in args.policies.split(","):
        config = ServoConfig.for_policy(name)
        policies[name] = config, policy_factory(name, SHIPPED, (config.width, config.height))
    rows: dict[str, list[dict]] = {name: [] for name in policies}
    for i in range(args.sessions):
        for name, (config, make) in policies.items():
            rows[name].append(run_session(i, args.seed, config, make))
    summaries = {name: summarise(r) for name, r in rows.items()}
    for name, (config, _) in policies.items():
        summary = summaries[name]
        if name != "oracle" and "oracle" in summaries:
            oracle = summaries["oracle"]["ms_per_iteration_median"]
            summary["ms_per_iteration_to_oracle"] = summary["ms_per_iteration_median"] / oracle
        result = {
            "benchmark": "evaluate",
            "policy": name,
            "model": str(SHIPPED) if name == "learned" else None,
            "seed": args.seed,
            "config": config.model_dump(),
            "per_session": rows[name],
            "summary": summary,
        }
        print(table(write_json(ROOT / "bench" / "results" / f"evaluate_{name}.json", result)))


if __name__ == "__main__":
    main()
