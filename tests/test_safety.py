"""jssa.safety: the safety index (6), the distance derivatives (12), the prediction (11), the
linearised constraint (13), the safe control QP (14) and the filters jssa / ssa / none."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from conftest import random_robot_state
from helpers import (
    RANDOM_STATE, SLACK_WEIGHT, assert_valid_output, box_best, check_row_promise, jssa_row, pair_for,
    project_halfspace_box, relaxed_halfspace_box, state_from_units,
)
from jssa.dynamics import TAU, cartesian_transition, step_joints
from jssa.human import HumanPose, human_capsules
from jssa.filters import FILTERS, make_filter
from jssa.safety import (
    FilterOutput, IndexParams, InvalidParameter, JSSAFilter, NoFilter, SafeControlQP, SSAFilter,
    admissible_jerk, check_lambdas, closing_time, distance_derivatives, index_after_human_step, index_bound,
    index_times_distance, linearized_constraint, predicted_relative_state, safety_index,
)

HYP = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
AC, BC = cartesian_transition(TAU)
U1 = np.zeros((9, 9)); U1[0:3, 0:3] = np.eye(3)  # noqa: E702
U2 = np.zeros((9, 9)); U2[0:3, 3:6] = np.eye(3)  # noqa: E702
U3 = np.zeros((9, 9)); U3[3:6, 3:6] = np.eye(3)  # noqa: E702
U4 = np.zeros((9, 9)); U4[0:3, 6:9] = np.eye(3)  # noqa: E702


# ---- helpers ----------------------------------------------------------------------------------
def exact_phi_rho(delta, p, radius_sum, bound=0.0):
    """(phi - b) * rho straight from (6) and (12), not through index_times_distance."""
    d, d_dot, d_ddot = distance_derivatives(delta, radius_sum)
    rho = d + radius_sum
    return (safety_index(d, d_dot, d_ddot, p) - bound) * rho


def numerical_gradient(f, x, h=1e-6):
    g = np.empty_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2 * h)
    return g


def random_delta(rng, min_rho=0.2):
    while True:
        delta = np.r_[rng.uniform(-1, 1, 3), rng.uniform(-1.5, 1.5, 3), rng.uniform(-5, 5, 3)]
        if np.linalg.norm(delta[0:3]) > min_rho:
            return delta


def moving_state_near_home(rng, robot):
    """The arm near home (so the critical point is on the forearm, wrist or tool), moving."""
    lim = robot.limits
    return (robot.home + rng.uniform(-0.3, 0.3, 6), rng.uniform(-0.3, 0.3, 6) * lim.velocity,
            rng.uniform(-0.5, 0.5, 6) * lim.acceleration)


def jssa_constraint(robot, params, q, dq, ddq, pair):
    """L, S, lo, hi exactly as the JSSA filter builds them, from the public functions."""
    pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
    delta = np.r_[pk.p - pair.agent_point, pk.v - pair.agent_velocity, pk.a]
    d, d_dot, d_ddot = distance_derivatives(delta, pair.radius_sum)
    phi = safety_index(d, d_dot, d_ddot, params)
    Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, TAU)
    BJ = BC @ pk.J
    phi_h = index_after_human_step(delta, pair.agent_velocity, params, pair.radius_sum, TAU) if params.credit == "robot" else None
    t_close = closing_time(d, d_dot, params.d_min) if params.rate == "closing" else math.inf
    b = index_bound(phi, params, TAU, phi_h, t_close) if phi > 0 else 0.0
    L, S = linearized_constraint(Delta, BJ, params, pair.radius_sum, b)
    lo, hi = admissible_jerk(ddq, robot.limits, TAU, q, dq)
    return L, S, lo, hi, Delta, BJ, b, phi


# ---- lambdas --------------------------------------------------------------------------------------
@pytest.mark.parametrize("l1, l2, why", [
    (1.0, 1.0, r"complex"),            # 1 - 4 < 0
    (6.0, 10.0, r"complex"),
    (-3.0, 1.0, r"lambda1 = -3 <= 0"),
    (0.0, 1.0, r"lambda1 = 0 <= 0"),
    (-1.0, 0.0, r"lambda1 = -1 <= 0"),
    (0.0, 0.0, r"lambda1 = 0 <= 0"),
    (3.0, -1.0, r"positive real root"),
    (float("nan"), 1.0, r"finite"),
    (3.0, float("inf"), r"finite"),
])
def test_check_lambdas_rejects_roots_that_are_not_negative_real_and_says_why(l1, l2, why):
    with pytest.raises(InvalidParameter, match=why):
        check_lambdas(l1, l2)
    with pytest.raises(InvalidParameter, match=why):
        IndexParams(lambda1=l1, lambda2=l2)


def test_check_lambdas_complex_message_names_the_polynomial_and_the_roots():
    with pytest.raises(InvalidParameter) as e:
        check_lambdas(1.0, 1.0)
    msg = str(e.value)
    assert "1 + 1 s + 1 s^2" in msg and "-0.5 +- 0.866i" in msg


@pytest.mark.parametrize("l1, l2", [(3.0, 1.0), (2.0, 1.0), (1.0, 0.0)] + [(a, b) for a in (6, 7, 8) for b in (6, 7, 8)])
def test_check_lambdas_accepts_the_papers_values_and_the_double_root(l1, l2):
    check_lambdas(float(l1), float(l2))
    p = IndexParams(lambda1=float(l1), lambda2=float(l2))
    assert (p.lambda1, p.lambda2) == (l1, l2)
    if l2:
        roots = np.roots([l2, l1, 1.0])
        assert np.all(np.abs(roots.imag) < 1e-6) and np.all(roots.real < 0)


@settings(max_examples=100, deadline=None)
@given(l1=st.floats(-10, 10), l2=st.floats(-10, 10))
def test_check_lambdas_accepts_exactly_the_polynomials_with_negative_real_roots(l1, l2):
    assume(not (l1 == 0 and l2 == 0))
    assume(abs(l1 * l1 - 4 * l2) > 1e-6 and abs(l2) > 1e-6 or l2 == 0)
    roots = np.roots([l2, l1, 1.0]) if l2 != 0 else np.array([-1.0 / l1 if l1 else np.inf])
    ok = bool(np.all(np.abs(np.imag(roots)) < 1e-12) and np.all(np.real(roots) < 0))
    if ok:
        check_lambdas(l1, l2)
    else:
        with pytest.raises(InvalidParameter):
            check_lambdas(l1, l2)


@pytest.mark.parametrize("kwargs, why", [
    (dict(d_min=-0.01), "d_min"), (dict(d_min=float("nan")), "d_min"), (dict(eta=-1.0), "eta"),
    (dict(credit="person"), "credit"), (dict(rate="fast"), "rate"),
])
def test_index_params_reject_a_negative_or_nan_margin_and_rate(kwargs, why):
    with pytest.raises(InvalidParameter, match=why):
        IndexParams(**kwargs)


def test_index_params_defaults_are_the_papers():
    p = IndexParams()
    assert (p.d_min, p.lambda1, p.lambda2) == (0.05, 3.0, 1.0)


def test_index_params_default_switching_rule_is_the_arms_own_share_at_the_closing_rate():
    p = IndexParams()
    assert (p.eta, p.kappa, p.credit, p.rate) == (0.5, 0.0, "robot", "closing")


# ---- the index and the distance derivatives -----------------------------------------------------
def test_safety_index_is_eq6():
    p = IndexParams(d_min=0.05, lambda1=3.0, lambda2=1.0)
    assert safety_index(0.4, -0.5, 0.2, p) == pytest.approx(0.05**2 - 0.4**2 + 3 * 0.5 - 0.2, abs=1e-15)


def test_distance_derivatives_match_finite_differences_along_a_relative_trajectory(rng):
    h = 1e-4
    for _ in range(30):
        dp, dv, da, dj = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3), rng.uniform(-10, 10, 3)
        if np.linalg.norm(dp) < 0.2:
            continue
        r = float(rng.uniform(0, 0.15))
        traj = lambda t: np.linalg.norm(dp + dv * t + da * t**2 / 2 + dj * t**3 / 6) - r  # noqa: E731
        d, d_dot, d_ddot = distance_derivatives(np.r_[dp, dv, da], r)
        assert d == pytest.approx(traj(0.0), abs=1e-14)
        assert d_dot == pytest.approx((traj(h) - traj(-h)) / (2 * h), abs=1e-6)
        assert d_ddot == pytest.approx((traj(h) - 2 * traj(0.0) + traj(-h)) / h**2, abs=1e-3)


def test_distance_derivatives_stay_finite_when_the_points_coincide():
    d, d_dot, d_ddot = distance_derivatives(np.r_[np.zeros(3), 1.0, 0.0, 0.0, np.zeros(3)], 0.2)
    assert all(math.isfinite(x) for x in (d, d_dot, d_ddot))


def test_index_times_distance_value_is_phi_times_rho(rng):
    p = IndexParams(d_min=0.05, lambda1=3.0, lambda2=1.0)
    for _ in range(20):
        delta, r = random_delta(rng), float(rng.uniform(0, 0.2))
        value, _ = index_times_distance(delta, p, r)
        assert value == pytest.approx(exact_phi_rho(delta, p, r), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("lambdas", [(3.0, 1.0), (8.0, 6.0), (1.0, 0.0)])
def test_index_times_distance_gradient_equals_the_numerical_gradient(rng, lambdas):
    p = IndexParams(d_min=0.05, lambda1=lambdas[0], lambda2=lambdas[1])
    for _ in range(20):
        delta, r = random_delta(rng), float(rng.uniform(0, 0.2))
        _, grad = index_times_distance(delta, p, r)
        num = numerical_gradient(lambda x: index_times_distance(x, p, r)[0], delta)
        np.testing.assert_allclose(grad, num, rtol=1e-6, atol=1e-6)


def test_the_papers_loose_gradient_differs_from_the_exact_one(rng):
    """(13) writes L = 2 (l1 D'U2 + l2 D'U3 + l2 D'U4) B J, i.e. -grad(phi d) = 2 (l1 U2 + l2 U3 + l2 U4)' D:
    U2 and U4 are not symmetric, and the d_min^2 rho, rho^3 and w^2/rho^2 terms are dropped."""
    p = IndexParams()
    worst_paper, worst_exact = 0.0, 0.0
    for _ in range(20):
        delta = random_delta(rng)
        _, grad = index_times_distance(delta, p, 0.0)
        num = numerical_gradient(lambda x: exact_phi_rho(x, p, 0.0), delta)
        paper = -2.0 * (p.lambda1 * U2 + p.lambda2 * U3 + p.lambda2 * U4).T @ delta
        worst_exact = max(worst_exact, np.max(np.abs(grad - num)) / np.max(np.abs(num)))
        worst_paper = max(worst_paper, np.max(np.abs(paper - num)) / np.max(np.abs(num)))
    assert worst_exact < 1e-6
    assert worst_paper > 0.1
    # concretely: the paper's has no d(dp) part from lambda1 and doubles the dv part
    delta = np.r_[0.5, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0]
    paper = -2.0 * (p.lambda1 * U2 + p.lambda2 * U3 + p.lambda2 * U4).T @ delta
    _, grad = index_times_distance(delta, p, 0.0)
    assert paper[4] == pytest.approx(2 * 0.0 * p.lambda1 - 2 * p.lambda2 * 0.3)
    assert grad[1] == pytest.approx(-p.lambda1 * 0.3, rel=1e-9)  # d/d dp_y of -l1 dp'dv
    assert paper[1] == 0.0


# ---- prediction and linearisation --------------------------------------------------------------
def test_predicted_relative_state_is_eq11_with_the_constant_velocity_human(robot, distance_model, shape, rng):
    q, dq, ddq = random_robot_state(rng, robot)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.9, 0.0, np.pi), (-0.6, 0.1, 0.0))
    pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
    Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, TAU)
    M = np.r_[pk.p, pk.v, pk.a]
    H_next = np.r_[pair.agent_point + TAU * pair.agent_velocity, pair.agent_velocity, np.zeros(3)]
    np.testing.assert_allclose(Delta, AC @ M + BC @ pk.drift - H_next, atol=1e-14)


def test_predicted_state_plus_bj_u_is_the_robots_next_relative_state_to_second_order(robot, distance_model, shape, rng):
    """The Cartesian triple integrator of the critical point (8)-(11) against the arm integrated in
    joint space (1) and its forward kinematics: the error falls like tau^2 in the acceleration."""
    q, dq, ddq = moving_state_near_home(rng, robot)
    u = rng.uniform(-1, 1, 6) * robot.limits.jerk
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.9, 0.0, np.pi), (-0.8, 0.0, 0.0))
    assert pair.robot_link >= 3  # a point the whole arm moves
    errors = []
    for tau in (TAU, TAU / 4):
        ACt, BCt = cartesian_transition(tau)
        pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
        Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, tau)
        pred = Delta + BCt @ pk.J @ u
        q1, dq1, ddq1 = step_joints(q, dq, ddq, u, tau)
        pk1 = robot.point_kinematics(q1, dq1, ddq1, pair.joint_id, pair.point_in_joint)
        true = np.r_[pk1.p - pair.agent_point - tau * pair.agent_velocity, pk1.v - pair.agent_velocity, pk1.a]
        errors.append(np.abs(pred - true))
    e, e4 = errors
    assert e[0:3].max() < 1e-6 and e[3:6].max() < 1e-3 and e[6:9].max() < 0.05
    assert e4[6:9].max() < e[6:9].max() / 10  # ~16 for tau^2


@pytest.mark.parametrize("bound", [0.0, 0.7])
def test_linearized_constraint_s_minus_l_u_is_exact_phi_rho_to_first_order(robot, distance_model, shape, rng, bound):
    """S - L u against the exact (phi - b) * rho of the predicted state Delta + BJ u: the error is
    second order, it shrinks 100-fold when u shrinks 10-fold."""
    p = IndexParams()
    for _ in range(5):
        q, dq, ddq = moving_state_near_home(rng, robot)
        pair = pair_for(robot, distance_model, shape, q, HumanPose(0.8, 0.1, np.pi), (-0.7, 0.2, 0.0))
        assert pair.robot_link >= 3
        pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
        Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, TAU)
        BJ = BC @ pk.J
        L, S = linearized_constraint(Delta, BJ, p, pair.radius_sum, bound)
        assert S == pytest.approx(exact_phi_rho(Delta, p, pair.radius_sum, bound), rel=1e-12, abs=1e-12)
        u0 = 20.0 * rng.uniform(-1, 1, 6) * robot.limits.jerk  # large, to lift the error above round-off
        errs = []
        for scale in (1.0, 0.1, 0.01):
            u = scale * u0
            errs.append(abs(exact_phi_rho(Delta + BJ @ u, p, pair.radius_sum, bound) - (S - L @ u)))
        assert errs[1] < errs[0] * 0.02 + 1e-13 and errs[2] < errs[1] * 0.02 + 1e-13
        # and first order is right: the change is L u, not merely small
        u = 0.01 * u0
        change = exact_phi_rho(Delta + BJ @ u, p, pair.radius_sum, bound) - S
        assert change == pytest.approx(-(L @ u), rel=1e-2)


def test_linearized_constraint_differs_from_the_papers_l(robot, distance_model, shape, rng):
    p = IndexParams()
    q, dq, ddq = moving_state_near_home(rng, robot)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.8, 0.0, np.pi), (-0.7, 0.0, 0.0))
    assert pair.robot_link >= 3
    pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
    Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, TAU)
    BJ = BC @ pk.J
    L, _ = linearized_constraint(Delta, BJ, p, 0.0)
    L_paper = 2.0 * (p.lambda1 * Delta @ U2 + p.lambda2 * Delta @ U3 + p.lambda2 * Delta @ U4) @ BJ
    L_num = -numerical_gradient(lambda u: exact_phi_rho(Delta + BJ @ u, p, 0.0), np.zeros(6), h=1.0)
    np.testing.assert_allclose(L, L_num, rtol=1e-5, atol=1e-12 + 1e-6 * np.abs(L_num).max())
    assert np.max(np.abs(L_paper - L_num)) > 1e-3 * np.max(np.abs(L_num))


def test_index_bound_is_zero_inside_the_safe_set_and_a_decrease_outside():
    p = IndexParams(eta=0.5)
    assert index_bound(-1.0, p, TAU) == 0.0
    assert index_bound(0.0, p, TAU) == 0.0
    assert index_bound(2.0, p, TAU) == pytest.approx(2.0 - 0.5 * TAU)
    assert index_bound(0.001, p, TAU) == 0.0


@given(phi=st.floats(-5.0, 10.0), eta=st.floats(0.0, 5.0), kappa=st.floats(0.0, 100.0))
@HYP
def test_index_bound_without_the_person_or_the_closing_time_is_the_papers_rule(phi, eta, kappa):
    for credit, rate in (("all", "fixed"), ("robot", "closing")):
        p = IndexParams(eta=eta, kappa=kappa, credit=credit, rate=rate)
        want = 0.0 if phi <= 0 else max(0.0, min(phi - eta * TAU, (1.0 - kappa * TAU) * phi))
        assert index_bound(phi, p, TAU) == pytest.approx(want, abs=1e-12)


def test_index_bound_does_not_credit_the_persons_motion_but_charges_it():
    p = IndexParams(eta=0.5)
    # the person's motion alone takes phi from 2.0 to 1.5: the arm must still take off eta tau
    assert index_bound(2.0, p, TAU, phi_human=1.5) == pytest.approx(1.5 - 0.5 * TAU)
    # it raises phi to 2.5: the arm must make up for it as in the paper's rule
    assert index_bound(2.0, p, TAU, phi_human=2.5) == pytest.approx(2.0 - 0.5 * TAU)
    # never below the safe set's boundary
    assert index_bound(2.0, p, TAU, phi_human=-1.0) == 0.0


def test_closing_time_is_the_time_to_d_min_at_the_present_speed():
    assert closing_time(0.25, -0.5, 0.05) == pytest.approx(0.4)
    assert closing_time(0.25, 0.0, 0.05) == math.inf and closing_time(0.25, 0.3, 0.05) == math.inf
    assert closing_time(0.05, -0.5, 0.05) == 0.0 and closing_time(0.01, 0.5, 0.05) == 0.0


def test_index_bound_at_the_closing_rate_takes_phi_to_zero_by_the_time_d_reaches_d_min():
    p = IndexParams(eta=0.0)
    phi, t0 = 3.0, 0.4  # d reaches d_min in 0.4 s at the present closing speed
    ticks = int(round(t0 / TAU))
    for k in range(ticks):
        phi = index_bound(phi, p, TAU, t_close=t0 - k * TAU)  # the arm meets the bound exactly
    assert phi == pytest.approx(0.0, abs=1e-9)
    # a slow approach asks for little more than the fixed rate; d <= d_min asks for 0 at once
    assert index_bound(0.2, IndexParams(), TAU, t_close=20.0) == pytest.approx(0.2 - 0.5 * TAU)
    assert index_bound(2.0, p, TAU, t_close=0.0) == 0.0 and index_bound(2.0, p, TAU, t_close=math.inf) == 2.0


def test_index_after_human_step_moves_only_the_person(rng):
    p = IndexParams()
    for _ in range(20):
        delta = random_delta(rng)
        before = delta.copy()
        assert index_after_human_step(delta, np.zeros(3), p, 0.1, TAU) == pytest.approx(
            safety_index(*distance_derivatives(delta, 0.1), p))
        v_h = rng.uniform(-1, 1, 3)
        moved = delta.copy()
        moved[0:3] -= TAU * v_h
        assert index_after_human_step(delta, v_h, p, 0.1, TAU) == pytest.approx(
            safety_index(*distance_derivatives(moved, 0.1), p))
        np.testing.assert_array_equal(delta, before)  # not changed in place


# ---- U -----------------------------------------------------------------------------------------
def test_admissible_jerk_keeps_the_next_acceleration_within_its_limit(robot, rng):
    lim = robot.limits
    for _ in range(200):
        ddq = rng.uniform(-1, 1, 6) * lim.acceleration
        lo, hi = admissible_jerk(ddq, lim, TAU)
        assert np.all(lo <= hi)
        assert np.all(lo >= -lim.jerk) and np.all(hi <= lim.jerk)
        assert np.all(lo <= 0) and np.all(hi >= 0)  # u = 0 is always admissible from within the limits
        for u in (lo, hi, rng.uniform(lo, hi)):
            assert np.all(np.abs(ddq + TAU * u) <= lim.acceleration * (1 + 1e-12))


def test_admissible_jerk_is_the_jerk_box_away_from_the_acceleration_limit_and_tight_at_it(robot):
    lim = robot.limits
    lo, hi = admissible_jerk(np.zeros(6), lim, TAU)
    np.testing.assert_array_equal(lo, -lim.jerk)
    np.testing.assert_array_equal(hi, lim.jerk)
    ddq = lim.acceleration * 0.999
    lo, hi = admissible_jerk(ddq, lim, TAU)
    np.testing.assert_allclose(hi, (lim.acceleration - ddq) / TAU, rtol=1e-9)
    np.testing.assert_array_equal(lo, -lim.jerk)


def test_admissible_jerk_beyond_the_limit_steers_back_and_stays_a_box(robot):
    lim = robot.limits
    ddq = lim.acceleration * 1.5
    lo, hi = admissible_jerk(ddq, lim, TAU)
    assert np.all(lo <= hi) and np.all(hi < 0)


def test_admissible_jerk_without_state_limits_nearby_is_the_plain_box(robot):
    lim = robot.limits
    plain = admissible_jerk(np.zeros(6), lim, TAU)
    with_state = admissible_jerk(np.zeros(6), lim, TAU, robot.home, np.zeros(6))
    np.testing.assert_array_equal(plain[0], with_state[0])
    np.testing.assert_array_equal(plain[1], with_state[1])


# ---- the QP (14) -----------------------------------------------------------------------------------
def random_feasible_problem(rng, jmax):
    lo = -jmax * rng.uniform(0.2, 1.0, jmax.size)
    hi = jmax * rng.uniform(0.2, 1.0, jmax.size)
    L = rng.normal(size=jmax.size) * 10 ** rng.uniform(-4, -2)
    u_nom = rng.uniform(lo, hi)
    best = float(np.where(L > 0, hi, lo) @ L)
    S = float(rng.uniform(L @ u_nom, best))
    return u_nom, L, S, lo, hi


def test_safe_control_qp_equals_the_closed_form_projection_on_random_feasible_problems(robot, rng):
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    errors = []
    for _ in range(80):
        u_nom, L, S, lo, hi = random_feasible_problem(rng, jmax)
        u, infeasible = qp.solve(u_nom, L, S, lo, hi)
        ref = project_halfspace_box(u_nom, L, S, lo, hi)
        assert not infeasible
        assert np.all(u >= lo) and np.all(u <= hi)
        assert L @ u >= S - 1e-9 * float(np.abs(L) @ jmax)
        errors.append(np.max(np.abs(u - ref) / jmax))
        # the QP's cost is the projection's (the minimum), to solver precision
        assert np.sum((u - u_nom) ** 2) <= np.sum((ref - u_nom) ** 2) * (1 + 1e-5) + 1e-9
    errors = np.array(errors)
    # typically ~1e-8 of the bound; piqp's interior point stops at a few 1e-5 on about 1 draw in 200
    assert np.median(errors) < 1e-6
    assert np.percentile(errors, 90) < 1e-5
    assert errors.max() < 1e-4


def test_safe_control_qp_with_a_diagonal_v_is_the_weighted_projection(robot, rng):
    jmax = robot.limits.jerk
    w = rng.uniform(0.2, 5.0, 6)
    qp = SafeControlQP(6, jmax, V=np.diag(w))
    for _ in range(10):
        u_nom, L, S, lo, hi = random_feasible_problem(rng, jmax)
        u, infeasible = qp.solve(u_nom, L, S, lo, hi)
        # KKT: u(mu) = clip(u_nom + mu V^-1 L, lo, hi) with L u(mu) = S; bisection on mu
        u_of = lambda mu: np.clip(u_nom + mu * L / w, lo, hi)  # noqa: E731
        if L @ np.clip(u_nom, lo, hi) >= S:
            ref = np.clip(u_nom, lo, hi)
        else:
            a, b = 0.0, 1.0
            while L @ u_of(b) < S:
                b *= 2
            for _ in range(200):
                m = 0.5 * (a + b)
                a, b = (m, b) if L @ u_of(m) < S else (a, m)
            ref = u_of(b)
        assert not infeasible
        np.testing.assert_allclose(u, ref, atol=1e-4 * jmax.max())


@pytest.mark.parametrize("infeasible_row", [False, True])
def test_safe_control_qp_with_a_full_v_is_the_nearest_point_in_the_v_metric(rng, infeasible_row):
    """V != I, not diagonal, in two joints: the command against a brute-force search of a
    401 x 401 grid of the box: where the row can be met, the feasible grid point nearest the
    nominal in (u - u_nom)' V (u - u_nom) is no nearer than the command; where it cannot, the
    same for the relaxed cost (the deviation in units of mean(diag(D V D)) plus the slack's)."""
    scale = np.array([2.0, 5.0])
    g = np.stack(np.meshgrid(np.linspace(-1, 1, 401) * scale[0], np.linspace(-1, 1, 401) * scale[1]), -1).reshape(-1, 2)
    for _ in range(10):
        A = rng.normal(size=(2, 2))
        V = A @ A.T + 0.2 * np.eye(2)
        qp = SafeControlQP(2, scale, V=V)
        u_nom = rng.uniform(-1.5, 1.5, 2) * scale
        L = rng.normal(size=2)
        best = float(np.abs(L) @ scale)
        S = best * (1.3 if infeasible_row else float(rng.uniform(-0.5, 0.9)))
        u, infeasible = qp.solve(u_nom, L, S, -scale, scale)
        assert infeasible == infeasible_row
        dev = lambda x: np.einsum("...i,ij,...j->...", x - u_nom, V, x - u_nom)  # noqa: E731
        if not infeasible_row:
            assert L @ u >= S - 1e-6 * best
            assert dev(u) <= dev(g[g @ L >= S]).min() * (1 + 1e-6) + 1e-9
        else:
            m = float(np.mean(np.diag(np.diag(scale) @ V @ np.diag(scale))))
            cost = lambda x: dev(x) / m + SLACK_WEIGHT * np.maximum(0.0, S - x @ L) ** 2  # noqa: E731
            assert cost(u) <= cost(g).min() * (1 + 1e-6) + 1e-9


def test_safe_control_qp_passes_a_nominal_that_already_satisfies_the_constraint(robot, rng):
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    u_nom = rng.uniform(-0.5, 0.5, 6) * jmax
    L = rng.normal(size=6) * 1e-3
    u, infeasible = qp.solve(u_nom, L, float(L @ u_nom) - 1.0, -jmax, jmax)
    assert not infeasible
    np.testing.assert_allclose(u, u_nom, atol=1e-5 * jmax.max())


def infeasible_problem(rng, jmax):
    lo = -jmax * rng.uniform(0.2, 1.0, 6)
    hi = jmax * rng.uniform(0.2, 1.0, 6)
    L = rng.normal(size=6) * 1e-3
    u_nom = rng.uniform(lo, hi)
    best = float(np.where(L > 0, hi, lo) @ L)
    return u_nom, L, best + abs(best) * 0.5 + 1e-3, lo, hi, best


def test_safe_control_qp_flags_an_infeasible_problem_and_stays_in_the_box(robot, rng):
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    for _ in range(20):
        u_nom, L, S, lo, hi, best = infeasible_problem(rng, jmax)
        u, infeasible = qp.solve(u_nom, L, S, lo, hi)
        assert infeasible
        assert np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)
        assert L @ u > L @ u_nom  # never the unchecked nominal: it does better for safety


def test_safe_control_qp_infeasible_solution_nearly_maximises_l_u_over_the_box(robot, rng):
    """The issue: 'use the jerk in U that does the most for safety'."""
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    for _ in range(20):
        u_nom, L, S, lo, hi, best = infeasible_problem(rng, jmax)
        u, infeasible = qp.solve(u_nom, L, S, lo, hi)
        gain, best_gain = L @ u - L @ u_nom, best - L @ u_nom
        assert gain >= 0.99 * best_gain


def test_safe_control_qp_with_no_control_authority_flags_and_keeps_the_clipped_nominal(robot):
    """L = 0 (the critical point on the J1 axis, say): nothing helps; do not throw the arm about."""
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    u_nom = 2.0 * jmax
    u, infeasible = qp.solve(u_nom, np.zeros(6), 0.5, -jmax, jmax)
    assert infeasible
    np.testing.assert_allclose(u, jmax, rtol=1e-4)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_safe_control_qp_with_no_control_authority_and_a_constraint_that_holds_returns_the_nominal(robot):
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    u, infeasible = qp.solve(0.3 * jmax, np.zeros(6), -0.5, -jmax, jmax)
    assert not infeasible
    np.testing.assert_allclose(u, 0.3 * jmax, rtol=1e-6)


def test_safe_control_qp_rejects_a_cost_that_is_not_positive_definite(robot):
    with pytest.raises(InvalidParameter, match="positive definite"):
        SafeControlQP(6, robot.limits.jerk, V=np.diag([1, 1, 1, 1, 1, 0.0]))
    with pytest.raises(InvalidParameter):
        SafeControlQP(6, robot.limits.jerk, V=np.eye(5))


def test_project_halfspace_box_is_the_nearest_point_of_the_set(rng):
    """The reference itself, against a brute-force search over the feasible set."""
    lo, hi = -np.ones(2), np.ones(2)
    for _ in range(20):
        u_nom = rng.uniform(-2, 2, 2)
        L = rng.normal(size=2)
        S = float(rng.uniform(-np.abs(L).sum(), np.abs(L).sum() * 0.9))
        u = project_halfspace_box(u_nom, L, S, lo, hi)
        g = np.stack(np.meshgrid(np.linspace(-1, 1, 401), np.linspace(-1, 1, 401)), -1).reshape(-1, 2)
        g = g[g @ L >= S]
        assert L @ u >= S - 1e-9 and np.all(np.abs(u) <= 1)
        assert np.linalg.norm(u - u_nom) <= np.min(np.linalg.norm(g - u_nom, axis=1)) + 1e-12


# ---- the filters ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def jssa_filter(robot):
    return JSSAFilter(robot, IndexParams(), TAU)


def test_jssa_passes_a_safe_nominal_through_unchanged(robot, distance_model, shape, jssa_filter, rng):
    q, dq, ddq = robot.home.copy(), np.zeros(6), np.zeros(6)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(3.0, 0.0, np.pi))
    for _ in range(5):
        u_nom = rng.uniform(-0.5, 0.5, 6) * robot.limits.jerk
        out = jssa_filter(q, dq, ddq, u_nom, pair)
        assert isinstance(out, FilterOutput)
        np.testing.assert_array_equal(out.u, u_nom)
        assert out.active is False and out.infeasible is False
        assert out.phi < 0 and out.d == pair.distance


