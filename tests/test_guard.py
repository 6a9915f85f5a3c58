"""jssa.guard: the default guard's pairs and rows."""

from __future__ import annotations

import numpy as np
import pytest

from jssa.controller import Controller, ControllerConfig
from jssa.geometry import DistanceModel, Obstacle, movable_capsules
from jssa.guard import (
    GuardFilter, GuardParams, batch_derivatives, derivative_gradients, jssa_rows, person_pairs, receiving_hand_id,
)
from jssa.human import HumanPose, human_capsules
from jssa.safety import IndexParams, InvalidParameter, JSSAFilter, admissible_jerk

TABLE = Obstacle("box", center=np.array([0.55, 0.0, 0.45]), size=np.array([0.4, 1.2, 0.9]))


def _random_state(robot, rng):
    q = robot.home + rng.uniform(-0.6, 0.6, 6)
    return q, rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6)


def test_the_base_is_the_one_capsule_no_joint_moves(robot):
    assert movable_capsules(robot).tolist() == [False, True, True, True, True]


def test_without_static_fixture_pairs_the_base_never_meets_the_table(robot, shape):
    paper = DistanceModel(robot, shape.radii, [TABLE])
    guard = DistanceModel(robot, shape.radii, [TABLE], static_fixture_pairs=False)
    assert (0, 100) in [(ri, a) for ri, a, _ in paper.pair_info]
    assert (0, 100) not in [(ri, a) for ri, a, _ in guard.pair_info]
    # the base still meets the person (a person touching it counts), but never stands for them
    assert sum(1 for ri, a, _ in guard.pair_info if ri == 0 and a < 100) == 6
    assert not guard.movable_pair[[k for k, (ri, _, _) in enumerate(guard.pair_info) if ri == 0]].any()


def test_derivative_gradients_match_finite_differences(rng):
    for _ in range(50):
        delta = rng.normal(size=9)
        *_, G = derivative_gradients(delta, 0.2)
        num = np.zeros((3, 9))
        for i in range(9):
            e = np.zeros(9)
            e[i] = 1e-6
            num[:, i] = (np.array(derivative_gradients(delta + e, 0.2)[:3]) - np.array(derivative_gradients(delta - e, 0.2)[:3])) / 2e-6
        assert np.allclose(G, num, atol=1e-5)


@pytest.mark.parametrize("credit,rate", [("robot", "closing"), ("all", "fixed"), ("robot", "fixed")])
def test_the_batched_rows_are_the_papers_rows_of_every_pair(robot, shape, distance_model, rng, credit, rate):
    """person_pairs + jssa_rows (every pair at once, kinematics interpolated along the capsule
    axes) give the same index, L and S as JSSAFilter.constraint_row pair by pair."""
    p = IndexParams(credit=credit, rate=rate)
    ref = JSSAFilter(robot, p, 0.008)
    for _ in range(15):
        q, dq, ddq = _random_state(robot, rng)
        seg = human_capsules(HumanPose(rng.uniform(0.4, 1.2), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)), shape)
        vel = rng.uniform(-1, 1, seg.shape)
        robot.prepare(q, dq, ddq)
        distance_model.critical_pair(seg, vel)
        pp = person_pairs(robot, distance_model.movable, q, dq, ddq, seg, vel, distance_model.human_radii, 0.008)
        _, d, d_dot, d_ddot = batch_derivatives(pp.delta, pp.radius_sum)
        phi = p.d_min ** 2 - d * d - p.lambda1 * d_dot - p.lambda2 * d_ddot
        L, S = jssa_rows(pp, phi, d, d_dot, p, 0.008)
        for k, (ri, agent, _) in enumerate(distance_model.pair_info):
            if not distance_model.movable[ri]:
                continue
            L0, S0, phi0, *_ = ref.constraint_row(q, dq, ddq, distance_model.pair(k, seg, vel))
            m = int(np.flatnonzero((pp.robot == ri) & (pp.human == agent - 1))[0])
            assert phi[m] == pytest.approx(phi0, abs=1e-9)
            assert S[m] == pytest.approx(S0, rel=1e-9, abs=1e-12)
            assert np.allclose(L[m], L0, rtol=1e-9, atol=1e-12)


