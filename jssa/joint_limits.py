"""Joint limits as jerk-based safety indices of the form (6).

The paper's index (6) is phi = phi0* + lambda1 phi0' + lambda2 phi0'' for a constraint phi0 <= 0
of relative degree three in the jerk. A joint's position limit is one such constraint per side,
and its speed limit one of relative degree two, so each gets an index of that form, per joint i
(radians, rad/s, rad/s^2; m_i a margin before the stop):

    position, upper:  phi0 = q - (upper - m),   phi_q+ = phi0 + lambda1 dq + lambda2 ddq
    position, lower:  phi0 = (lower + m) - q,   phi_q- = phi0 - lambda1 dq - lambda2 ddq
    speed, upper:     psi0 = dq - v_max,        phi_v+ = psi0 + mu ddq
    speed, lower:     psi0 = -v_max - dq,       phi_v- = psi0 - mu ddq

Here phi0* = phi0 (the person's index squares the distance to shape its gradient; a joint gains
nothing from that, and the linear index makes condition (7) exact in closed form, below). With the
roots of 1 + lambda1 s + lambda2 s^2 (and of 1 + mu s) negative real, the theorem the paper cites
keeps the joint inside its range and under its speed while every index is held <= 0.

Feasibility (7), per joint. On phi_q+ = 0 the index moves at phi' = dq + lambda1 ddq + lambda2 u,
with |dq| <= v_max (the speed index), |ddq| <= a_max and u in U:
  - while ddq > -a_max the joint can apply u = -j_max: need v_max + lambda1 a_max <= lambda2 j_max;
  - at ddq = -a_max only u >= 0 is left (the acceleration limit): need v_max <= lambda1 a_max;
  - negative real roots: lambda1^2 >= 4 lambda2.
The smallest lambda1 meeting the first and third with equality is
lambda1 = 2 a/j + 2 sqrt((a/j)^2 + v/j) (per joint; `JointLimitIndex.from_limits`). For the speed
index phi_v+' = ddq + mu u, so mu j_max >= a_max. Over one tick the extra terms of the exact
triple-integrator step only help (they carry the sign of u), so the discrete step keeps what the
continuous argument promises; `safety_factor` adds room on top.

Each index after one tick is affine in the joint's own jerk (the step (1) is exact and the index
linear), so "phi(x_{k+1}) <= b" is a bound on u_i: the indices intersect U in a box again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .robot import Limits


@dataclass(frozen=True)
class JointLimitIndex:
    """The coefficients of the joint-limit indices, per joint: lambda1 (s), lambda2 (s^2) of the
    position indices, mu (s) of the speed indices, and the margin before each stop (rad)."""

    lambda1: np.ndarray
    lambda2: np.ndarray
    mu: np.ndarray
    margin: np.ndarray

    @classmethod
    def from_limits(cls, limits: Limits, margin: float = np.deg2rad(0.5), safety_factor: float = 1.0) -> "JointLimitIndex":
        """The smallest coefficients that satisfy (7) for each joint's own bounds (module
        docstring), times `safety_factor` (>= 1) where the root condition leaves room."""
        v, a, j = limits.velocity, limits.acceleration, limits.jerk
        lam1 = safety_factor * np.maximum(2.0 * a / j + 2.0 * np.sqrt((a / j) ** 2 + v / j), v / a)
        lam2 = np.minimum(lam1 * lam1 / 4.0, safety_factor * (v + lam1 * a) / j)
        mu = safety_factor * a / j
        return cls(lam1, lam2, mu, np.full_like(v, float(margin)))


def joint_indices(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, limits: Limits,
                  index: JointLimitIndex) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(phi_q+, phi_q-, phi_v+, phi_v-) of the module docstring, elementwise (any shape that
    broadcasts with the limits). A joint is inside its safe set when all four are <= 0."""
    reach = index.lambda1 * dq + index.lambda2 * ddq
    pos_up = q - (limits.upper - index.margin) + reach
    pos_down = (limits.lower + index.margin) - q - reach
    vel_up = dq - limits.velocity + index.mu * ddq
    vel_down = -limits.velocity - dq - index.mu * ddq
    return pos_up, pos_down, vel_up, vel_down


def _target(phi: np.ndarray, decay: np.ndarray, tau: float) -> np.ndarray:
    """The bound b of phi(x_{k+1}) <= b: 0 inside the set (the paper's rule); outside it the
    index must fall with the time constant of its own first coefficient, b = (1 - tau/T) phi."""
    return np.where(phi <= 0.0, 0.0, phi * np.maximum(0.0, 1.0 - tau / decay))


def joint_limit_jerk_bounds(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, limits: Limits, tau: float,
                            index: JointLimitIndex) -> tuple[np.ndarray, np.ndarray]:
    """The jerks (rad/s^3) that hold the four indices of each joint over one tick:
    phi(x_{k+1}) <= b with x_{k+1} the exact step (1) of the joint's triple integrator.

        q+ = q + tau dq + tau^2/2 ddq + tau^3/6 u,  dq+ = dq + tau ddq + tau^2/2 u,  ddq+ = ddq + tau u,
        phi_q+(x+) = phi_q+(x+ at u = 0) + g_q u,   g_q = tau^3/6 + lambda1 tau^2/2 + lambda2 tau,
        phi_v+(x+) = phi_v+(x+ at u = 0) + g_v u,   g_v = tau^2/2 + mu tau,

    and the same with the signs flipped for the lower sides. Returns (lo, hi) per joint, possibly
    lo > hi (the caller intersects them with its box and decides)."""
    t2, t3 = 0.5 * tau * tau, tau * tau * tau / 6.0
    q1 = q + tau * dq + t2 * ddq
    dq1 = dq + tau * ddq
    now = joint_indices(q, dq, ddq, limits, index)
    free = joint_indices(q1, dq1, ddq, limits, index)   # the indices after the tick at u = 0
    g_q = t3 + index.lambda1 * t2 + index.lambda2 * tau
    g_v = t2 + index.mu * tau
    hi = np.minimum((_target(now[0], index.lambda1, tau) - free[0]) / g_q,
                    (_target(now[2], index.mu, tau) - free[2]) / g_v)
    lo = np.maximum((free[1] - _target(now[1], index.lambda1, tau)) / g_q,
                    (free[3] - _target(now[3], index.mu, tau)) / g_v)
    return lo, hi


def time_constants(index: JointLimitIndex) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) with 1 + lambda1 s + lambda2 s^2 = (1 + a s)(1 + b s), a >= b > 0 (s)."""
    root = np.sqrt(np.maximum(index.lambda1 ** 2 - 4.0 * index.lambda2, 0.0))
    return 0.5 * (index.lambda1 + root), 0.5 * (index.lambda1 - root)


def in_invariant_set(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, limits: Limits,
                     index: JointLimitIndex) -> np.ndarray:
    """Elementwise: is the joint state in the set the indices keep invariant from rest? All four
    indices <= 0 and, as the comparison argument of the invariance theorem gives along the way,
    phi0 + a phi0' <= 0 and phi0 + b phi0' <= 0 on both sides for both time constants (and the
    speed within its limit). Every such state can still brake before its stops (the tests check
    it with the hardest brake)."""
    a, b = time_constants(index)
    up = q - (limits.upper - index.margin)
    down = (limits.lower + index.margin) - q
    ok = np.abs(dq) <= limits.velocity
    for phi in joint_indices(q, dq, ddq, limits, index):
        ok &= phi <= 0.0
    for c in (a, b):
        ok &= (up + c * dq <= 0.0) & (down - c * dq <= 0.0)
    return ok