def unsafe_setup(robot, distance_model, shape):
    """The arm at home at rest, a human 0.6 m from the tool, walking at it at 1 m/s."""
    q, dq, ddq = robot.home.copy(), np.zeros(6), np.zeros(6)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.8, 0.0, np.pi), (-1.0, 0.0, 0.0))
    return q, dq, ddq, pair


def test_jssa_modifies_an_unsafe_nominal_so_that_l_u_meets_s(robot, distance_model, shape, jssa_filter):
    p = IndexParams()
    q, dq, ddq, pair = unsafe_setup(robot, distance_model, shape)
    L, S, lo, hi, Delta, BJ, b, phi = jssa_constraint(robot, p, q, dq, ddq, pair)
    assert phi > 0
    u_nom = -0.3 * np.sign(L) * robot.limits.jerk  # toward the human
    assert L @ u_nom < S
    out = jssa_filter(q, dq, ddq, u_nom, pair)
    assert out.active and not out.infeasible
    assert L @ out.u >= S - 1e-8 * float(np.abs(L) @ robot.limits.jerk)
    assert np.all(out.u >= lo) and np.all(out.u <= hi)
    assert not np.allclose(out.u, u_nom)
    np.testing.assert_allclose(out.u, project_halfspace_box(u_nom, L, S, lo, hi), atol=1e-4 * robot.limits.jerk.max())
    # and the predicted index meets its bound (to the linearisation's accuracy)
    assert exact_phi_rho(Delta + BJ @ out.u, p, pair.radius_sum, b) <= 1e-6


