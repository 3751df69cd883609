"""The whole pick from HIRO's home pose: grasp success with the twin exact and off by perception.

Usage: .venv/bin/python bench/pick.py [--sessions 40] [--seed 0] [--policies learned,oracle,ibvs]
       [--errors 0,0:3,1.2] [--json bench/results/pick.json]

Runs ``control evaluate --task pick`` (control.evaluate) for each policy and perception error:
each session draws a protocol scene, approaches the centre of Range 1 from home, servos, and
grasps; the grasp is judged in a physics world whose objects are off the twin's by the error
(mm in a random horizontal direction, deg of yaw, sizes up to mm). 3 mm / 1.2 deg rounds up the
perception benchmark's worst fixture error (2.7 mm, 1.2 deg). The paper's real robot grasped
20/20. Targets: 40/40 grasped with the twin exact, >= 38/40 at the measured error, 0 collisions
in approach, servo and lift, the pick under 15 s of robot time. ``compute s`` is the pick's wall
time with the mock arm in process, which moves at once: the compute and planning the real arm
stands still for (the servo's images and steps, the approach and grasp plans, the twin's grasp
physics), beside the robot time of its motion.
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
from control.evaluate import evaluate  # noqa: E402
from control.policies import policy_factory  # noqa: E402


def table(result: dict) -> str:
    """The printed table of a result."""
    head = f"{'policy':<9}{'error':>14}{'grasped':>10}{'servo ok':>10}{'approach':>10}"
    lines = [head + f"{'collisions':>12}{'pick s':>8}{'compute s':>11}"]
    for r in result["rows"]:
        lines.append(
            f"{r['policy']:<9}{r['error_mm']:>6g} mm {r['error_deg']:>3g}°"
            f"{r['grasped']:>6}/{r['sessions']:<3}{r['converged']:>7}/{r['sessions']:<3}"
            f"{r['approach_collisions']:>9}{r['collisions']:>12}{r['pick_seconds_median']:>8.1f}"
            f"{r['compute_seconds_median']:>11.2f}"
        )
    paper = result["paper_real_robot"]
    lines.append(f"{'paper':<9}{'real robot':>14}{paper['grasped']:>7}/{paper['attempts']}")
    return "\n".join(lines)


def main() -> None:
    """Run every policy at every error; print the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policies", default="learned,oracle,ibvs")
    ap.add_argument("--errors", default="0,0:3,1.2", help="MM,DEG pairs separated by ':'")
    ap.add_argument("--json", type=Path, default=ROOT / "bench/results/pick.json")
    args = ap.parse_args()
    errors = [tuple(float(v) for v in e.split(",")) for e in args.errors.split(":")]
    rows = []
    for error in errors:
        for name in args.policies.split(","):
            config = ServoConfig.for_policy(name)
            make = policy_factory(name, SHIPPED, (config.width, config.height))
            s = evaluate(args.sessions, args.seed, config, None, make, task="pick", error=error)
            s = s["summary"]
            rows.append({"policy": name, "error_mm": error[0], "error_deg": error[1], **s})
            print(f"{name} at {error[0]:g} mm / {error[1]:g} deg: {s['grasped']}/{s['sessions']}")
    result = {
        "benchmark": "pick",
        "sessions": args.sessions,
        "seed": args.seed,
        "rows": rows,
        "paper_real_robot": {"grasped": 20, "attempts": 20},
    }
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
