"""The servo QP solved by piqp (ours) and by cvxopt (the paper's solver), same problems.

Usage: .venv/bin/python bench/qp.py [--problems 2000] [--json bench/results/qp.json]
Problems: random in-limit arm states, desired motions and field-of-view points, built by
control.qp.build_filter_qp exactly as the servo loop builds them. The two solvers take turns
in blocks of 50 problems; a breakdown shows where piqp's time goes and what the formulations
the filter does not use (radians at tight tolerances, the sparse interface) cost.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.results_io import write_json  # noqa: E402
from control.qp import (  # noqa: E402
    Constraint,
    FieldOfView,
    FilterProblem,
    JointLimits,
    QPFilter,
    StepLimit,
    build_filter_qp,
)
from twin.camera import MJ_TO_CV, Intrinsics  # noqa: E402
from twin.kinematics import ArmKinematics  # noqa: E402

CV_TWIST = np.kron(np.eye(2), MJ_TO_CV)
BLOCK = 50


class Case(NamedTuple):
    """One servo step: the filter's problem and what it was built from."""

    problem: FilterProblem
    v: np.ndarray
    J: np.ndarray
    box: tuple[np.ndarray, np.ndarray]  # joint and step bounds on dq, merged [rad]
    fov: Constraint


def problems(n: int) -> list[Case]:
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
        v = rng.normal(0, 0.01, 6)
        joints, steps = limits.bounds(q), step.bounds()
        view = fov.constraint(e, rng.uniform(0.05, 0.3), CV_TWIST @ J)
        box = np.maximum(joints.lower, steps.lower), np.minimum(joints.upper, steps.upper)
        out.append(Case(build_filter_qp(v, J, joints, steps, view), v, J, box, view))
    return out


def solve_cvxopt(p: FilterProblem) -> tuple[np.ndarray | None, float]:
    """cvxopt.solvers.qp with the box as inequalities; (step in rad, seconds)."""
    import cvxopt

    eye = np.eye(p.P.shape[0])
    G = np.vstack([eye, -eye, p.G, -p.G])
    h = np.concatenate([p.x_u, -p.x_l, p.h_u, -p.h_l])
    t = time.perf_counter()
    sol = cvxopt.solvers.qp(
        cvxopt.matrix(p.P), cvxopt.matrix(p.c), cvxopt.matrix(G), cvxopt.matrix(h)
    )
    dt = time.perf_counter() - t
    return (np.array(sol["x"]).ravel() * p.scale if sol["status"] == "optimal" else None), dt


def _in_radians(case: Case, fov: bool = True) -> tuple:
    """The same step's QP unscaled, in radians (the formulation FilterProblem replaced)."""
    n = case.J.shape[1]
    P = np.asfortranarray(2.0 * case.J.T @ case.J + 1e-9 * np.eye(n))
    G, lo, hi = case.fov if fov else (np.zeros((0, n)), np.zeros(0), np.zeros(0))
    return P, -2.0 * case.J.T @ case.v, np.asfortranarray(G), lo, hi, *case.box


def _timed(solver, args: list[tuple], sparse: bool = False) -> tuple[float, float]:
    """Median update+solve time [us] and iterations of ``solver`` over problems ``args``."""
    from scipy import sparse as sp

    def mats(a: tuple) -> tuple:
        if not sparse:
            return a
        return sp.csc_matrix(a[0]), a[1], sp.csc_matrix(a[2]), *a[3:]

    first = mats(args[0])
    solver.setup(first[0], first[1], None, None, *first[2:])
    times, its = [], []
    for a in map(mats, args):
        t0 = time.perf_counter()
        solver.update(P=a[0], c=a[1], G=a[2], h_l=a[3], h_u=a[4], x_l=a[5], x_u=a[6])
        solver.solve()
        times.append(time.perf_counter() - t0)
        its.append(solver.result.info.iter)
    return 1e6 * float(np.median(times)), float(np.median(its))


