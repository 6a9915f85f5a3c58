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


class TickBounds:
    """`joint_limit_jerk_bounds` for one robot, index and tau, precomputed. The four indices of a
    joint are the rows of one linear map of its state, phi = c_q q + c_v dq + c_a ddq + c_0, so
    the whole computation is a dozen array operations on (4, n) arrays (rows: q+, q-, v+, v-)."""

    def __init__(self, limits: Limits, tau: float, index: JointLimitIndex):
        t2, t3 = 0.5 * tau * tau, tau * tau * tau / 6.0
        one, zero = np.ones_like(index.lambda1), np.zeros_like(index.lambda1)
        sign = np.array([1.0, -1.0, 1.0, -1.0])[:, None]
        lam1, lam2, mu = index.lambda1, index.lambda2, index.mu
        self.c_q = sign * np.stack([one, one, zero, zero])
        self.c_v = sign * np.stack([lam1, lam1, one, one])
        self.c_a = sign * np.stack([lam2, lam2, mu, mu])
        self.c_0 = np.stack([index.margin - limits.upper, limits.lower + index.margin, -limits.velocity, -limits.velocity])
        # phi at u = 0 after the tick, minus phi now: tau dq + (tau^2/2 + lambda1 tau) ddq, tau ddq
        self.d_v = sign * np.stack([tau * one, tau * one, zero, zero])
        self.d_a = sign * np.stack([t2 + lam1 * tau, t2 + lam1 * tau, tau * one, tau * one])
        g_q = t3 + lam1 * t2 + lam2 * tau
        g_v = t2 + mu * tau
        self.inv_gain = 1.0 / (sign * np.stack([g_q, g_q, g_v, g_v]))
        # outside the set the index must fall with the time constant of its first coefficient
        self.decay = np.maximum(0.0, 1.0 - tau / np.stack([lam1, lam1, mu, mu]))

    def __call__(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        now = self.c_q * q + self.c_v * dq + self.c_a * ddq + self.c_0
        free = now + self.d_v * dq + self.d_a * ddq
        target = np.maximum(now, 0.0) * self.decay
        u = (target - free) * self.inv_gain
        return np.maximum(u[1], u[3]), np.minimum(u[0], u[2])


_TICK_BOUNDS: dict[tuple[int, float], tuple[JointLimitIndex, Limits, TickBounds]] = {}


def joint_limit_jerk_bounds(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, limits: Limits, tau: float,
                            index: JointLimitIndex) -> tuple[np.ndarray, np.ndarray]:
    """The jerks (rad/s^3) that hold the four indices of each joint over one tick:
    phi(x_{k+1}) <= b with x_{k+1} the exact step (1) of the joint's triple integrator.

        q+ = q + tau dq + tau^2/2 ddq + tau^3/6 u,  dq+ = dq + tau ddq + tau^2/2 u,  ddq+ = ddq + tau u,
        phi_q+(x+) = phi_q+(x+ at u = 0) + g_q u,   g_q = tau^3/6 + lambda1 tau^2/2 + lambda2 tau,
        phi_v+(x+) = phi_v+(x+ at u = 0) + g_v u,   g_v = tau^2/2 + mu tau,

    and the same with the signs flipped for the lower sides. The bound b is 0 inside the set
    (the paper's rule); outside it the index must fall with the time constant of its first
    coefficient, b = (1 - tau / lambda1) phi (mu for the speed). Returns (lo, hi) per joint,
    possibly lo > hi (the caller intersects them with its box and decides)."""
    key = (id(index), tau)
    entry = _TICK_BOUNDS.get(key)
    if entry is None or entry[0] is not index or entry[1] is not limits:
        entry = _TICK_BOUNDS[key] = (index, limits, TickBounds(limits, tau, index))
    return entry[2](q, dq, ddq)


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
