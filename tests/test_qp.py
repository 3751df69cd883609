"""The QP filter never commands outside the limits or the view, and matches cvxopt."""

from __future__ import annotations

import numpy as np
import pytest

from control.qp import (
    FieldOfView,
    JointLimits,
    QPFilter,
    StepLimit,
    build_filter_qp,
    point_interaction_matrix,
)
from twin.camera import MJ_TO_CV, Intrinsics, project

K = Intrinsics(128, 96, 115.9, 115.9, 63.5, 47.5)
CV_TWIST = np.kron(np.eye(2), MJ_TO_CV)


def _cvxopt(problem):
    cvxopt = pytest.importorskip("cvxopt")
    n = problem.P.shape[0]
    eye = np.eye(n)
    G = np.vstack([eye, -eye, problem.G, -problem.G])
    h = np.concatenate([problem.x_u, -problem.x_l, problem.h_u, -problem.h_l])
    cvxopt.solvers.options.update(show_progress=False, abstol=1e-12, reltol=1e-12, feastol=1e-12)
    sol = cvxopt.solvers.qp(
        cvxopt.matrix(problem.P), cvxopt.matrix(problem.c), cvxopt.matrix(G), cvxopt.matrix(h)
    )
    return np.array(sol["x"]).ravel() * problem.scale if sol["status"] == "optimal" else None


def test_1000_random_states_stay_inside_limits_and_view(arm_kinematics) -> None:
    """Random states and commands, many pushing into a limit: every step is feasible, optimal.

    Judged against the arm's own limits (the model's, 20 mrad inside each) and half its
    velocity over 0.1 s, not against the bounds the filter computed from them.
    """
    kin = arm_kinematics
    inner_lower, inner_upper = kin.lower + 0.02, kin.upper - 0.02
    max_step = kin.velocity * 0.1 * 0.5
    limits = JointLimits(kin.lower, kin.upper, 0.02)
    step = StepLimit(kin.velocity, 0.1, 0.5)
    fov = FieldOfView(K, 0.05)
    qp = QPFilter()
    rng = np.random.default_rng(0)
    solved = 0
    differences, excess = [], []
    for i in range(1000):
        q = rng.uniform(inner_lower, inner_upper)
        if i % 4 == 0:  # park one joint on its margin and push into it
            j = rng.integers(6)
            q[j] = inner_upper[j] if rng.random() < 0.5 else inner_lower[j]
        J = kin.jacobian(q, local=True)
        v = rng.normal(0, 0.05, 6) * (5.0 if i % 4 == 0 else 1.0)
        e = rng.uniform(fov.box.lower, fov.box.upper)
        view = fov.constraint(e, rng.uniform(0.05, 0.3), CV_TWIST @ J)
        problem = build_filter_qp(v, J, limits.bounds(q), step.bounds(), view)
        res = qp.solve(problem)
        q_next = q + res.dq
        # exactly inside (to rounding): the solver's own tolerance is not the robot's
        assert np.all(q_next >= inner_lower - 1e-12) and np.all(q_next <= inner_upper + 1e-12)
        assert np.all(np.abs(res.dq) <= max_step * (1 + 1e-12))
        e_next = e + view.G @ res.dq
        assert np.all(e_next >= fov.box.lower - 1e-6) and np.all(e_next <= fov.box.upper + 1e-6)
        if res.ok:
            solved += 1
            if i % 10 == 0:
                ref = _cvxopt(problem)
                if ref is not None:
                    differences.append(np.abs(res.dq - ref).max())
                    residual = np.linalg.norm(v - J @ res.dq), np.linalg.norm(v - J @ ref)
                    excess.append(residual[0] - residual[1])
        else:
            np.testing.assert_array_equal(res.dq, 0.0)
    assert solved > 900 and len(differences) > 80
    # Near a singular arm the minimum is flat: steps 1e-6 rad apart can cost the same, so the
    # worst case is held to the cost: the camera motion misses v by at most 1 um (urad) more.
    assert np.median(differences) < 1e-8 and max(differences) < 1e-5
    assert max(excess) < 1e-6