def breakdown(cases: list[Case]) -> dict:
    """Where QPFilter.solve's time goes, and what the formulations it replaced cost.

    piqp's update and solve of the box alone (the filter's first solve) and with the two view
    rows (its second, where the first step would leave the view), and how often that is; a
    fresh set-up and solve; the same problems in radians at the 1e-11 tolerances they needed
    (with piqp's equilibration) and through the sparse interface, with the view rows. The rest
    of the filter's time is its checks of the answer.
    """
    import piqp

    def solver(kind=piqp.DenseSolver, radians: bool = False):
        s = kind()
        s.settings.verbose = False
        if radians:
            s.settings.eps_abs = s.settings.eps_rel = 1e-11
        else:
            s.settings.preconditioner_iter = 0  # as QPFilter
        return s

    scaled = [tuple(c.problem[:7]) for c in cases]
    upd, sol, fresh, its = [], [], [], []
    warm = solver()  # the box alone, as QPFilter's first solve: no view rows set up
    first = cases[0].problem
    warm.setup(P=first.P, c=first.c, x_l=first.x_l, x_u=first.x_u)
    needed = 0
    for p in (c.problem for c in cases):
        t0 = time.perf_counter()
        warm.update(P=p.P, c=p.c, x_l=p.x_l, x_u=p.x_u)
        t1 = time.perf_counter()
        warm.solve()
        t2 = time.perf_counter()
        cold = solver()
        cold.setup(p.P, p.c, None, None, p.G, p.h_l, p.h_u, p.x_l, p.x_u)
        cold.solve()
        t3 = time.perf_counter()
        upd.append(t1 - t0)
        sol.append(t2 - t1)
        fresh.append(t3 - t2)
        its.append(warm.result.info.iter)
        g = p.G @ np.clip(warm.result.x, p.x_l, p.x_u)
        needed += not bool(np.all((g >= p.h_l) & (g <= p.h_u)))
    radians = [_in_radians(c) for c in cases]
    old_us, old_its = _timed(solver(radians=True), radians)
    sparse_us, _ = _timed(solver(piqp.SparseSolver), scaled, sparse=True)
    full_us, full_its = _timed(solver(), scaled)
    return {
        "update_us": 1e6 * float(np.median(upd)),
        "solve_us": 1e6 * float(np.median(sol)),
        "iterations_median": float(np.median(its)),
        "view_rows_needed": needed / len(cases),
        "with_view_rows_us": full_us,
        "with_view_rows_iterations": full_its,
        "fresh_setup_solve_us": 1e6 * float(np.median(fresh)),
        "radians_1e-11_us": old_us,
        "radians_1e-11_iterations": old_its,
        "sparse_us": sparse_us,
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
        lines += [
            f"  piqp inside the filter: the box alone, update {b['update_us']:.1f} us + solve "
            f"{b['solve_us']:.1f} us ({b['iterations_median']:.0f} interior-point iterations, "
            "default tolerances on the scaled problem); the filter's own work (clip, checks, "
            f"calls) ~{rest:.1f} us; "
            f"solved again with the 2 view rows in {100 * b['view_rows_needed']:.1f} % of the "
            f"problems ({b['with_view_rows_us']:.1f} us, "
            f"{b['with_view_rows_iterations']:.0f} iterations)",
            "  the same problems otherwise (update + solve, view rows included): in radians at "
            f"the 1e-11 they need {b['radians_1e-11_us']:.1f} us "
            f"({b['radians_1e-11_iterations']:.0f} iterations); sparse interface "
            f"{b['sparse_us']:.1f} us; set up afresh {b['fresh_setup_solve_us']:.1f} us",
        ]
    return "\n".join(lines)


def main() -> None:
    """Run both solvers on the same problems; print and write the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=2000)
    parser.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "qp.json")
    args = parser.parse_args()
    import cvxopt

    # cvxopt at tight tolerances: the reference the filter's answers are compared with
    cvxopt.solvers.options.update(show_progress=False, abstol=1e-11, reltol=1e-11, feastol=1e-11)
    probs = problems(args.problems)
    qp = QPFilter()
    t_piqp, t_cvx, diffs = [], [], []
    # Blocks of BLOCK problems taking turns: the machine's swings cancel, and neither solver
    # runs with its caches just emptied by the other (cvxopt's cost ~30 us of piqp's).
    for start in range(0, len(probs), BLOCK):
        block = probs[start : start + BLOCK]
        steps = []
        for case in block:
            t = time.perf_counter()
            steps.append(qp.solve(case.problem))
            t_piqp.append(time.perf_counter() - t)
        for case, res in zip(block, steps, strict=True):
            ref, dt = solve_cvxopt(case.problem)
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
