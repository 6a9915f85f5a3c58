"""Every constraint at once (issue 6): one QP row per nearby pair."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jssa.controller import Controller, ControllerConfig
from jssa.geometry import DistanceModel
from jssa.human import HumanPose, HumanShape, human_capsules
from jssa.multi import MultiJSSAFilter, MultiRowQP
from helpers import SLACK_WEIGHT, assert_valid_output, jssa_row, project_halfspace_box, qp_oracle
from jssa.safety import IndexParams, SafeControlQP
from jssa.scenario import load_scenario
from jssa.simulation import run_scenario


def test_one_row_gives_the_single_constraint_solution(robot):
    jmax = robot.limits.jerk
    rng = np.random.default_rng(1)
    multi, single = MultiRowQP(6, jmax), SafeControlQP(6, jmax)
    for _ in range(20):
        L = rng.normal(size=6) * 1e-3
        u_nom = rng.uniform(-0.5, 0.5, 6) * jmax
        S = float(L @ u_nom) + 0.3 * float(np.abs(L) @ jmax)
        um, im = multi.solve(u_nom, L[None], np.array([S]), np.array([0.2]), -jmax, jmax)
        us, is_ = single.solve(u_nom, L, S, -jmax, jmax)
        assert not im and not is_
        np.testing.assert_allclose(um, us, atol=1e-4 * jmax.max())
        np.testing.assert_allclose(um, project_halfspace_box(u_nom, L, S, -jmax, jmax), atol=1e-4 * jmax.max())


def test_two_rows_are_both_met_when_they_can_be(robot):
    jmax = robot.limits.jerk
    L = np.array([[1e-3, 0, 0, 0, 0, 0], [0, 1e-3, 0, 0, 0, 0]])
    S = np.array([0.5e-3 * jmax[0], 0.5e-3 * jmax[1]])
    u, infeasible = MultiRowQP(6, jmax).solve(np.zeros(6), L, S, np.array([0.1, 0.3]), -jmax, jmax)
    assert not infeasible
    assert np.all(L @ u >= S - 1e-6)


def test_conflicting_rows_are_relaxed_closest_pair_first_and_flagged(robot):
    jmax = robot.limits.jerk
    # row 0 wants u1 >= 0.5 jmax, row 1 wants u1 <= -0.5 jmax: no u meets both
    L = np.array([[1e-3, 0, 0, 0, 0, 0], [-1e-3, 0, 0, 0, 0, 0]])
    S = np.array([0.5e-3 * jmax[0], 0.5e-3 * jmax[0]])
    u, infeasible = MultiRowQP(6, jmax).solve(np.zeros(6), L, S, np.array([0.01, 0.4]), -jmax, jmax)
    assert infeasible
    assert u[0] > 0  # the closer pair (row 0, 1 cm) gives way less
    assert np.all(u >= -jmax) and np.all(u <= jmax)


def multi_rows(robot, f, q, dq, ddq, pair, others):
    """(L (m, n), S (m,), distances (m,), lo, hi) of the rows the filter promises: the critical
    pair's and every other pair's closer than `activation` or with phi >= 0 (`helpers.jssa_row`)."""
    rows = []
    for k, p in enumerate([pair] + list(others)):
        L, S, lo, hi, phi = jssa_row(robot, f.params, q, dq, ddq, p)
        if k == 0 or p.distance < f.activation or phi >= 0:
            rows.append((L, S, p.distance))
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), lo, hi


def check_multi_promise(robot, f, out, q, dq, ddq, u_nom, pair, others) -> str:
    """What the multi-row filter promises. Rows the arm cannot change (|L| ~ 0) are left out and
    one that cannot hold (S > 0) flags the tick. Of the rest: the clipped nominal if it meets them
    all; else, where some u in U meets them all (piqp in another formulation, `helpers.qp_oracle`),
    the closest such to the nominal, unflagged; else the flagged relaxation, the minimiser of
    |u - u_nom|^2 + mean(jmax^2) W sum_i (d_ref / (d_ref + d_i))^2 max(0, S_i - L_i u)^2."""
    jmax = robot.limits.jerk
    L, S, ds, lo, hi = multi_rows(robot, f, q, dq, ddq, pair, others)
    assert f.rows == len(S)
    stuck = np.linalg.norm(L * jmax, axis=1) <= 1e-12
    hopeless = bool(np.any(stuck & (S > 0)))
    L, S, ds = L[~stuck], S[~stuck], ds[~stuck]
    tol = 1e-6 * np.abs(L) @ jmax
    u0 = np.clip(u_nom, lo, hi)
    if np.all(L @ u0 >= S):
        if hopeless:  # (the filter solves for it, to the solver's accuracy)
            np.testing.assert_allclose(out.u, u0, atol=1e-4 * jmax.max())
        else:
            np.testing.assert_array_equal(out.u, u0)
        assert out.infeasible == hopeless
        return "passed"
    met, feasible = qp_oracle(u_nom, L, S + tol, lo, hi)
    if feasible:
        assert out.infeasible == hopeless and out.active
        assert np.all(L @ out.u >= S - tol), "every row can be met in U, and the command does not meet them"
        assert np.linalg.norm(out.u - u_nom) <= np.linalg.norm(met - u_nom) + 1e-4 * jmax.max()
        np.testing.assert_allclose(out.u, met, atol=1e-3 * jmax.max())
        return "met"
    if qp_oracle(u_nom, L, S - tol, lo, hi)[1]:
        return "edge"
    w = np.mean(jmax**2) * SLACK_WEIGHT * (0.1 / (0.1 + np.maximum(ds, 0.0))) ** 2
    relaxed, ok = qp_oracle(u_nom, L, S, lo, hi, w)
    assert ok
    cost = lambda u: float(np.sum((u - u_nom) ** 2) + w @ np.maximum(0.0, S - L @ u) ** 2)  # noqa: E731
    assert out.infeasible and out.active, "no u in U meets every row, and the command is not flagged"
    assert cost(out.u) <= cost(relaxed) * (1 + 1e-6), "the command is not the relaxed problem's minimiser"
    np.testing.assert_allclose(out.u, relaxed, atol=1e-3 * jmax.max())
    return "relaxed"


def multi_case(robot, dm, shape, f, q, dq, ddq, u_nom, pose, v):
    seg = human_capsules(pose, shape)
    vel = np.zeros((6, 2, 3))
    vel[...] = v
    robot.forward(q)
    pair = dm.critical_pair(seg, vel)
    others = dm.nearby_pairs(seg, vel, f.activation)
    out = f(q, dq, ddq, u_nom, pair, others)
    assert_valid_output(out, q, dq, ddq, robot.limits)
    return check_multi_promise(robot, f, out, q, dq, ddq, u_nom, pair, others), len(others)


_MULTI: dict = {}


def _multi(robot):
    if not _MULTI:
        shape = HumanShape()
        _MULTI.update(shape=shape, dm=DistanceModel(robot, shape.radii), f=MultiJSSAFilter(robot, IndexParams(), 0.008, activation=0.6))
    return _MULTI["shape"], _MULTI["dm"], _MULTI["f"]


@settings(max_examples=40, deadline=None)
@given(x=st.floats(0.5, 1.5), y=st.floats(-0.8, 0.8), yaw=st.floats(-3.14, 3.14),
       q=st.lists(st.floats(-0.8, 0.8), min_size=6, max_size=6), v=st.floats(-1.0, 1.0),
       u=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6))
def test_the_multi_constraint_filter_meets_every_row_where_u_allows_closest_to_the_nominal_else_flags(
        robot, x, y, yaw, q, v, u):
    shape, dm, f = _multi(robot)
    qv = np.clip(robot.home + np.array(q), robot.limits.lower, robot.limits.upper)
    multi_case(robot, dm, shape, f, qv, np.full(6, v) * 0.5, np.zeros(6), np.array(u) * robot.limits.jerk,
               HumanPose(x, y, yaw), (-v, 0.0, 0.0))


def test_each_case_of_the_multi_constraint_promise_holds_on_states_where_a_person_is_near(robot):
    """On 120 states near a person, with several rows: the nominal passes, every row met by the
    closest command, the flagged relaxation."""
    shape, dm, f = _multi(robot)
    rng = np.random.default_rng(3)
    lim = robot.limits
    seen: dict[str, int] = {}
    for _ in range(120):
        q = np.clip(robot.home + rng.uniform(-0.6, 0.6, 6), lim.lower, lim.upper)
        dq, ddq = rng.uniform(-0.3, 0.3, 6) * lim.velocity, rng.uniform(-0.5, 0.5, 6) * lim.acceleration
        pose = HumanPose(float(rng.uniform(0.45, 1.1)), float(rng.uniform(-0.5, 0.5)), np.pi + float(rng.uniform(-1, 1)))
        v = (float(rng.uniform(-2, 0.5)), float(rng.uniform(-0.5, 0.5)), 0.0)
        case, others = multi_case(robot, dm, shape, f, q, dq, ddq, rng.uniform(-2, 2, 6) * lim.jerk, pose, v)
        if others:
            seen[case] = seen.get(case, 0) + 1
    assert seen.get("passed", 0) >= 10 and seen.get("met", 0) >= 10 and seen.get("relaxed", 0) >= 10, seen


@pytest.mark.parametrize("name", ["approach_retreat", "handover"])
def test_all_constraints_keep_every_pair_at_least_as_far_as_the_critical_pair_alone(robot, name):
    sc = load_scenario(name)
    # (the paper's filter: `constraints` chooses what it guards; the default guard has every pair)
    single = run_scenario(sc, "jssa", robot=robot, paper=True).metrics
    every = run_scenario(sc, "jssa", robot=robot, constraints="all", paper=True).metrics
    assert every["violation_ticks"] == 0
    assert every["min_distance"] >= single["min_distance"]
    assert every["max_jerk_ratio"] <= 1.0 + 1e-9


def test_the_constraints_mode_is_checked(robot):
    from jssa.safety import InvalidParameter

    with pytest.raises(InvalidParameter, match="single or all"):
        Controller(robot, "home", ControllerConfig(constraints="some"))


def test_a_second_person_running_in_from_afar_gets_rows_before_they_are_near(robot):
    """Person 1 stands 0.6 m from the tool (the critical pair); person 2 is 1.3 m away. Standing,
    person 2 is outside the activation distance and their index is negative: no row. Running at
    the arm at 1.6 m/s, their index is positive far outside the activation distance: rows for
    them, each with phi >= 0 (and the bound that screens the pairs holds for every pair)."""
    from jssa.safety import distance_derivatives, safety_index

    shape = HumanShape()
    dm = DistanceModel(robot, shape.radii, people=2)
    p = IndexParams()
    f = MultiJSSAFilter(robot, p, 0.008, activation=0.5)
    q, dq, ddq = robot.home, np.zeros(6), np.zeros(6)
    seg = np.concatenate([human_capsules(HumanPose(0.95, 0.0, np.pi), shape),
                          human_capsules(HumanPose(0.4, 1.5, -np.pi / 2), shape)])
    robot.prepare(q, dq, ddq)
    counts = {}
    for name, v2 in (("standing", 0.0), ("running", -1.6)):
        vel = np.zeros((12, 2, 3))
        vel[6:, :, 1] = v2  # person 2 moves along -y, at the arm
        pair = dm.critical_pair(seg, vel)
        assert pair.agent_id <= 6 and pair.distance < 0.5  # person 1 is the critical pair
        candidates = f.candidate_pairs(dm, seg, vel)
        kept = []
        for other in candidates:
            delta = np.r_[robot.point_kinematics(q, dq, ddq, other.joint_id, other.point_in_joint).p - other.agent_point,
                          -other.agent_velocity, np.zeros(3)]
            phi = safety_index(*distance_derivatives(delta, other.radius_sum), p)
            if other.distance < 0.5 or phi >= 0:
                kept.append((other, phi))
        f(q, dq, ddq, np.zeros(6), pair, candidates)
        assert f.rows == 1 + len(kept)
        counts[name] = [o for o, phi in kept if o.agent_id >= 11 and o.distance >= 0.5]
        # the screen never drops a pair whose index is non-negative
        d_all = dm.distances()
        every = dm.other_pairs(np.ones(len(d_all), bool), seg, vel)
        built = {(o.robot_link, o.agent_id) for o in candidates}
        for o in every:
            delta = np.r_[robot.point_kinematics(q, dq, ddq, o.joint_id, o.point_in_joint).p - o.agent_point,
                          -o.agent_velocity, np.zeros(3)]
            if safety_index(*distance_derivatives(delta, o.radius_sum), p) >= 0:
                assert (o.robot_link, o.agent_id) in built
    assert counts["standing"] == []
    assert len(counts["running"]) > 0


def _random_qp(rng, jmax):
    """Rows as the pairs of a person give them: some independent, some nearly parallel; a box
    narrower than the limits; a nominal the rows may or may not allow."""
    m = int(rng.integers(1, 12))
    L = rng.normal(size=(m, 6)) * rng.uniform(0.1, 3, size=(m, 1)) * 1e-3
    if rng.random() < 0.3:
        L = L[0] + 0.05 * rng.normal(size=(m, 6)) * 1e-3
    u_nom = rng.uniform(-1, 1, 6) * jmax
    lo, hi = -jmax * rng.uniform(0.2, 1, 6), jmax * rng.uniform(0.2, 1, 6)
    S = L @ u_nom + rng.uniform(-0.05, 0.2, m)
    return u_nom, L, S, rng.uniform(-0.05, 0.5, m), lo, hi


def test_the_several_row_qp_is_solved_exactly_and_says_when_its_rows_conflict(robot):
    """MultiRowQP (the dual active-set method) against piqp in another formulation
    (`helpers.qp_oracle`) on random QPs: where some u in the box meets every row, the command
    meets them all to round-off (piqp: to its tolerance) and is no farther from the nominal than
    piqp's; where none does, it is flagged and is the relaxed problem's minimiser."""
    jmax = robot.limits.jerk
    qp = MultiRowQP(6, jmax)
    rng = np.random.default_rng(7)
    seen = {"met": 0, "relaxed": 0}
    for _ in range(400):
        u_nom, L, S, ds, lo, hi = _random_qp(rng, jmax)
        u, infeasible = qp.solve(u_nom, L, S, ds, lo, hi)
        assert np.all(u >= lo) and np.all(u <= hi)
        scale = np.abs(L) @ jmax
        met, feasible = qp_oracle(u_nom, L, S + 1e-6 * scale, lo, hi)
        if feasible:
            assert not infeasible
            assert np.all(L @ u >= S - 1e-12 * scale), "the rows can be met, and the command does not meet them"
            assert np.sum((u - u_nom) ** 2) <= np.sum((met - u_nom) ** 2) * (1 + 1e-9)
            seen["met"] += 1
        elif not qp_oracle(u_nom, L, S - 1e-6 * scale, lo, hi)[1]:
            assert infeasible, "no u in U meets every row, and the command is not flagged"
            w = np.mean(jmax**2) * SLACK_WEIGHT * (0.1 / (0.1 + np.maximum(ds, 0.0))) ** 2
            relaxed, ok = qp_oracle(u_nom, L, S, lo, hi, w)
            assert ok
            cost = lambda v: float(np.sum((v - u_nom) ** 2) + w @ np.maximum(0.0, S - L @ v) ** 2)  # noqa: E731
            assert cost(u) <= cost(relaxed) * (1 + 1e-9)
            seen["relaxed"] += 1
    assert seen["met"] > 50 and seen["relaxed"] > 50, seen


def test_a_row_no_jerk_in_the_box_can_meet_is_flagged_by_the_active_set_method():
    """dual_active_set on its own: x >= 1 and x <= 0 cannot both hold; x >= 1 and x <= 2 can."""
    from jssa.multi import INFEASIBLE, SOLVED, dual_active_set

    h, c = np.array([2.0]), np.array([0.0])
    x, status = dual_active_set(h, c, np.array([[1.0], [-1.0]]), np.array([1.0, 0.0]))
    assert status == INFEASIBLE
    x, status = dual_active_set(h, c, np.array([[1.0], [-1.0]]), np.array([1.0, -2.0]))
    assert status == SOLVED and x[0] == pytest.approx(1.0, abs=1e-15)
