"""The joint-limit indices of the form (6): condition (7) per joint, invariance over long runs
with any jerk of U, and the hardest brake from inside the set stays within the range."""

from __future__ import annotations

import numpy as np
import pytest

from jssa.dynamics import TAU, step_joints
from jssa.joint_limits import JointLimitIndex, in_invariant_set, joint_indices, joint_limit_jerk_bounds
from jssa.robot import Limits
from jssa.safety import admissible_jerk, joint_limit_index

SLACK = 1e-9  # float round-off on an index of a few rad


def simulate_hardest_brake(p, v, a, vmax, amax, jmax, tau=TAU, max_ticks=5000):
    """Brake one joint moving up (v >= 0) as hard as the limits allow, tick by tick with the exact
    step: jerk down to -a_max, hold, and ramp the acceleration back to zero as the speed runs out.
    Returns (the highest position reached, the highest speed)."""
    top, vtop = p, v
    for _ in range(max_ticks):
        if v <= 0.0 and a <= 0.0:
            break
        ramp = a * a / (2.0 * jmax) if a < 0 else 0.0  # speed still lost while a returns to zero
        if a < 0 and v <= ramp:
            j = min(jmax, -a / tau)
        else:
            j = float(np.clip((-amax - a) / tau, -jmax, jmax))
        p, v, a = (float(x) for x in step_joints(np.array(p), np.array(v), np.array(a), np.array(j), tau))
        top, vtop = max(top, p), max(vtop, v)
    return top, vtop


def inside_states(lim: Limits, index: JointLimitIndex, rng, n: int, near: float = 0.6):
    """n joint states (q, dq, ddq) of the set the indices keep invariant from rest
    (`in_invariant_set`), drawn near the upper stop (within `near` rad) with speeds toward it:
    the hard part of the set."""
    out = []
    while len(out) < n:
        q = lim.upper - rng.uniform(0.0, near, 6)
        dq = rng.uniform(-0.2, 1.0, 6) * lim.velocity * rng.uniform(0, 0.3)
        ddq = rng.uniform(-1.0, 1.0, 6) * lim.acceleration
        if np.all(in_invariant_set(q, dq, ddq, lim, index)):
            out.append((q, dq, ddq))
    return out


def test_the_coefficients_satisfy_condition_7_and_have_negative_real_roots_for_every_joint(robot):
    lim = robot.limits
    ix = joint_limit_index(lim)
    assert np.all(ix.lambda1 > 0) and np.all(ix.lambda2 > 0) and np.all(ix.mu > 0)
    tol = 1 + 1e-12  # the smallest coefficients meet two of the conditions with equality
    assert np.all(ix.lambda1 ** 2 * tol >= 4 * ix.lambda2)                           # real roots
    assert np.all(lim.velocity + ix.lambda1 * lim.acceleration <= ix.lambda2 * lim.jerk * tol)  # u = -j_max wins
    assert np.all(lim.velocity <= ix.lambda1 * lim.acceleration)                    # at ddq = -a_max
    assert np.all(lim.acceleration <= ix.mu * lim.jerk)                             # the speed index


def test_the_coefficients_follow_the_bounds_a_slower_joint_needs_more_lead_time():
    fast = Limits(np.array([-3.0]), np.array([3.0]), np.array([2.0]), np.array([10.0]), np.array([100.0]))
    slow = Limits(fast.lower, fast.upper, fast.velocity, fast.acceleration, np.array([25.0]))
    assert JointLimitIndex.from_limits(slow).lambda1[0] > JointLimitIndex.from_limits(fast).lambda1[0]


def test_at_home_at_rest_no_joint_limit_cuts_the_jerk_box(robot):
    plain = admissible_jerk(np.zeros(6), robot.limits, TAU)
    with_state = admissible_jerk(np.zeros(6), robot.limits, TAU, robot.home, np.zeros(6))
    np.testing.assert_array_equal(plain[0], with_state[0])
    np.testing.assert_array_equal(plain[1], with_state[1])


