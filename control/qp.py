"""The QP filter of paper §5: turn a desired camera motion into a safe joint step.

    minimise    |v - J dq|^2                      (eq. 5-6)
    subject to  q_lo + m <= q + dq <= q_hi - m     (eq. 7, with a margin m)
                |dq_i| <= v_max,i * dt             (per-step bound from the velocity limits)
                e_lo <= e + L J_cv dq <= e_hi      (eq. 8: the target's image point stays inside)

Building the problem (:func:`build_filter_qp`) is separate from solving it
(:class:`QPFilter`), so tests can inspect every matrix. Each constraint is a small class returning
a named bound. piqp is set up once and updated every step; the view rows are added only
where the step without them would leave the view (:class:`QPFilter`).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import piqp

#: Added to J^T J so the problem stays strictly convex at singular configurations.
REGULARISATION = 1e-9
#: Bound of an inactive constraint row (finite: piqp warns about infinite two-sided rows).
INACTIVE = 1e9
#: Slack accepted when the step is checked against the view rows (units of the normalised rows
#: of the scaled problem).
FEASIBILITY_TOL = 1e-6


class Bounds(NamedTuple):
    """Two-sided bounds ``lower <= x <= upper`` (a box when the matrix is absent)."""

    lower: np.ndarray
    upper: np.ndarray


class Constraint(NamedTuple):
    """General two-sided linear constraint ``lower <= G x <= upper``."""

    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class JointLimits:
    """Eq. (7): the next configuration stays ``margin`` inside the position limits.

    Args:
        lower: lower limits [rad].
        upper: upper limits [rad].
        margin: distance kept from each limit [rad].
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, margin: float) -> None:
        self.lower = np.asarray(lower, dtype=float) + margin
        self.upper = np.asarray(upper, dtype=float) - margin
        if np.any(self.lower >= self.upper):
            raise ValueError(f"margin {margin} rad leaves no range for some joint")

    def bounds(self, q: np.ndarray) -> Bounds:
        """Bounds on dq at configuration q."""
        return Bounds(self.lower - q, self.upper - q)


class StepLimit:
    """Per-step displacement bound from the velocity limits.

    Args:
        velocity: joint velocity limits [rad/s].
        dt: time one step may take [s]; the step is at most ``velocity * dt``.
        scale: fraction of the velocity limit to use (0, 1].
    """

    def __init__(self, velocity: np.ndarray, dt: float, scale: float = 1.0) -> None:
        if dt <= 0 or not 0 < scale <= 1:
            raise ValueError(f"dt must be > 0 and scale in (0, 1], got dt={dt}, scale={scale}")
        self.max_step = np.asarray(velocity, dtype=float) * dt * scale

    def bounds(self) -> Bounds:
        """Bounds on dq [rad]."""
        return Bounds(-self.max_step, self.max_step)


def point_interaction_matrix(u: float, v: float, depth: float, k) -> np.ndarray:
    """2x6 image Jacobian L of a point feature, in pixels per (m, rad) of camera twist.

    The twist is expressed in the OpenCV camera frame (x right, y down, z forward), linear
    part first; Chaumette & Hutchinson (2006), eq. (11), scaled by the focal lengths.
    """
    x, y = (u - k.cx) / k.fx, (v - k.cy) / k.fy
    z = depth
    L = np.array(
        [
            [-1 / z, 0.0, x / z, x * y, -(1 + x * x), y],
            [0.0, -1 / z, y / z, 1 + y * y, -x * y, -x],
        ]
    )
    return np.diag([k.fx, k.fy]) @ L


class FieldOfView:
    """Eq. (8): keep the target's reference point inside a margin rectangle of the image.

    Args:
        intrinsics: the camera's intrinsics (width, height, fx, fy, cx, cy).
        margin: distance kept from the image border, as a fraction of width and height.
    """

    def __init__(self, intrinsics, margin: float) -> None:
        if not 0 <= margin < 0.5:
            raise ValueError(f"margin must be in [0, 0.5), got {margin}")
        self.k = intrinsics
        w, h = intrinsics.width, intrinsics.height
        self.box = Bounds(
            np.array([margin * w, margin * h]), np.array([(1 - margin) * w, (1 - margin) * h])
        )

    def constraint(self, e: np.ndarray, depth: float, jacobian_cv: np.ndarray) -> Constraint:
        """Linear constraint on dq from e_{t+1} = e_t + L J dq.

        Args:
            e: current pixel position of the reference point (u, v) [px].
            depth: its depth along the optical axis [m].
            jacobian_cv: 6xn camera Jacobian, twist in the OpenCV camera frame.
        """
        L = point_interaction_matrix(e[0], e[1], depth, self.k)
        return Constraint(L @ jacobian_cv, self.box.lower - e, self.box.upper - e)


class FilterProblem(NamedTuple):
    """One step's QP in piqp's form: min 1/2 x'Px + c'x, h_l <= Gx <= h_u, x_l <= x <= x_u.

    Its variable is the step in units of its own box, ``x = dq / scale``, and the cost and
    the view rows are normalised: every quantity is of order one, so piqp's default
    tolerances give the step within a median 3e-8 rad of cvxopt's at 1e-11 (bench/qp.py) in
    6-7 interior-point iterations, where the step in radians (~1e-3) needed 1e-11 and 9.
    """

    P: np.ndarray
    c: np.ndarray
    G: np.ndarray
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    scale: np.ndarray  # [rad] per unit of x


