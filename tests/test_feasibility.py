"""jssa.feasibility: condition (7) by sampling the boundary phi = 0, the exact inner LP over the
box U, and the sufficient condition on (lambda1, lambda2).

Sample counts are small (a few hundred boundary states) so the file runs in well under 30 s; the
shares asserted below were measured at these counts and seeds and are given generous margins
(the README / report quotes the 2000-sample figures)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from jssa.dynamics import step_joints
from jssa.geometry import DistanceModel
from jssa.joint_limits import in_invariant_set, joint_indices
from jssa.safety import IndexParams, admissible_jerk, distance_derivatives, joint_limit_index, safety_index
from jssa.feasibility import (
    BATCH, NEARLY_AT_REST, Workspace, draw_viable_joint_states, feasibility_grid, mobile_capsules, phi_dot, phi_dot_min,
    phi_dot_upper_bound, sample_boundary_states, sufficient_condition, verify_index,
)

PLANNER = Workspace(speed_fraction=0.5, acc_fraction=0.5)
"""Joint speeds and accelerations up to half their limits: the fraction the nominal JPC plans at
(robot.plan_speed_scale = 0.5); a human up to 1.6 m/s within 1.5 m."""

CERTIFIED = NEARLY_AT_REST
"""jssa.feasibility.NEARLY_AT_REST: (SC) holds there for (6, 6), (7, 7), (8, 8) but not for (3, 1)."""

BAD = (1.0, 0.01)
"""lambda2 = 0.01 leaves almost no jerk authority (phi-dot's control term is lambda2 e'J u)."""


def params(l1, l2):
    return IndexParams(d_min=0.05, lambda1=float(l1), lambda2=float(l2))


@pytest.fixture(scope="module")
def default_boundary(robot):
    """200 boundary states of (3, 1) on the planner's workspace."""
    return sample_boundary_states(robot, params(3, 1), 200, np.random.default_rng(7), workspace=PLANNER)


# ---- the sampler -------------------------------------------------------------------------------------
@pytest.mark.parametrize("lambdas", [(3, 1), (8, 8), BAD])
def test_boundary_states_lie_on_phi_zero_inside_the_stated_bounds(robot, lambdas):
    p = params(*lambdas)
    ws = PLANNER
    bs = sample_boundary_states(robot, p, 120, np.random.default_rng(1), workspace=ws)
    assert len(bs) == 120
    lim = robot.limits
    k = bs.kin
    for i in range(len(bs)):
        # phi straight from (12) and (6) on the relative state, not from the sampler's numbers
        delta = np.r_[k.p_M[i] - bs.p_H[i], k.v_M[i] - k.v_H[i], k.a_M[i]]
        d, d_dot, d_ddot = distance_derivatives(delta, float(k.radius_sum[i]))
        assert abs(safety_index(d, d_dot, d_ddot, p)) < 1e-6
        assert p.d_min - 1e-9 <= d <= ws.d_max + 1e-9
    assert np.all(k.q >= lim.lower) and np.all(k.q <= lim.upper)
    assert np.all(np.abs(k.dq) <= ws.speed_fraction * lim.velocity)
    assert np.all(np.abs(k.ddq) <= ws.acc_fraction * lim.acceleration)
    assert np.all(np.linalg.norm(k.v_H, axis=1) <= ws.human_speed_max)
    assert np.all(bs.p_H[:, 2] >= 0.0)
    assert np.all(k.lo <= k.hi)
    assert set(bs.rejected) <= {"no boundary point with d in [d_min, d_max]", "another robot capsule is closer",
                                "human point below the floor", "joint limits: index not held", "degenerate direction"}


def test_the_sampled_pair_is_the_critical_pair_coal_finds(robot, default_boundary):
    """A human sphere of the sampled radius at H: the distance model's closest pair over every robot
    capsule is the sampled one, at the sampled distance."""
    bs = default_boundary
    models = {}
    for i in range(40):
        r_h = float(bs.kin.radius_sum[i] - robot.capsules[int(bs.kin.capsule[i])].radius)
        dm = models.setdefault(round(r_h, 6), DistanceModel(robot, np.full(6, r_h)))
        robot.forward(bs.kin.q[i])
        segs = np.broadcast_to(bs.p_H[i], (6, 2, 3)).copy()
        pair = dm.critical_pair(segs, np.zeros((6, 2, 3)))
        assert pair.distance == pytest.approx(bs.d[i], abs=1e-6)
        assert pair.robot_link == robot.capsules[int(bs.kin.capsule[i])].id
        np.testing.assert_allclose(pair.robot_point, bs.kin.p_M[i], atol=1e-5)