def test_people_far_skips_only_when_no_pair_can_need_a_row(robot, shape, distance_model, rng):
    """Whenever `people_far` says skip, every pair is beyond the activation distance and its
    phi plus one tick's rise is negative (the rows the call would have built: none)."""
    guard = GuardFilter(robot, IndexParams(), 0.008)
    skipped = 0
    for _ in range(300):
        q, dq, ddq = _random_state(robot, rng)
        dq *= rng.choice([0.01, 0.3, 1.0])
        ddq *= rng.choice([0.01, 0.3, 1.0])
        seg = human_capsules(HumanPose(rng.uniform(0.5, 4.0), rng.uniform(-2, 2), rng.uniform(-3, 3)), shape)
        vel = rng.uniform(-1, 1, seg.shape) * rng.choice([0.0, 0.3, 1.0])
        robot.prepare(q, dq, ddq)
        pair = distance_model.critical_pair(seg, vel, distance_model.person_pair & distance_model.movable_pair)
        if not guard.people_far(pair.distance, dq, ddq, vel):
            continue
        skipped += 1
        pp = person_pairs(robot, distance_model.movable, q, dq, ddq, seg, vel, distance_model.human_radii, 0.008)
        _, d, d_dot, d_ddot = batch_derivatives(pp.delta, pp.radius_sum)
        p = guard.params
        phi = p.d_min ** 2 - d * d - p.lambda1 * d_dot - p.lambda2 * d_ddot
        assert np.all(d >= guard.guard.activation) and np.all(phi < 0)
    assert skipped > 20


@pytest.mark.parametrize("cap,slowed", [(0.25, True), (5.0, False)])
def test_a_tool_closing_fast_on_the_receiving_hand_is_slowed_to_the_cap(robot, shape, cap, slowed):
    """In a handover the hand's pair has the speed-cap row: a tool driven at the hand faster
    than the cap gets slowed (active), one under the cap is left alone (an index of a short
    horizon, lambda1 = 0.01 s, leaves the rest of the person alone here)."""
    config = ControllerConfig(params=IndexParams(lambda1=0.01, lambda2=0.0), guard=GuardParams(hand_speed=cap))
    ctrl = Controller(robot, "handover", config)
    assert ctrl.filter.receiving_hand == receiving_hand_id()
    hand = robot.tool_position(robot.home) + np.array([0.18, 0.0, 0.0])
    pose = HumanPose(1.1, 0.0, np.pi, hand)
    seg = human_capsules(pose, shape)
    q = robot.home
    J = robot.point_kinematics(q, np.zeros(6), np.zeros(6), robot.capsule_joint[4], robot.capsule_in_joint[4][1]).J
    dq = np.linalg.pinv(J) @ np.array([0.5, 0.0, 0.0])       # the tool at 0.5 m/s toward the hand
    ddq = np.zeros(6)
    robot.prepare(q, dq, ddq)
    dm = ctrl.distance
    pair = dm.critical_pair(seg, np.zeros_like(seg), ctrl._person_pairs)
    bounds = admissible_jerk(ddq, robot.limits, 0.008, q, dq)
    out = ctrl.filter(q, dq, ddq, np.zeros(6), pair, dm, seg, np.zeros_like(seg), bounds)
    assert out.active == slowed
    if slowed:
        assert (J @ out.u)[0] < 0.0       # the tool's jerk points away from the hand


def test_guard_parameters_are_checked():
    with pytest.raises(InvalidParameter, match="fixture_lambda2"):
        GuardParams(fixture_lambda1=0.1, fixture_lambda2=0.01)
    with pytest.raises(InvalidParameter, match="hand_speed"):
        GuardParams(hand_speed=0.0)
    with pytest.raises(InvalidParameter, match="quiet_time"):
        GuardParams(quiet_time=0.0)


def test_the_guards_controller_leaves_the_base_table_pair_out_and_the_papers_keeps_it(robot):
    pairs = {paper: {(ri, a) for ri, a, _ in Controller(robot, "home", ControllerConfig(paper=paper),
                                                       [TABLE]).distance.pair_info}
             for paper in (False, True)}
    assert (0, 100) in pairs[True] and (0, 100) not in pairs[False]
