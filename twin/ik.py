"""Inverse kinematics to a frame pose, inside the joint limits.

Each iteration solves a small damped least-squares QP with piqp whose box constraints keep the
next configuration within the limits (so a solution never needs clipping); several seeds are
tried because HIRO's wrist flips give distinct solution branches.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import NamedTuple

import numpy as np
import pinocchio as pin
import piqp

from .errors import UnreachableError
from .kinematics import ArmKinematics


class IKResult(NamedTuple):
    """The outcome of one IK solve."""

    q: np.ndarray
    position_error: float  # [m]
    rotation_error: float  # [rad]
    iterations: int


def _pose_error(kin: ArmKinematics, q: np.ndarray, target: pin.SE3) -> np.ndarray:
    """Twist from the current frame pose to the target, in the frame [m, rad]."""
    current = pin.SE3(kin.pose(q))
    return pin.log6(current.actInv(target)).vector


def solve_from(
    kin: ArmKinematics,
    target: np.ndarray,
    q0: np.ndarray,
    max_iterations: int = 300,
    position_tol: float = 1e-6,
    rotation_tol: float = 1e-6,
    max_step: float = 0.3,
) -> IKResult:
    """Iterate from ``q0`` towards the 4x4 ``target`` pose; returns where the iteration ended."""
    goal = pin.SE3(np.asarray(target, dtype=float))
    q = np.clip(np.asarray(q0, dtype=float), kin.lower, kin.upper)
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    n = q.size
    err = _pose_error(kin, q, goal)
    it = 0
    while it < max_iterations:
        it += 1
        if np.linalg.norm(err[:3]) < position_tol and np.linalg.norm(err[3:]) < rotation_tol:
            break
        jac = kin.jacobian(q, local=True)
        damping = 1e-6 + 1e-2 * float(err @ err)
        lo = np.maximum(kin.lower - q, -max_step)
        hi = np.minimum(kin.upper - q, max_step)
        solver.setup(
            jac.T @ jac + damping * np.eye(n), -jac.T @ err, None, None, None, None, None, lo, hi
        )
        if solver.solve() != piqp.PIQP_SOLVED:
            break
        q = np.clip(q + solver.result.x, kin.lower, kin.upper)
        err = _pose_error(kin, q, goal)
    return IKResult(q, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:])), it)


def solve_ik(
    kin: ArmKinematics,
    target: np.ndarray,
    seeds: Iterable[np.ndarray],
    accept: Callable[[np.ndarray], bool] = lambda q: True,
    random_restarts: int = 48,
    position_tol: float = 1e-6,
    rotation_tol: float = 1e-6,
    rng: np.random.Generator | None = None,
) -> IKResult:
    """Reach ``target`` from the first seed that works, then from random configurations.

    Args:
        kin: kinematics of the frame to place.
        target: 4x4 world pose of that frame [m].
        seeds: configurations tried first, in order (e.g. the current and home poses).
        accept: extra test of a converged solution (e.g. no collision); rejected ones go on.
        random_restarts: random configurations within the limits tried after the seeds.
        position_tol: convergence threshold [m].
        rotation_tol: convergence threshold [rad].
        rng: random generator for the restarts (seeded for repeatability by default).

    Raises:
        UnreachableError: no start converged to an accepted solution; the message gives the
            closest miss.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    starts = list(seeds) + [rng.uniform(kin.lower, kin.upper) for _ in range(random_restarts)]
    best: IKResult | None = None
    rejected = 0
    for q0 in starts:
        res = solve_from(kin, target, q0, position_tol=position_tol, rotation_tol=rotation_tol)
        if res.position_error < position_tol * 10 and res.rotation_error < rotation_tol * 10:
            if accept(res.q):
                return res
            rejected += 1
        elif best is None or res.position_error < best.position_error:
            best = res
    if best is None:
        raise UnreachableError(f"every one of {rejected} IK solutions was rejected (collision)")
    raise UnreachableError(
        f"pose out of reach within the joint limits: closest miss "
        f"{best.position_error * 1000:.1f} mm / {np.degrees(best.rotation_error):.2f} deg"
        + (f"; {rejected} solutions rejected (collision)" if rejected else "")
    )