def test_the_joint_states_drawn_lie_in_the_joint_limit_set_and_U_holds_it(robot):
    """The sampler conditions each joint's (q, dq, ddq) on the set the joint-limit indices keep
    invariant; the U that admissible_jerk then returns holds every index after the tick at both
    ends, and whole-state rejection would keep only a few per cent."""
    rng = np.random.default_rng(3)
    lim = robot.limits
    ix = joint_limit_index(lim)
    q, dq, ddq = draw_viable_joint_states(robot, 300, rng, Workspace())
    assert np.all(np.abs(dq) <= lim.velocity) and np.all(np.abs(ddq) <= lim.acceleration)
    assert np.all(in_invariant_set(q, dq, ddq, lim, ix))
    assert np.mean(np.abs(dq) > 0.5 * lim.velocity) > 0.1  # fast states are not all thrown away
    for k in range(300):
        lo, hi = admissible_jerk(ddq[k], lim, 0.008, q[k], dq[k])
        assert np.all(lo <= hi)
        for u in (lo, hi):
            for phi in joint_indices(*step_joints(q[k], dq[k], ddq[k], u, 0.008), lim, ix):
                assert np.all(phi <= 1e-9)


def test_the_base_capsule_cannot_move_and_fails_whatever_the_lambdas(robot):
    """Its axis is the J1 axis: J = 0, so G = 0 and nothing the arm does changes phi-dot."""
    base = [c.id for c in robot.capsules].index(1)
    assert base not in mobile_capsules(robot)
    out = verify_index(robot, params(8, 8), 150, seed=2, workspace=Workspace(capsules=(1,), speed_fraction=0.5,
                                                                                acc_fraction=0.5))
    assert all(w["gain"] == 0.0 for w in out["worst"])
    assert out["share"] > 0.05  # measured 0.15 at this seed: the head-on and near head-on approaches


# ---- the exact inner LP -------------------------------------------------------------------------------
def test_phi_dot_is_the_time_derivative_of_the_index(robot, default_boundary):
    """Central difference of phi along the exact constant-jerk motion of the joints (1) and the
    constant-velocity human (4), the critical points held as material points."""
    bs = default_boundary
    rng = np.random.default_rng(11)
    h = 1e-4
    k = bs.kin
    u_all = rng.uniform(k.lo, k.hi)
    exact = phi_dot(bs, u_all)
    for i in range(25):
        u = u_all[i]
        phis = []
        for t in (h, -h):
            q, dq, ddq = step_joints(k.q[i], k.dq[i], k.ddq[i], u, t)
            pk = robot.point_kinematics(q, dq, ddq, robot.capsule_joint[int(k.capsule[i])], k.point_in_joint[i])
            delta = np.r_[pk.p - (bs.p_H[i] + t * k.v_H[i]), pk.v - k.v_H[i], pk.a]
            phis.append(safety_index(*distance_derivatives(delta, float(k.radius_sum[i])), bs.params))
        fd = (phis[0] - phis[1]) / (2 * h)
        assert fd == pytest.approx(exact[i], rel=1e-5, abs=1e-5)


def test_the_lp_minimum_is_the_brute_force_minimum_over_u(robot, default_boundary):
    bs = default_boundary
    rng = np.random.default_rng(5)
    best, u_star = phi_dot_min(bs)
    k = bs.kin
    assert np.all(u_star >= k.lo) and np.all(u_star <= k.hi)
    np.testing.assert_allclose(phi_dot(bs, u_star), best, rtol=0, atol=1e-12)
    # random jerks in U never go below it
    for _ in range(200):
        u = rng.uniform(k.lo, k.hi)
        assert np.all(phi_dot(bs, u) >= best - 1e-9)
    # every vertex of the box: the minimum over the 64 is the LP minimum (phi-dot is affine in u)
    vertices = np.array(list(itertools.product((0, 1), repeat=robot.nq)), dtype=bool)
    vals = np.stack([phi_dot(bs, np.where(v, k.hi, k.lo)) for v in vertices])
    np.testing.assert_allclose(vals.min(axis=0), best, rtol=0, atol=1e-9)


# ---- verify_index --------------------------------------------------------------------------------------
def test_a_bad_pair_fails_and_the_defaults_fail_rarely_on_the_planners_workspace(robot):
    bad = verify_index(robot, params(*BAD), 250, seed=1, workspace=PLANNER)
    assert bad["share"] >= 0.10  # measured 0.30 here
    assert bad["worst"] and bad["worst"][0]["phi_dot_min"] > 0
    default = verify_index(robot, params(3, 1), 250, seed=1, workspace=PLANNER)
    # measured 0.024 here (see the report for 2000 samples): states where the arm moves fast and its
    # jerk drift J-ddot theta-dot + 2 J-dot theta-ddot outweighs what the jerk bound can undo
    assert default["share"] <= 0.06
    assert default["share"] < bad["share"] / 3
    for w in default["worst"]:
        assert w["phi_dot_min"] > 0
        assert {"q_deg", "sigma_min_tool", "directional_gain", "edge_distance", "reach_j1", "capsule",
                "human_speed"} <= set(w)
    assert isinstance(default["summary"], str) and default["summary"]
    json.dumps(default)  # serialisable for the CLI