def passing_person_setup(robot, distance_model, shape):
    """The arm at home at rest, a person 6 cm from the tool walking past it obliquely: phi > 0,
    and the person's own motion lowers phi by far more than eta tau per tick."""
    q, dq, ddq = robot.home.copy(), np.zeros(6), np.zeros(6)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.75, 0.0, np.pi), (-0.6, 0.5, 0.0))
    return q, dq, ddq, pair


@pytest.mark.parametrize("credit, rate", [("robot", "fixed"), ("all", "closing"), ("robot", "closing")])
def test_a_positive_index_that_falls_by_the_persons_motion_alone_no_longer_lets_an_idle_arm_through(
        robot, distance_model, shape, credit, rate):
    q, dq, ddq, pair = passing_person_setup(robot, distance_model, shape)
    paper = JSSAFilter(robot, IndexParams(credit="all", rate="fixed"), TAU)
    out = paper(q, dq, ddq, np.zeros(6), pair)
    assert out.phi > 0 and pair.distance < 0.1
    assert not out.active  # the paper's rule: phi falls by itself, the idle arm passes
    p = IndexParams(credit=credit, rate=rate)
    new = JSSAFilter(robot, p, TAU)
    out = new(q, dq, ddq, np.zeros(6), pair)
    assert out.active
    L, S, lo, hi, Delta, BJ, b, phi = jssa_constraint(robot, p, q, dq, ddq, pair)
    assert L @ out.u >= S - 1e-8 * float(np.abs(L) @ robot.limits.jerk)
    if credit == "robot":  # the arm's own share of the fall is at least eta tau
        pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
        delta = np.r_[pk.p - pair.agent_point, pk.v - pair.agent_velocity, pk.a]
        phi_h = index_after_human_step(delta, pair.agent_velocity, p, pair.radius_sum, TAU)
        assert exact_phi_rho(Delta + BJ @ out.u, p, pair.radius_sum, phi_h - p.eta * TAU) <= 1e-6