def test_inside_the_set_every_jerk_of_U_keeps_the_indices_and_the_joint_can_still_brake(robot, rng):
    """From a state with every index <= 0, the ends and the middle of U keep them <= 0 after the
    tick, and the hardest brake from there stops before the upper stop and under the speed
    limit: each joint can stop with the jerk and acceleration bounds it has."""
    lim = robot.limits
    ix = joint_limit_index(lim)
    cut = 0
    for q, dq, ddq in inside_states(lim, ix, rng, 150):
        plain_lo, plain_hi = admissible_jerk(ddq, lim, TAU)
        lo, hi = admissible_jerk(ddq, lim, TAU, q, dq)
        assert np.all(lo <= hi)
        assert np.all(lo >= plain_lo) and np.all(hi <= plain_hi)  # a subset of the box
        cut += int(np.sum(hi < plain_hi))
        for u in (lo, hi, 0.5 * (lo + hi)):
            q1, dq1, ddq1 = step_joints(q, dq, ddq, u, TAU)
            for phi in joint_indices(q1, dq1, ddq1, lim, ix):
                assert np.all(phi <= SLACK)
            for i in range(6):
                top, vtop = simulate_hardest_brake(q1[i], dq1[i], ddq1[i], lim.velocity[i], lim.acceleration[i], lim.jerk[i])
                assert top <= lim.upper[i]
                assert vtop <= lim.velocity[i]
    assert cut > 30  # the draw is near the stops: the indices do cut U


@pytest.mark.parametrize("push", ["toward the upper stops", "toward the lower stops", "random"])
def test_any_jerks_of_U_from_rest_never_take_a_joint_past_its_range_or_speed(robot, rng, push):
    """4,000 ticks (32 s) of the jerk at one end of U (or a random one), from rest anywhere in
    the range: the arm presses into its stops as hard as U lets it and never passes them."""
    lim = robot.limits
    for _ in range(3):
        q = rng.uniform(lim.lower, lim.upper) * 0.9
        dq, ddq = np.zeros(6), np.zeros(6)
        for k in range(4000):
            lo, hi = admissible_jerk(ddq, lim, TAU, q, dq)
            if push == "random":
                side = rng.random(6) < (0.5 + 0.5 * np.sin(k / 300.0))
                u = np.where(side, hi, lo)
            else:
                u = hi if push == "toward the upper stops" else lo
            q, dq, ddq = step_joints(q, dq, ddq, u, TAU)
            assert np.all(q <= lim.upper) and np.all(q >= lim.lower), f"tick {k}: q beyond its range"
            assert np.all(np.abs(dq) <= lim.velocity * (1 + 1e-12)), f"tick {k}: joint speed beyond its limit"
            assert np.all(np.abs(ddq) <= lim.acceleration * (1 + 1e-12))
        if push == "toward the upper stops":
            assert np.all(q > lim.upper - np.deg2rad(2.0))  # it got there: the indices do not freeze the arm


def test_full_jerk_toward_a_stop_the_joint_is_racing_at_is_cut(robot):
    lim = robot.limits
    lo, hi = admissible_jerk(np.zeros(6), lim, TAU, lim.upper - 0.05, 0.3 * lim.velocity)
    assert np.all(hi < 0)  # it must brake now


def test_a_joint_beyond_its_range_is_steered_back_and_U_stays_a_box(robot):
    """A state outside the set (a joint 2 deg past its upper stop, at rest): U only holds jerks
    that drive the index down, and running them brings the joint back inside."""
    lim = robot.limits
    ix = joint_limit_index(lim)
    q, dq, ddq = lim.upper + np.deg2rad(2.0), np.zeros(6), np.zeros(6)
    phi0 = joint_indices(q, dq, ddq, lim, ix)[0]
    for _ in range(2000):
        lo, hi = admissible_jerk(ddq, lim, TAU, q, dq)
        assert np.all(lo <= hi)
        q, dq, ddq = step_joints(q, dq, ddq, hi, TAU)
    assert np.all(q <= lim.upper - 0.9 * ix.margin)         # back inside, at the margin
    assert np.all(joint_indices(q, dq, ddq, lim, ix)[0] < 1e-5 * phi0)  # the index decays to 0
    assert np.all(joint_indices(q, dq, ddq, lim, ix)[0] < phi0)


def test_the_bounds_are_the_exact_tick_of_the_index(robot, rng):
    """joint_limit_jerk_bounds solves phi(x_{k+1}) = b for u: stepping with that u lands on b."""
    lim = robot.limits
    ix = joint_limit_index(lim)
    for q, dq, ddq in inside_states(lim, ix, rng, 20):
        lo, hi = joint_limit_jerk_bounds(q, dq, ddq, lim, TAU, ix)
        q1, dq1, ddq1 = step_joints(q, dq, ddq, hi, TAU)
        up, _, vel_up, _ = joint_indices(q1, dq1, ddq1, lim, ix)
        np.testing.assert_allclose(np.maximum(up, vel_up), 0.0, atol=1e-9)