def build_filter_qp(
    v: np.ndarray,
    jacobian: np.ndarray,
    joint_box: Bounds,
    step_box: Bounds,
    fov: Constraint | None,
) -> FilterProblem:
    """Assemble eq. (5)-(8) for one step.

    Args:
        v: (6,) desired camera motion, in the frame ``jacobian`` maps to.
        jacobian: 6xn camera Jacobian.
        joint_box: eq. (7) bounds on dq.
        step_box: per-step bounds on dq.
        fov: eq. (8) constraint, or None when the target is not tracked.
    """
    n = jacobian.shape[1]
    lower = np.maximum(joint_box.lower, step_box.lower)
    upper = np.minimum(joint_box.upper, step_box.upper)
    half = (upper - lower) / 2
    scale = np.where(half > 0, half, 1.0)  # an empty box is reported by QPFilter.solve
    js = jacobian * scale
    jtj = js.T @ js
    cost = 1.0 / max(float(jtj.diagonal().max()), 1e-300)
    P = (2.0 * cost) * jtj + REGULARISATION * np.eye(n)
    c = (-2.0 * cost) * (js.T @ v)
    if fov is None:  # an inactive row keeps the problem's shape (and piqp's set-up) fixed
        G, h_l, h_u = np.zeros((2, n)), np.full(2, -INACTIVE), np.full(2, INACTIVE)
    else:
        G = fov.G * scale
        norm = np.linalg.norm(G, axis=1, keepdims=True)
        norm[norm == 0] = 1.0
        G, h_l, h_u = G / norm, fov.lower / norm[:, 0], fov.upper / norm[:, 0]
    return FilterProblem(
        np.asfortranarray(P),
        c,
        np.asfortranarray(G),
        h_l,
        h_u,
        lower / scale,
        upper / scale,
        scale,
    )


class FilterResult(NamedTuple):
    """The step to command and why it is what it is."""

    dq: np.ndarray  # [rad]
    ok: bool
    reason: str  # "solved", or why the step is zero
    solve_time_ms: float


class QPFilter:
    """Solves successive filter problems with piqp solvers, each set up once, then updated.

    The view rows (eq. 8) bind in few steps (in 13 % of bench/qp.py's random states, in none
    of `control evaluate --sessions 10`'s learned or IBVS steps: a servo keeps its target near
    the image centre), and piqp solves the box alone in two thirds of the time. So each step
    is solved with the box alone first; if that step already keeps the target inside the view
    box, it is the optimum with the view rows too (the problem is strictly convex, and
    constraints the optimum satisfies do not move it). Otherwise it is solved again with them.
    """

    def __init__(self) -> None:
        self._box, self._full = _solver(), _solver()
        self._ready: set[str] = set()

    def solve(self, problem: FilterProblem) -> FilterResult:
        """The optimal step, or a zero step with the reason when none is safe."""
        p = problem
        start = time.perf_counter()
        if self._run("box", p) == piqp.PIQP_SOLVED:
            x = _clipped(self._box, p)
            if _in_view(p, x, slack=0.0):
                return FilterResult(x * p.scale, True, "solved", _ms(start))
        if (p.x_l > p.x_u).any():
            j = int(np.argmax(p.x_l - p.x_u))
            return _refused(p, f"infeasible: joint {j} cannot satisfy its bounds", start)
        status = self._run("full", p)
        if status != piqp.PIQP_SOLVED:
            return _refused(p, f"infeasible: piqp status {status.name}", start)
        # The view rows are met by the solver only to its tolerance: checked with a slack.
        x = _clipped(self._full, p)
        if not _in_view(p, x, slack=FEASIBILITY_TOL):
            return _refused(p, "solution breaks the field-of-view bound", start)
        return FilterResult(x * p.scale, True, "solved", _ms(start))

    def _run(self, which: str, p: FilterProblem) -> piqp.Status:
        """Update (or set up) the ``box`` solver, or the ``full`` one with the view rows; solve."""
        solver = self._box if which == "box" else self._full
        rows = {"G": p.G, "h_l": p.h_l, "h_u": p.h_u} if which == "full" else {}
        if which in self._ready:
            solver.update(P=p.P, c=p.c, x_l=p.x_l, x_u=p.x_u, **rows)
        else:
            solver.setup(P=p.P, c=p.c, x_l=p.x_l, x_u=p.x_u, **rows)
            self._ready.add(which)
        return solver.solve()


def _clipped(solver: piqp.DenseSolver, p: FilterProblem) -> np.ndarray:
    """The solver's step clipped to its box, so the joint and step limits hold exactly."""
    return np.minimum(np.maximum(solver.result.x, p.x_l), p.x_u)


def _in_view(p: FilterProblem, x: np.ndarray, slack: float) -> bool:
    """Whether step ``x`` keeps the two view rows (u, v) within their bounds plus ``slack``.

    build_filter_qp always writes both rows (inactive ones without a view). They are unpacked
    as Python floats: an array or a generator over two rows costs a sizeable share of the filter.
    """
    (lu, lv), (hu, hv), (gu, gv) = p.h_l.tolist(), p.h_u.tolist(), (p.G @ x).tolist()
    return lu - slack <= gu <= hu + slack and lv - slack <= gv <= hv + slack


def _refused(p: FilterProblem, reason: str, start: float) -> FilterResult:
    """The zero step, with why no safe step was found."""
    return FilterResult(np.zeros(len(p.c)), False, reason, _ms(start))


def _solver() -> piqp.DenseSolver:
    solver = piqp.DenseSolver()
    solver.settings.verbose = False
    # The problem is scaled to order one (FilterProblem): piqp's own equilibration would only
    # repeat that, at a third of the solve's time.
    solver.settings.preconditioner_iter = 0
    return solver


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0