def test_the_papers_rule_stays_reachable_and_matches_the_default_rule_where_nobody_moves(robot, distance_model, shape, rng):
    q, dq, ddq = moving_state_near_home(rng, robot)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.8, 0.0, np.pi))  # the person stands still
    u_nom = rng.uniform(-0.5, 0.5, 6) * robot.limits.jerk
    paper = JSSAFilter(robot, IndexParams(credit="all", rate="fixed"), TAU)(q, dq, ddq, u_nom, pair)
    own = JSSAFilter(robot, IndexParams(credit="robot", rate="fixed"), TAU)(q, dq, ddq, u_nom, pair)
    np.testing.assert_allclose(own.u, paper.u, atol=1e-6 * robot.limits.jerk.max())


def test_jssa_reports_the_critical_quantities_of_x_k(robot, distance_model, shape, jssa_filter):
    q, dq, ddq, pair = unsafe_setup(robot, distance_model, shape)
    out = jssa_filter(q, dq, ddq, np.zeros(6), pair)
    pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
    delta = np.r_[pk.p - pair.agent_point, pk.v - pair.agent_velocity, pk.a]
    d, d_dot, d_ddot = distance_derivatives(delta, pair.radius_sum)
    assert out.d == pair.distance and d == pytest.approx(pair.distance, abs=1e-9)
    assert out.d_dot == pytest.approx(d_dot) and out.d_ddot == pytest.approx(d_ddot)
    assert out.phi == pytest.approx(safety_index(d, d_dot, d_ddot, IndexParams()))
    assert out.rel_velocity == pytest.approx(1.0, rel=1e-9)  # the arm is at rest, the human walks at 1 m/s
    assert out.rel_acceleration == pytest.approx(0.0, abs=1e-12)