def test_at_the_full_joint_limits_the_defaults_fail_often(robot):
    """With every joint up to its speed limit the drift term dominates: measured 0.13-0.15 at 1000
    samples, 0.175 here. The bound is loose on purpose; the point is that the share is not small."""
    out = verify_index(robot, params(3, 1), 200, seed=3)
    assert 0.04 <= out["share"] <= 0.35


def test_results_are_reproducible_from_the_seed(robot):
    a = verify_index(robot, params(6, 6), 120, seed=4, workspace=PLANNER)
    b = verify_index(robot, params(6, 6), 120, seed=4, workspace=PLANNER)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    s1 = sample_boundary_states(robot, params(6, 6), 50, np.random.default_rng(4), workspace=PLANNER)
    s2 = sample_boundary_states(robot, params(6, 6), 50, np.random.default_rng(5), workspace=PLANNER)
    assert not np.allclose(s1.kin.q, s2.kin.q)


def test_the_grid_places_every_pair_on_the_same_draws(robot):
    l1s, l2s = [3.0, 8.0], [0.01, 1.0, 8.0]
    grid = feasibility_grid(robot, l1s, l2s, samples=120, seed=6, workspace=PLANNER)
    assert grid.shape == (2, 3)
    assert np.isnan(grid[0, 2])  # lambda2 = 8 > 3^2 / 4: complex roots, not allowed
    assert not np.isnan(grid[[0, 0, 1, 1, 1], [0, 1, 0, 1, 2]]).any()
    one = verify_index(robot, params(3, 1), 120, seed=6, workspace=PLANNER)
    assert grid[0, 1] == one["share"]
    assert grid[1, 0] > grid[1, 2]  # lambda2 = 0.01 fails far more often than 8


# ---- the sufficient condition ---------------------------------------------------------------------------
@pytest.mark.parametrize("lambdas", [(3, 1), BAD, (8, 8)])
@pytest.mark.parametrize("ws", [PLANNER, Workspace()], ids=["planner", "full"])
def test_the_state_bound_behind_the_condition_is_an_upper_bound_of_the_lp(robot, lambdas, ws):
    """The inequality chain of the derivation, state by state, where (7) holds and where it fails."""
    bs = sample_boundary_states(robot, params(*lambdas), 100, np.random.default_rng(8), workspace=ws)
    exact, _ = phi_dot_min(bs)
    assert np.all(phi_dot_upper_bound(bs, ws.d_max) >= exact - 1e-9)


@pytest.mark.parametrize("lambdas", [(3, 1), (3, 2), (4, 4), (6, 6), (7, 7), (8, 8)])
def test_where_the_sufficient_condition_holds_the_sampler_finds_no_violation(robot, lambdas):
    out = verify_index(robot, params(*lambdas), 150, seed=9, workspace=CERTIFIED)
    holds, margin, det = sufficient_condition(robot, params(*lambdas), draws=out["draws"], seed=9, workspace=CERTIFIED)
    assert det["draws"] >= out["draws"]  # the condition saw every kinematic state the sampler placed
    assert holds == (margin >= 0)
    if holds:
        assert det["holds_pointwise"]
        assert out["violations"] == 0
    # not vacuous: the Table I pairs are certified on this workspace, the paper's (3, 1) is not
    if lambdas in [(6, 6), (7, 7), (8, 8)]:
        assert holds
    if lambdas == (3, 1):
        assert not holds


def test_the_smallest_certified_pair_is_where_the_critically_damped_line_enters_the_condition(robot):
    _, _, det = sufficient_condition(robot, params(8, 8), draws=2 * BATCH, seed=9, workspace=CERTIFIED)
    l1, l2 = det["smallest_pair"]
    assert l2 == pytest.approx(l1 * l1 / 4)
    for f, expect in [(1.01, True), (1.5, True), (0.99, False), (0.5, False)]:
        x = l1 * f
        holds, _, _ = sufficient_condition(robot, params(x, x * x / 4 * (1 - 1e-9)), draws=2 * BATCH, seed=9,
                                           workspace=CERTIFIED)
        assert holds == expect, f


def test_on_the_full_workspace_the_condition_cannot_hold(robot):
    """g_min <= 0 there: at some states the braking box forces a joint's jerk against the human, or
    the critical point cannot move along the normal at all; so no pair is certified, and the
    sampled share is the answer instead (test_at_the_full_joint_limits_the_defaults_fail_often)."""
    holds, margin, det = sufficient_condition(robot, params(8, 8), draws=BATCH, seed=0)
    assert not holds and margin < 0
    assert det["g_min"] <= det["K_uncontrolled"]
    assert det["smallest_pair"] is None and det["lambda2_required"] == float("inf")


def test_robot_none_means_the_shipped_arm(robot):
    """jssa.report calls verify_index / feasibility_grid with robot=None."""
    a = verify_index(None, params(3, 1), 30, seed=12, workspace=PLANNER)
    b = verify_index(robot, params(3, 1), 30, seed=12, workspace=PLANNER)
    assert a["share"] == b["share"] and a["draws"] == b["draws"]