def test_steps_whose_view_rows_bind_are_solved_with_them(arm_kinematics) -> None:
    """Where the view rows bind, the step is the optimum with them; elsewhere the box's.

    Where the step without the view rows would leave the view, the filter's step is cvxopt's
    with them, on the view box's edge; elsewhere it is that step itself.
    """
    kin = arm_kinematics
    limits, step = JointLimits(kin.lower, kin.upper, 0.02), StepLimit(kin.velocity, 0.08, 0.5)
    fov = FieldOfView(K, 0.05)
    qp, free = QPFilter(), QPFilter()
    rng = np.random.default_rng(3)
    binding = unbound = 0
    for _ in range(300):
        q = rng.uniform(limits.lower, limits.upper)
        J = kin.jacobian(q, local=True)
        v, e = rng.normal(0, 0.01, 6), rng.uniform(fov.box.lower, fov.box.upper)
        view = fov.constraint(e, rng.uniform(0.05, 0.3), CV_TWIST @ J)
        res = qp.solve(build_filter_qp(v, J, limits.bounds(q), step.bounds(), view))
        alone = free.solve(build_filter_qp(v, J, limits.bounds(q), step.bounds(), None))
        assert res.ok and alone.ok and res.reason == alone.reason == "solved"
        e_alone, e_next = e + view.G @ alone.dq, e + view.G @ res.dq
        inside = (e_alone >= fov.box.lower) & (e_alone <= fov.box.upper)
        if inside.all():
            unbound += 1
            np.testing.assert_array_equal(res.dq, alone.dq)
            continue
        binding += 1
        ref = _cvxopt(build_filter_qp(v, J, limits.bounds(q), step.bounds(), view))
        assert np.abs(res.dq - ref).max() < 1e-5
        edge = np.minimum(np.abs(e_next - fov.box.lower), np.abs(e_next - fov.box.upper))
        assert edge.min() < 1e-3  # pixels: the step stops on the edge it would have crossed
    assert binding > 20 and unbound > 200


def test_infeasible_problem_gives_a_zero_step_and_its_reason(arm_kinematics) -> None:
    """A field-of-view box the step bound cannot reach: zero step, reason given."""
    kin = arm_kinematics
    q = (kin.lower + kin.upper) / 2
    J = kin.jacobian(q, local=True)
    step = StepLimit(kin.velocity, 1e-4)
    fov = FieldOfView(K, 0.05)
    far_outside = np.array([-500.0, 40.0])  # the target is far left of the image
    problem = build_filter_qp(
        np.zeros(6),
        J,
        JointLimits(kin.lower, kin.upper, 0.02).bounds(q),
        step.bounds(),
        fov.constraint(far_outside, 0.2, CV_TWIST @ J),
    )
    res = QPFilter().solve(problem)
    assert res.ok is False and "infeasible" in res.reason
    np.testing.assert_array_equal(res.dq, np.zeros(6))
    np.testing.assert_array_equal(res.dq, 0.0)


def test_interaction_matrix_predicts_the_image_motion(arm_kinematics) -> None:
    """E + L J dq matches the true projection after a small joint step, to first order.

    Points up to 0.3 of the focal length off the axis and 1e-5 rad steps: the first-order
    error is below 1e-6 px, so a wrong sign in L's rotational terms (2 x^2 w f, ~1e-4 px) shows.
    """
    kin = arm_kinematics
    rng = np.random.default_rng(1)
    for _ in range(40):
        q = rng.uniform(kin.lower + 0.1, kin.upper - 0.1)
        T = kin.pose(q)
        point = T[:3, 3] - T[:3, 2] * 0.2 + T[:3, :2] @ rng.uniform(-0.06, 0.06, 2)
        u, v, z = project(point, T, K)[0]
        J = kin.jacobian(q, local=True)
        dq = rng.normal(0, 1e-5, 6)
        predicted = np.array([u, v]) + point_interaction_matrix(u, v, z, K) @ CV_TWIST @ J @ dq
        actual = project(point, kin.pose(q + dq), K)[0][:2]
        assert np.linalg.norm(predicted - actual) < 5e-6