def test_jssa_solves_eq14_for_the_true_nominal_when_the_nominal_is_outside_u(robot, distance_model, shape, jssa_filter):
    q, dq, ddq, pair = unsafe_setup(robot, distance_model, shape)
    L, S, lo, hi, *_ = jssa_constraint(robot, IndexParams(), q, dq, ddq, pair)
    u_nom = -3.0 * np.sign(L) * robot.limits.jerk * np.array([1.0, 0.2, 1.0, 0.1, 1.0, 0.3])
    assert np.any(u_nom < lo) or np.any(u_nom > hi)
    out = jssa_filter(q, dq, ddq, u_nom, pair)
    want = project_halfspace_box(u_nom, L, S, lo, hi)
    np.testing.assert_allclose(out.u, want, atol=1e-4 * robot.limits.jerk.max())


def test_no_filter_returns_the_nominal_even_when_unsafe(robot, distance_model, shape):
    q, dq, ddq, pair = unsafe_setup(robot, distance_model, shape)
    f = NoFilter(robot, IndexParams(), TAU)
    u_nom = np.full(6, 10.0)
    out = f(q, dq, ddq, u_nom, pair)
    np.testing.assert_array_equal(out.u, u_nom)
    assert out.u is not u_nom
    assert not out.active and not out.infeasible
    assert out.phi > 0 and out.d == pair.distance


