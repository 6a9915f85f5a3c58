"""Pieces several test files share: the critical pair of a posed arm and person, and random
robot states for the filters' property tests."""

import math

import numpy as np
from hypothesis import strategies as st

from jssa.dynamics import TAU
from jssa.human import human_capsules
from jssa.safety import admissible_jerk


def pair_for(robot, distance_model, shape, q, pose, velocity=(0.0, 0.0, 0.0)):
    """The critical pair with the arm at q and the person at `pose`, every capsule end moving at
    `velocity` (m/s)."""
    robot.forward(q)
    vel = np.zeros((6, 2, 3))
    vel[...] = np.asarray(velocity, dtype=float)
    return distance_model.critical_pair(human_capsules(pose, shape), vel)


# a joint state anywhere in the range and within the speed and acceleration limits, a nominal
# jerk up to twice the bound, a person anywhere around the arm, moving
RANDOM_STATE = dict(
    q_unit=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6),
    dq_unit=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    ddq_unit=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    u_unit=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
    x=st.floats(-0.3, 1.5), y=st.floats(-1.0, 1.0), yaw=st.floats(-np.pi, np.pi),
    v=st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-0.5, 0.5)),
)


def state_from_units(limits, q_unit, dq_unit, ddq_unit, u_unit):
    """(q, dq, ddq, u_nom) from draws in units of the limits."""
    q = limits.lower + np.asarray(q_unit) * (limits.upper - limits.lower)
    return (q, np.asarray(dq_unit) * limits.velocity, np.asarray(ddq_unit) * limits.acceleration,
            np.asarray(u_unit) * limits.jerk)


def assert_valid_output(out, q, dq, ddq, limits):
    """A filter's output is finite, inside U, and keeps the next acceleration within its limit."""
    lo, hi = admissible_jerk(ddq, limits, TAU, q, dq)
    assert np.all(np.isfinite(out.u))
    assert np.all(out.u >= lo) and np.all(out.u <= hi)
    assert np.all(np.abs(ddq + TAU * out.u) <= limits.acceleration * (1 + 1e-12))
    assert all(math.isfinite(z) for z in (out.d, out.d_dot, out.d_ddot, out.phi, out.rel_velocity, out.rel_acceleration))
    assert isinstance(out.active, bool) and isinstance(out.infeasible, bool)