def test_the_step_is_the_bounded_least_squares_step(arm_kinematics) -> None:
    """Without the view rows the filter's step minimises |J dq - v| in its box (eq. 5-7).

    The truth is scipy's bounded least squares (lsq_linear, another solver of the same
    problem): the step's residual within 1e-6 of the optimum's, whether the box binds or not,
    the step inside the box; and it reports "solved".
    """
    from scipy.optimize import lsq_linear

    kin, qp = arm_kinematics, QPFilter()
    limits, step = JointLimits(kin.lower, kin.upper, 0.05), StepLimit(kin.velocity, 0.08, 0.5)
    rng = np.random.default_rng(7)
    bound = 0
    for _ in range(30):
        q = rng.uniform(kin.lower + 0.1, kin.upper - 0.1)
        J = kin.jacobian(q, local=True)
        v = rng.normal(0, 1, 6) * rng.choice([1e-4, 1e-2])
        box = limits.bounds(q), step.bounds()
        res = qp.solve(build_filter_qp(v, J, *box, None))
        lo = np.maximum(box[0].lower, box[1].lower)
        hi = np.minimum(box[0].upper, box[1].upper)
        truth = lsq_linear(J, v, bounds=(lo, hi), tol=1e-12, lsmr_tol="auto").x
        assert res.ok and res.reason == "solved" and 0 < res.solve_time_ms < 1000
        assert np.all(res.dq >= lo - 1e-12) and np.all(res.dq <= hi + 1e-12)
        best, got = np.linalg.norm(J @ truth - v), np.linalg.norm(J @ res.dq - v)
        assert got <= best + 1e-6  # 1 um (urad) of camera motion: piqp's tolerance
        bound += bool(np.any(np.isclose(truth, lo) | np.isclose(truth, hi)))
    assert 5 < bound < 30  # both kinds of step were tried


def test_the_view_box_is_the_image_less_its_margin() -> None:
    """A 10 % margin on a 128 x 96 image: u in [12.8, 115.2], v in [9.6, 86.4]."""
    fov = FieldOfView(K, 0.1)
    c = fov.constraint(np.array([60.0, 40.0]), 0.3, np.eye(6))
    np.testing.assert_allclose(c.lower, np.array([12.8, 9.6]) - (60.0, 40.0))
    np.testing.assert_allclose(c.upper, np.array([115.2, 86.4]) - (60.0, 40.0))
    L = point_interaction_matrix(60.0, 40.0, 0.3, K)
    np.testing.assert_allclose(c.G, L)


def test_a_joint_outside_its_margin_is_named(arm_kinematics) -> None:
    """A joint beyond its limit margin by more than one step has no feasible box: named, zero."""
    kin = arm_kinematics
    q = (kin.lower + kin.upper) / 2
    limits, step = JointLimits(kin.lower, kin.upper, 0.02), StepLimit(kin.velocity, 0.08, 0.5)
    q[3] = limits.upper[3] + 2 * step.max_step[3]
    J = kin.jacobian(q, local=True)
    res = QPFilter().solve(build_filter_qp(np.zeros(6), J, limits.bounds(q), step.bounds(), None))
    assert not res.ok and res.reason == "infeasible: joint 3 cannot satisfy its bounds"
    np.testing.assert_array_equal(res.dq, 0.0)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda k: JointLimits(k.lower, k.upper, 10.0), "margin 10.0 rad leaves no range"),
        (lambda k: JointLimits([0.0], [0.25], 0.125), "margin 0.125 rad leaves no range"),
        (lambda k: StepLimit(k.velocity, 0.0, 0.5), "dt must be > 0"),
        (lambda k: StepLimit(k.velocity, 0.1, 0.0), "scale in (0, 1]"),
        (lambda k: StepLimit(k.velocity, 0.1, 1.5), "scale in (0, 1]"),
        (lambda k: FieldOfView(K, 0.5), "margin must be in [0, 0.5)"),
        (lambda k: FieldOfView(K, -0.1), "margin must be in [0, 0.5)"),
    ],
)
def test_filter_settings_that_leave_no_motion_are_refused(arm_kinematics, make, message) -> None:
    """A margin that closes a joint's range or the image, a step of no time: refused, named."""
    with pytest.raises(ValueError) as err:
        make(arm_kinematics)
    assert message in str(err.value)


def test_the_edge_settings_still_move(arm_kinematics) -> None:
    """A zero view margin, the whole velocity and the smallest step time are settings that work."""
    kin = arm_kinematics
    box = FieldOfView(K, 0.0).box
    np.testing.assert_array_equal(box.lower, [0.0, 0.0])
    np.testing.assert_array_equal(box.upper, [K.width, K.height])
    np.testing.assert_allclose(StepLimit(kin.velocity, 0.1, 1.0).max_step, kin.velocity * 0.1)
    limits = JointLimits(kin.lower, kin.upper, 0.0)
    assert limits.lower.dtype == np.float64
    np.testing.assert_array_equal(limits.lower, kin.lower)