def test_ssa_uses_the_first_order_index_and_a_jerk_inside_u(robot, distance_model, shape):
    q, dq, ddq, pair = unsafe_setup(robot, distance_model, shape)
    p = IndexParams(lambda1=3.0, lambda2=1.0)
    f = SSAFilter(robot, p, TAU)
    assert f.params.lambda2 == 0.0 and f.params.lambda1 == 3.0
    out = f(q, dq, ddq, np.zeros(6), pair)
    assert out.phi == pytest.approx(p.d_min**2 - out.d**2 - p.lambda1 * out.d_dot, abs=1e-12)
    assert out.active
    lo, hi = admissible_jerk(ddq, robot.limits, TAU, q, dq)
    assert np.all(out.u >= lo) and np.all(out.u <= hi) and np.any(out.u != 0)


def test_ssa_passes_a_safe_nominal_through(robot, distance_model, shape, rng):
    q, dq, ddq = robot.home.copy(), np.zeros(6), np.zeros(6)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(3.0, 0.0, np.pi))
    f = SSAFilter(robot, IndexParams(), TAU)
    u_nom = rng.uniform(-0.5, 0.5, 6) * robot.limits.jerk
    out = f(q, dq, ddq, u_nom, pair)
    np.testing.assert_array_equal(out.u, u_nom)
    assert not out.active


def test_make_filter_builds_all_three_behind_one_interface(robot, distance_model, shape):
    q, dq, ddq, pair = unsafe_setup(robot, distance_model, shape)
    assert {"jssa", "ssa", "none"} <= set(FILTERS)
    for name, cls in (("jssa", JSSAFilter), ("ssa", SSAFilter), ("none", NoFilter)):
        f = make_filter(name, robot, IndexParams(), TAU)
        assert isinstance(f, cls) and f.name == name
        out = f(q, dq, ddq, np.zeros(6), pair)
        assert isinstance(out, FilterOutput) and out.u.shape == (6,)


