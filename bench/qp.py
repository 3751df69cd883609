"""The servo QP solved by piqp (ours) and by cvxopt (the paper's solver), same problems.

Usage: .venv/bin/python bench/qp.py [--problems 2000] [--json bench/results/qp.json]
Problems: random in-limit arm states, desired motions and field-of-view points, built by
control.qp.build_filter_qp exactly as the servo loop builds them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from control.qp import FieldOfView, JointLimits, QPFilter, StepLimit, build_filter_qp  # noqa: E402
from twin.camera import MJ_TO_CV, Intrinsics  # noqa: E402
from twin.kinematics import ArmKinematics  # noqa: E402

CV_TWIST = np.kron(np.eye(2), MJ_TO_CV)


def problems(n: int) -> list:
    """``n`` filter problems from seeded random states."""
    kin = ArmKinematics()
    limits = JointLimits(kin.lower, kin.upper, 0.02)
    step = StepLimit(kin.velocity, 0.08, 0.5)
    fov = FieldOfView(Intrinsics(128, 96, 115.9, 115.9, 63.5, 47.5), 0.05)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        q = rng.uniform(limits.lower, limits.upper)
        J = kin.jacobian(q, local=True)
        e = rng.uniform(fov.box.lower, fov.box.upper)
        out.append(
            build_filter_qp(
                rng.normal(0, 0.01, 6),
                J,
                limits.bounds(q),
                step.bounds(),
                fov.constraint(e, rng.uniform(0.05, 0.3), CV_TWIST @ J),
            )
        )
    return out


def solve_cvxopt(p) -> tuple[np.ndarray | None, float]:
    """cvxopt.solvers.qp with the box as inequalities; (solution, seconds)."""
    import cvxopt

    eye = np.eye(p.P.shape[0])
    G = np.vstack([eye, -eye, p.G, -p.G])
    h = np.concatenate([p.x_u, -p.x_l, p.h_u, -p.h_l])
    t = time.perf_counter()
    sol = cvxopt.solvers.qp(
        cvxopt.matrix(p.P), cvxopt.matrix(p.c), cvxopt.matrix(G), cvxopt.matrix(h)
    )
    dt = time.perf_counter() - t
    return (np.array(sol["x"]).ravel() if sol["status"] == "optimal" else None), dt


def table(result: dict) -> str:
    """The printed table of a result."""
    r = result
    lines = [f"servo QP ({r['problems']} problems, 6 variables, box + 2 FOV rows)"]
    for name, key in (("piqp (update + solve)", "piqp"), ("cvxopt (paper)", "cvxopt")):
        lines.append(
            f"  {name:<22} median {r[key + '_us_median']:8.1f} us  p99 {r[key + '_us_p99']:8.1f} us"
        )
    lines.append(
        f"  ratio cvxopt/piqp {r['ratio']:.1f}x (one run); solution difference median "
        f"{r['median_difference_rad']:.1e}, max {r['max_difference_rad']:.1e} rad"
    )
    return "\n".join(lines)


def main() -> None:
    """Run both solvers on the same problems; print and write the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=2000)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "qp.json")
    args = parser.parse_args()
    import cvxopt

    # both at tight tolerances (piqp runs at 1e-11 in the loop), so the answers are comparable
    cvxopt.solvers.options.update(show_progress=False, abstol=1e-11, reltol=1e-11, feastol=1e-11)
    probs = problems(args.problems)
    qp = QPFilter()
    t_piqp, t_cvx, diffs = [], [], []
    for p in probs:
        t = time.perf_counter()
        res = qp.solve(p)
        t_piqp.append(time.perf_counter() - t)
        ref, dt = solve_cvxopt(p)
        t_cvx.append(dt)
        if ref is not None and res.ok:
            diffs.append(float(np.abs(res.dq - ref).max()))
    result = {
        "benchmark": "qp",
        "problems": args.problems,
        "piqp_us_median": 1e6 * float(np.median(t_piqp)),
        "piqp_us_p99": 1e6 * float(np.percentile(t_piqp, 99)),
        "cvxopt_us_median": 1e6 * float(np.median(t_cvx)),
        "cvxopt_us_p99": 1e6 * float(np.percentile(t_cvx, 99)),
        "median_difference_rad": float(np.median(diffs)),
        "max_difference_rad": max(diffs),
    }
    result["ratio"] = result["cvxopt_us_median"] / result["piqp_us_median"]
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
