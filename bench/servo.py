"""Servo loop: time per iteration by stage, telemetry cost and .rrd size.

Usage: .venv/bin/python bench/servo.py [--policy learned|oracle|ibvs] [--sessions 10]
       [--preset cpu|paper] [--device cpu|cuda] [--paced]
       [--json bench/results/servo_POLICY[_paced].json]

``--preset paper`` times the paper's sizes instead: 640x480 renders and FlowNet-sized networks
(untrained weights: the time, not the motion, is measured) for a few iterations per session.

Sessions start from seeded Range 1 poses on twin/scenes/target_only.json (no obstacle: the
oracle stalls with obstacles, see the README), the mock arm in process and paced as the robot
is (:class:`PacedMock`), telemetry saved to a temporary .rrd. With no obstacle no step needs
G, so CNN_avoid never runs here; `control evaluate` (0-3 obstacles) times the steps where it
does. Compute time per iteration = render + policy + QP + I/O (the paper: 1.2 s on a GPU);
telemetry is reported beside it. Target: median <= 5 ms, telemetry <= 1 ms.

``--paced`` also sleeps each period, as the loop does over the bus (``BusDriver.advance``), so
every iteration starts as on the robot: after the CPU idled for the arm's 80 ms, its caches
given to whatever else ran. Its compute is what a run folder's ticks.csv shows on the robot.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from control.checkpoint import SHIPPED  # noqa: E402
from control.config import ServoConfig  # noqa: E402
from control.networks import build_network, network_config  # noqa: E402
from control.policies import (  # noqa: E402
    POLICIES,
    LearnedPolicy,  # noqa: E402
    policy_factory,
)
from control.servo import ServoLoop  # noqa: E402
from control.session import random_start  # noqa: E402
from control.telemetry import servo_blueprint  # noqa: E402
from drivers.mock import MockDriver  # noqa: E402
from perception import load_scene  # noqa: E402
from twin.examples import TARGET_ONLY_SCENE  # noqa: E402
from twin.goal import goal_pose  # noqa: E402
from twin.kinematics import ArmKinematics  # noqa: E402
from twin.telemetry import telemetry_session  # noqa: E402
from twin.world import World  # noqa: E402

SCENE = TARGET_ONLY_SCENE


def paper_policy(device: str = "cpu") -> Callable[[np.ndarray], LearnedPolicy]:
    """CNN_approach and CNN_avoid at the paper preset, untrained (for timing).

    Built once for every session, as ``policy_factory`` loads the trained ones: a policy per
    session would time the allocator (each one's runtime buffers are hundreds of MB).
    """
    policy = LearnedPolicy(
        build_network(network_config("approach", "paper")),
        build_network(network_config("avoid", "paper")),
        device=device,
    )
    return lambda goal_pose: policy


class PacedMock(MockDriver):
    """The in-process mock arm, paced as the robot is.

    Over the bus the loop sleeps its period while the arm moves (``BusDriver.advance``), and
    the telemetry worker logs the tick in that time. The mock advances at once, so this waits
    for the worker there instead: the stages are timed as on the robot, not slowed by the
    worker's hold on the GIL that only back-to-back iterations cause (0.3 ms of I/O).
    """

    def __init__(self, initial: np.ndarray, telemetry, sleep: bool = False) -> None:
        super().__init__(initial)
        self._telemetry, self._sleep = telemetry, sleep

    def advance(self, duration: float) -> None:
        """Move the arm, then wait for the telemetry as the period's sleep would.

        With ``sleep``, the period is slept too, as over the bus.
        """
        super().advance(duration)
        if self._sleep:
            time.sleep(duration)
        self._telemetry.flush()


def session(seed: int, tmp: Path, make_policy, config: ServoConfig, paced: bool = False) -> dict:
    """One session; per-iteration timings and the .rrd size."""
    world = World(load_scene(SCENE))
    kin = ArmKinematics(locked=world.data.qpos.copy())
    goal = goal_pose(world, kin)
    run = tmp / f"s{seed}"
    with telemetry_session("save", run, "servo", servo_blueprint) as tel:
        loop = ServoLoop(
            world, kin, make_policy(goal.camera_pose), goal.q, goal.camera_pose, config, tel
        )
        q0 = random_start(world, kin, goal.camera_pose, np.random.default_rng(seed), loop)
        with PacedMock(q0, tel, paced) as arm:
            result = loop.run(arm)
        loop.close()
    ticks = result.ticks
    last = ticks[-1]
    return {
        "seed": seed,
        "status": result.status,
        "iterations": len(ticks),
        "position_error_mm": float(np.linalg.norm(last.error_mm)),
        "orientation_error_deg": float(np.linalg.norm(last.error_deg)),
        "rrd_bytes": (run / "servo.rrd").stat().st_size,
        "telemetry_worker_ms": list(tel.worker_ms),
        "stages": {
            k: [getattr(t, f"{k}_ms") for t in ticks]
            for k in ("render", "policy", "qp", "io", "telemetry")
        },
    }


def table(result: dict) -> str:
    """The printed table of a result."""
    rows, med, p90 = result["sessions"], result["ms_median"], result["ms_p90"]
    lines = [
        f"servo loop, {result['label']}, {len(rows)} Range 1 sessions, "
        f"{result['iterations']} iterations (ms per iteration)",
        f"  {'stage':>10} {'median':>8} {'p90':>8}",
        *(f"  {k:>10} {med[k]:8.3f} {p90[k]:8.3f}" for k in med),
        f"  {'compute':>10} {result['compute_ms_median']:8.3f} {result['compute_ms_p90']:8.3f}"
        "   (render+policy+qp+io; target <= 5 ms; paper 1200 ms)",
        f"  converged {sum(r['status'] == 'converged' for r in rows)}/{len(rows)}; iterations "
        f"median {np.median([r['iterations'] for r in rows]):.0f}; worst final error "
        f"{max(r['position_error_mm'] for r in rows):.3f} mm / "
        f"{max(r['orientation_error_deg'] for r in rows):.3f} deg",
        f"  telemetry: {med['telemetry']:.3f} ms per iteration in the loop (the worker thread "
        f"logs it in {result['telemetry_worker_ms_median']:.3f} ms, off the control path), "
        f".rrd {result['rrd_mb_per_100']:.2f} MB per 100 iterations",
    ]
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="learned", choices=POLICIES)
    parser.add_argument("--preset", default="cpu", choices=("cpu", "paper"))
    parser.add_argument("--sessions", type=int, default=10)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--model", type=Path, default=SHIPPED, help="learned: model folder")
    parser.add_argument("--device", default="cpu", help="learned: where the networks run")
    parser.add_argument("--paced", action="store_true", help="sleep each period, as over the bus")
    args = parser.parse_args()
    name = f"servo_{args.policy}" if args.preset == "cpu" else "servo_paper"
    if args.device != "cpu":
        name += f"_{args.device}"
    if args.paced:
        name += "_paced"
    out = args.json or ROOT / "bench" / "results" / f"{name}.json"
    if args.preset == "paper":
        config = ServoConfig.for_policy("learned", width=640, height=480, max_iterations=5)
        make_policy = paper_policy(args.device)
        label = "paper preset (640x480, untrained FlowNet-sized nets)"
    else:
        config = ServoConfig.for_policy(args.policy)
        make_policy = policy_factory(args.policy, args.model, device=args.device)
        label = f"{args.policy} policy"
    if args.device != "cpu":
        label += f", networks on {args.device}"
    if args.paced:
        label += ", each period slept as over the bus"
    with tempfile.TemporaryDirectory() as tmp:
        rows = [
            session(s, Path(tmp), make_policy, config, args.paced) for s in range(args.sessions)
        ]
    stages = {
        k: np.concatenate([r["stages"][k] for r in rows])
        for k in ("render", "policy", "qp", "io", "telemetry")
    }
    compute = stages["render"] + stages["policy"] + stages["qp"] + stages["io"]
    its = sum(r["iterations"] for r in rows)
    rrd_per_100 = 100 * sum(r["rrd_bytes"] for r in rows) / its
    worker = [ms for r in rows for ms in r["telemetry_worker_ms"]]
    result = {
        "benchmark": "servo",
        "label": label,
        "policy": args.policy if args.preset == "cpu" else "learned (untrained, paper preset)",
        "preset": args.preset,
        "device": args.device,
        "paced": args.paced,
        "iterations": its,
        "ms_median": {k: float(np.median(v)) for k, v in stages.items()},
        "ms_p90": {k: float(np.percentile(v, 90)) for k, v in stages.items()},
        "telemetry_worker_ms_median": float(np.median(worker)),
        "compute_ms_median": float(np.median(compute)),
        "compute_ms_p90": float(np.percentile(compute, 90)),
        "rrd_mb_per_100": rrd_per_100 / 1e6,
        "sessions": [
            {k: v for k, v in r.items() if k not in ("stages", "telemetry_worker_ms")} for r in rows
        ],
    }
    print(table(write_json(out, result)))


if __name__ == "__main__":
    main()