def test_make_filter_rejects_an_unknown_algorithm_listing_the_choices(robot):
    with pytest.raises(InvalidParameter, match=r"unknown algorithm 'mpc'.*jssa, ssa, none"):
        make_filter("mpc", robot, IndexParams(), TAU)


def ssa_row(robot, params, q, dq, ddq, pair):
    """(L, S) of SSA's row on the joint acceleration a of the next tick (L a >= S), from the
    public functions: phi = d_min^2 - d^2 - lambda1 d-dot, and the point moved one tick at the
    constant acceleration J a + J-dot q-dot, the person at constant velocity."""
    p = IndexParams(d_min=params.d_min, lambda1=params.lambda1, lambda2=0.0, eta=params.eta, kappa=params.kappa)
    pk = robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
    dp, dv = pk.p - pair.agent_point, pk.v - pair.agent_velocity
    d, d_dot, _ = distance_derivatives(np.r_[dp, dv, pk.a], pair.radius_sum)
    phi = p.d_min**2 - d * d - p.lambda1 * d_dot
    jdot_qdot = pk.a - pk.J @ ddq
    Delta = np.r_[dp + TAU * dv + 0.5 * TAU**2 * jdot_qdot, dv + TAU * jdot_qdot, np.zeros(3)]
    B = np.r_[0.5 * TAU**2 * pk.J, TAU * pk.J, np.zeros((3, robot.nq))]
    return linearized_constraint(Delta, B, p, pair.radius_sum, index_bound(phi, p, TAU))


def check_ssa_promise(robot, out, q, dq, ddq, u_nom, pair) -> str:
    """SSA's promise (its docstring): the nominal's acceleration, clipped to the acceleration
    bound, projected onto its row within that bound (or the flagged relaxation where no
    acceleration meets it); the jerk toward it, clipped to U."""
    lim = robot.limits
    L, S = ssa_row(robot, IndexParams(), q, dq, ddq, pair)
    lo, hi = admissible_jerk(ddq, lim, TAU, q, dq)
    a_nom = np.clip(ddq + TAU * u_nom, -lim.acceleration, lim.acceleration)
    if L @ a_nom >= S:
        np.testing.assert_array_equal(out.u, np.clip(u_nom, lo, hi))
        assert not out.infeasible
        return "passed"
    best, tol = box_best(L, -lim.acceleration, lim.acceleration), 1e-6 * float(np.abs(L) @ lim.acceleration)
    if best >= S + tol:
        a_ref, case = project_halfspace_box(a_nom, L, S, -lim.acceleration, lim.acceleration), "met"
    elif best <= S - tol:
        m = float(np.mean(lim.acceleration**2))
        a_ref, case = relaxed_halfspace_box(a_nom, L, S, -lim.acceleration, lim.acceleration, m, SLACK_WEIGHT), "relaxed"
    else:
        return "edge"
    assert out.active and out.infeasible == (case == "relaxed")
    np.testing.assert_allclose(out.u, np.clip((a_ref - ddq) / TAU, lo, hi), atol=1e-3 * lim.acceleration.max() / TAU)
    return case


def check_filter(algo, robot, out, q, dq, ddq, u_nom, pair) -> str:
    if algo == "ssa":
        return check_ssa_promise(robot, out, q, dq, ddq, u_nom, pair)
    L, S, lo, hi, _ = jssa_row(robot, IndexParams(), q, dq, ddq, pair)
    return check_row_promise(out.u, out.infeasible, u_nom, L, S, lo, hi, robot.limits.jerk, out.active)


@HYP
@given(**{**RANDOM_STATE, "x": st.floats(0.4, 1.2), "y": st.floats(-0.6, 0.6)}, algo=st.sampled_from(["jssa", "ssa"]))
def test_the_filters_meet_their_row_where_u_allows_closest_to_the_nominal_else_flag_the_relaxation(
        robot, shape, distance_model, q_unit, dq_unit, ddq_unit, u_unit, x, y, yaw, v, algo):
    """Any joint state, a person in front of the arm: `check_row_promise` (jssa) and
    `check_ssa_promise` (ssa) against oracles that do not use the filters' QP."""
    q, dq, ddq, u_nom = state_from_units(robot.limits, q_unit, dq_unit, ddq_unit, u_unit)
    pair = pair_for(robot, distance_model, shape, q, HumanPose(x, y, yaw), v)
    out = _filters(robot)[algo](q, dq, ddq, u_nom, pair)
    assert_valid_output(out, q, dq, ddq, robot.limits)
    check_filter(algo, robot, out, q, dq, ddq, u_nom, pair)


def near_person_states(rng, robot, n):
    """n random (q, dq, ddq, u_nom, pose, person velocity): the arm moving near home, a person
    0.45-1.2 m in front of the pedestal, mostly walking at it, a nominal up to twice the bound."""
    lim = robot.limits
    for _ in range(n):
        q = np.clip(robot.home + rng.uniform(-0.5, 0.5, 6), lim.lower, lim.upper)
        dq, ddq = rng.uniform(-0.3, 0.3, 6) * lim.velocity, rng.uniform(-0.5, 0.5, 6) * lim.acceleration
        pose = HumanPose(float(rng.uniform(0.45, 1.2)), float(rng.uniform(-0.5, 0.5)), np.pi + float(rng.uniform(-1, 1)))
        v = (float(rng.uniform(-2.0, 0.5)), float(rng.uniform(-0.5, 0.5)), 0.0)
        yield q, dq, ddq, rng.uniform(-2, 2, 6) * lim.jerk, pose, v


@pytest.mark.parametrize("algo", ["jssa", "ssa"])
def test_each_case_of_the_filters_promise_holds_on_states_where_a_person_is_near(
        robot, shape, distance_model, algo):
    """The same promise on 250 states near a person, where every case occurs: the nominal passes,
    the row is met by the closest command, and (no command in U meets it) the flagged relaxation."""
    rng = np.random.default_rng(7)
    seen: dict[str, int] = {}
    for q, dq, ddq, u_nom, pose, v in near_person_states(rng, robot, 250):
        pair = pair_for(robot, distance_model, shape, q, pose, v)
        case = check_filter(algo, robot, _filters(robot)[algo](q, dq, ddq, u_nom, pair), q, dq, ddq, u_nom, pair)
        seen[case] = seen.get(case, 0) + 1
    assert seen.get("passed", 0) >= 10 and seen.get("met", 0) >= 10 and seen.get("relaxed", 0) >= 4, seen


_FILTER_CACHE: dict = {}


def _filters(robot):
    if not _FILTER_CACHE:
        _FILTER_CACHE.update({n: make_filter(n, robot, IndexParams(), TAU) for n in ("jssa", "ssa")})
    return _FILTER_CACHE


