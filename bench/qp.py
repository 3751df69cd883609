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


def breakdown(probs: list) -> dict:
    """Where QPFilter.solve's time goes.

    piqp's update and solve (set up once, as the filter does), a fresh set-up and solve; the
    rest of the filter's time is its checks of the input and of the answer.
    """
    import piqp

    def solver() -> piqp.DenseSolver:
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.settings.eps_abs = s.settings.eps_rel = 1e-11  # as QPFilter
        return s

    warm, upd, sol, fresh, its = solver(), [], [], [], []
    p0 = probs[0]
    warm.setup(np.asfortranarray(p0.P), p0.c, None, None, p0.G, p0.h_l, p0.h_u, p0.x_l, p0.x_u)
    for p in probs:
        P = np.asfortranarray(p.P)
        t0 = time.perf_counter()
        warm.update(P=P, c=p.c, G=p.G, h_l=p.h_l, h_u=p.h_u, x_l=p.x_l, x_u=p.x_u)
        t1 = time.perf_counter()
        warm.solve()
        t2 = time.perf_counter()
        cold = solver()
        cold.setup(P, p.c, None, None, p.G, p.h_l, p.h_u, p.x_l, p.x_u)
        cold.solve()
        t3 = time.perf_counter()
        upd.append(t1 - t0)
        sol.append(t2 - t1)
        fresh.append(t3 - t2)
        its.append(warm.result.info.iter)
    return {
        "update_us": 1e6 * float(np.median(upd)),
        "solve_us": 1e6 * float(np.median(sol)),
        "fresh_setup_solve_us": 1e6 * float(np.median(fresh)),
        "iterations_median": float(np.median(its)),
    }


def table(result: dict) -> str:
    """The printed table of a result."""
    r = result
    lines = [f"servo QP ({r['problems']} problems, 6 variables, box + 2 FOV rows)"]
    for name, key in (("servo filter on piqp", "piqp"), ("cvxopt (paper)", "cvxopt")):
        lines.append(
            f"  {name:<22} median {r[key + '_us_median']:8.1f} us  p99 {r[key + '_us_p99']:8.1f} us"
        )
    lines.append(
        f"  ratio cvxopt/piqp {r['ratio']:.1f}x (one run); solution difference median "
        f"{r['median_difference_rad']:.1e}, max {r['max_difference_rad']:.1e} rad"
    )
    if "breakdown" in r:
        b = r["breakdown"]
        rest = r["piqp_us_median"] - b["update_us"] - b["solve_us"]
        lines.append(
            f"  piqp inside the filter: update {b['update_us']:.1f} us + solve "
            f"{b['solve_us']:.1f} us ({b['iterations_median']:.0f} interior-point iterations "
            f"at 1e-11); set up afresh each time {b['fresh_setup_solve_us']:.1f} us; the "
            f"filter's own checks of input and answer ~{rest:.1f} us"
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
    result["breakdown"] = breakdown(probs)
    print(table(write_json(args.json, result)))


if __name__ == "__main__":
    main()
