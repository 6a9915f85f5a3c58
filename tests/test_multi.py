"""Every constraint at once (issue 6): one QP row per nearby pair."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jssa.controller import Controller, ControllerConfig
from jssa.geometry import DistanceModel
from jssa.human import HumanPose, HumanShape, human_capsules
from jssa.multi import MultiJSSAFilter, MultiRowQP
from jssa.safety import IndexParams, SafeControlQP, admissible_jerk, project_halfspace_box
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


@settings(max_examples=40, deadline=None)
@given(x=st.floats(0.5, 1.5), y=st.floats(-0.8, 0.8), yaw=st.floats(-3.14, 3.14),
       q=st.lists(st.floats(-0.8, 0.8), min_size=6, max_size=6), v=st.floats(-1.0, 1.0))
def test_the_multi_constraint_filter_output_is_finite_and_inside_u(robot, x, y, yaw, q, v):
    shape = HumanShape()
    dm = DistanceModel(robot, shape.radii)
    f = MultiJSSAFilter(robot, IndexParams(), 0.008, activation=0.6)
    qv = np.clip(robot.home + np.array(q), robot.limits.lower, robot.limits.upper)
    dq, ddq = np.full(6, v) * 0.5, np.zeros(6)
    seg = human_capsules(HumanPose(x, y, yaw), shape)
    vel = np.zeros((6, 2, 3))
    vel[..., 0] = -v
    robot.forward(qv)
    pair = dm.critical_pair(seg, vel)
    others = dm.nearby_pairs(seg, vel, 0.6)
    out = f(qv, dq, ddq, np.zeros(6), pair, others)
    lo, hi = admissible_jerk(ddq, robot.limits, 0.008, qv, dq)
    assert np.all(np.isfinite(out.u))
    assert np.all(out.u >= lo - 1e-9) and np.all(out.u <= hi + 1e-9)


@pytest.mark.parametrize("name", ["approach_retreat", "handover"])
def test_all_constraints_keep_every_pair_at_least_as_far_as_the_critical_pair_alone(robot, name):
    sc = load_scenario(name)
    single = run_scenario(sc, "jssa", robot=robot).metrics
    every = run_scenario(sc, "jssa", robot=robot, constraints="all").metrics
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