# ---- degenerate geometry: every filter gives a finite command inside U ---------------------------
def _degenerate_cases(robot):
    """(name, q, HumanPose, person velocity m/s) of the geometry that breaks naive code: the
    person inside the base (whose Jacobian is zero), the hand on the tool tip (d < 0, the
    witness points coincide), a wrist singularity (J5 = 0) with the hand at the flange, the arm
    at its joint stops with the person against the upper arm, and a person closing at 5 m/s."""
    lim = robot.limits
    wrist = robot.home.copy()
    wrist[4] = 0.0
    stops = np.where(np.arange(6) % 2 == 0, lim.upper, lim.lower) - np.radians(0.2) * np.sign(
        np.where(np.arange(6) % 2 == 0, 1.0, -1.0))
    tool = robot.tool_position(robot.home)
    flange = robot.tool_position(wrist)
    return [
        ("inside the base", robot.home, HumanPose(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        ("hand on the tool", robot.home, HumanPose(tool[0] + 0.45, tool[1], np.pi, tool.copy()), (-1.0, 0.0, 0.0)),
        ("wrist singularity", wrist, HumanPose(flange[0] + 0.4, flange[1], np.pi, flange.copy()), (-1.0, 0.0, 0.0)),
        ("at the joint stops", stops, HumanPose(0.25, 0.0, np.pi), (-1.0, 0.0, 0.0)),
        ("closing at 5 m/s", robot.home, HumanPose(0.7, 0.0, np.pi), (-5.0, 0.0, 0.0)),
    ]


@pytest.mark.parametrize("algo", ["jssa", "jssa-all", "ssa", "cbf", "ssm"])
def test_every_filter_gives_a_finite_command_inside_u_on_degenerate_geometry(robot, shape, distance_model, rng, algo):
    from jssa.multi import MultiJSSAFilter

    f = MultiJSSAFilter(robot, IndexParams(), TAU) if algo == "jssa-all" else make_filter(algo, robot, IndexParams(), TAU)
    for name, q, pose, v in _degenerate_cases(robot):
        for dq, ddq in ((np.zeros(6), np.zeros(6)), moving_state_near_home(rng, robot)[1:]):
            pair = pair_for(robot, distance_model, shape, q, pose, v)
            u_nom = rng.uniform(-2.0, 2.0, 6) * robot.limits.jerk
            if algo == "jssa-all":
                vel = np.zeros((6, 2, 3))
                vel[...] = v
                others = distance_model.nearby_pairs(human_capsules(pose, shape), vel, 0.5)
                out = f(q, dq, ddq, u_nom, pair, others)
            else:
                out = f(q, dq, ddq, u_nom, pair)
            assert_valid_output(out, q, dq, ddq, robot.limits)


@pytest.mark.parametrize("algo", ["jssa", "ssa", "cbf", "ssm"])
def test_every_filter_gives_a_finite_command_inside_u_at_d_zero_and_at_coincident_points(
        robot, shape, distance_model, rng, algo):
    """The critical pair of a person closing at 1 m/s, moved so the surfaces just touch (d = 0)
    and so the two axis points coincide (M = H: no direction to the person at all)."""
    f = make_filter(algo, robot, IndexParams(), TAU)
    q = robot.home
    pair = pair_for(robot, distance_model, shape, q, HumanPose(0.75, 0.0, np.pi), (-1.0, 0.0, 0.0))
    M, H = pair.robot_point, pair.agent_point
    e = (H - M) / np.linalg.norm(H - M)
    touching = dataclasses.replace(pair, distance=0.0, agent_point=M + pair.radius_sum * e)
    coincident = dataclasses.replace(pair, distance=-pair.radius_sum, agent_point=M.copy())
    for p in (touching, coincident):
        for dq, ddq in ((np.zeros(6), np.zeros(6)), moving_state_near_home(rng, robot)[1:]):
            u_nom = rng.uniform(-2.0, 2.0, 6) * robot.limits.jerk
            assert_valid_output(f(q, dq, ddq, u_nom, p), q, dq, ddq, robot.limits)


@pytest.mark.parametrize("relaxed", [False, True])
def test_the_one_row_qp_is_solved_exactly_and_the_compiled_kernel_is_the_reference(robot, rng, relaxed):
    """V diagonal (the default): `one_row_qp`'s walk along the kinks of x(lam). Where the row can
    be met, the command is the projection on the half-space and the box to round-off (piqp's
    interior point, the solver before, to ~1e-5 of the bound); where it cannot, it meets the
    relaxed problem's KKT conditions: u = clip(u_nom + mu L / (h scale), U) with the slack
    s = max(S - L u, 0) = mu / (2 slack_weight) in the scaled units. The compiled kernel
    (`jssa.compiled_qp.safe_control_qp`) gives the same command to 1e-12 of the bound."""
    jmax = robot.limits.jerk
    qp = SafeControlQP(6, jmax)
    assert qp.h is not None
    for _ in range(200):
        if relaxed:
            u_nom, L, S, lo, hi, _ = infeasible_problem(rng, jmax)
        else:
            u_nom, L, S, lo, hi = random_feasible_problem(rng, jmax)
        if rng.random() < 0.3:   # (a nominal outside U, and joints the row does not depend on)
            u_nom = u_nom * 3.0
            L = np.where(rng.random(6) < 0.3, 0.0, L)
            best = box_best(L, lo, hi)
            S = best + abs(best) * 0.5 + 1e-3 if relaxed else min(S, best - 1e-3 * abs(best))
        qp.use_compiled(False)
        u, infeasible = qp.solve(u_nom, L, S, lo, hi)
        qp.use_compiled(True)
        u_fast, infeasible_fast = qp.solve(u_nom, L, S, lo, hi)
        assert infeasible == infeasible_fast == relaxed
        np.testing.assert_allclose(u_fast, u, rtol=0, atol=1e-12 * jmax.max())
        assert np.all(u >= lo) and np.all(u <= hi)
        if not relaxed:
            np.testing.assert_allclose(u, project_halfspace_box(u_nom, L, S, lo, hi), rtol=0, atol=1e-9 * jmax.max())
        else:   # KKT of min |x - x_nom|^2_h / 2 + w s^2, L x + s >= S, x in the box, s >= 0 (x = u / jmax)
            x, g = u / jmax, L * jmax
            s = S - g @ x
            assert s > 0
            mu = 2.0 * SLACK_WEIGHT * s
            np.testing.assert_allclose(x, np.clip(u_nom / jmax + mu * g / qp.h, lo / jmax, hi / jmax), rtol=0, atol=1e-9)
    qp.use_compiled(False)
