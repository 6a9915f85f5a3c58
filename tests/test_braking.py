"""jssa.braking: the time-optimal bounded-jerk brake (the discrete one the arm executes and the
continuous profile the shield follows), its stopping time and reach."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jssa.braking import brake_jerk, brake_profile, brake_time, joint_stop_reach
from jssa.dynamics import TAU, step_joints


# ---- the bounded-jerk brake and its stopping distance ----------------------------------------------
def test_brake_ends_exactly_at_rest_within_the_bounds_the_time_and_the_distance_it_promises(robot, rng):
    """From random joint states, `brake_jerk` tick by tick: |u| <= jmax, |a| <= amax, the joint at
    rest after at most brake_time + 3 ticks, never farther from its start than joint_stop_reach
    (jssa.braking.stopping_distance, both directions)."""
    lim = robot.limits
    A, J = lim.acceleration, lim.jerk
    for _ in range(150):
        v = rng.uniform(-1, 1, 6) * lim.velocity * rng.choice([0.003, 0.05, 0.3, 1.0])
        a = rng.uniform(-1, 1, 6) * A * rng.choice([0.0, 0.2, 1.0])
        T, reach = brake_time(v, a, A, J), joint_stop_reach(v, a, A, J)
        p, dq, ddq = np.zeros(6), v.copy(), a.copy()
        far = np.zeros(6)
        for k in range(1, 400):
            u = brake_jerk(dq, ddq, A, J, TAU)
            assert np.all(np.abs(u) <= J)
            p, dq, ddq = step_joints(p, dq, ddq, u, TAU)
            assert np.all(np.abs(ddq) <= A * (1 + 1e-9))
            far = np.maximum(far, np.abs(p))
            if np.all(np.abs(dq) < 1e-9) and np.all(np.abs(ddq) < 1e-9):
                break
        else:
            pytest.fail(f"no stop from v={v}, a={a}")
        assert k * TAU <= np.max(T) + 3 * TAU
        assert np.all(far <= reach + 1e-12)
        # and it stays at rest
        assert np.all(brake_jerk(np.zeros(6), np.zeros(6), A, J, TAU) == 0.0)


def test_brake_time_of_the_textbook_profiles():
    A, J = np.array([2.0]), np.array([10.0])
    # triangular: v = 0.1, a = 0: peak sqrt(J v) = 1 < A, T = 2 sqrt(v / J)
    assert brake_time(np.array([0.1]), np.zeros(1), A, J)[0] == pytest.approx(2 * math.sqrt(0.01))
    # trapezoidal: v = 1 (> A^2 / J): ramp A / J, hold v / A - A / J, ramp A / J
    assert brake_time(np.array([1.0]), np.zeros(1), A, J)[0] == pytest.approx(1.0 / 2.0 + 2.0 / 10.0)
    # symmetric in the direction
    assert brake_time(np.array([-1.0]), np.zeros(1), A, J)[0] == pytest.approx(0.7)


def test_brake_profile_reaches_rest_within_the_bounds_along_a_consistent_path(robot, rng):
    """The continuous profile from random states, a third of them with some joints on their
    switching curve (v = -a |a| / 2 J: only a ramp of a to zero is left, the state the discrete
    brake lands on): it starts at the state, |a| <= amax, |a-dot| <= jmax, at rest (v = a = 0)
    at its duration and after, positions the integral of its velocities, and its duration the
    textbook one of `brake_time`."""
    lim = robot.limits
    A, J = lim.acceleration, lim.jerk
    for n in range(300):
        v = rng.uniform(-1, 1, 6) * lim.velocity * rng.choice([0.0, 0.05, 1.0])
        a = rng.uniform(-1, 1, 6) * A * rng.choice([0.0, 0.5, 1.0])
        if n % 3 == 0:   # (both signs of a: the ramp up and the ramp down)
            on_curve = rng.random(6) < 0.5
            v = np.where(on_curve, -a * np.abs(a) / (2.0 * J), v)
        p0 = rng.uniform(-1, 1, 6)
        b = brake_profile(p0, v, a, A, J)
        start = b.state_at(0.0)
        assert np.allclose(start[0], p0, atol=1e-15) and np.allclose(start[1], v, atol=1e-15)
        assert np.allclose(start[2], a, atol=1e-12)
        t = np.linspace(0.0, float(b.duration.max()) + 0.05, 3001)
        P, V, Acc = b.state_at(t)
        assert np.all(np.abs(Acc) <= A * (1 + 1e-9))
        assert np.all(np.abs(np.diff(Acc, axis=0)) <= J * (t[1] - t[0]) * (1 + 1e-6) + 1e-12)
        end = b.state_at(b.duration.max())
        assert np.allclose(end[1], 0.0, atol=1e-9) and np.allclose(end[2], 0.0, atol=1e-9)
        integral = p0 + np.concatenate([np.zeros((1, 6)), np.cumsum(0.5 * (V[1:] + V[:-1]) * (t[1] - t[0]), axis=0)])
        assert np.abs(integral - P).max() < 1e-5
        assert np.allclose(b.duration, brake_time(v, a, A, J), atol=1e-12)
        assert np.all(np.abs(P - p0).max(axis=0) <= joint_stop_reach(v, a, A, J) + 1e-9)
