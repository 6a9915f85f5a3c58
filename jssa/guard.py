"""The default guard: JSSA on every pair that means something, with a row of its own kind for
fixtures and for the hand that receives a handover.

The paper guards one critical pair (`--paper` keeps that filter exactly). Here every robot x
person pair that is near (`activation`) or may have phi >= 0 gets the JSSA row (13) of its own,
all in one QP (14), so that avoiding one pair cannot push another into the person. Two kinds of
pair get a different row:

- A fixture (table, wall) is not a person: the task must work close to it. Its row keeps the
  linear index  psi = d_f - d - l1 d-dot - l2 d-ddot <= 0  (d_f a small margin, l1 a short time
  constant), which allows an approach speed of (d - d_f) / l1 near the fixture instead of the
  person index's (d^2 - d_min^2) / lambda1 (1.3 cm/s at 0.2 m).
- The receiving hand of a handover is the goal: near it the row caps the speed at which the robot
  closes on the hand,  chi = -d-dot - l_v d-ddot - v_cap <= 0  (the closing speed relaxes to at
  most v_cap with time constant l_v). v_cap = 0.25 m/s, ISO 10218-1's reduced speed for the tool
  centre point, a common and conservative cap for a tool moving toward a receiving hand
  (ISO/TS 15066 allows transient contact of the hand below its force limits; the shield still
  keeps d_min from the whole person on every brake path).

A pair whose robot capsule cannot move (the base turning about its own axis: L = 0) never gets a
row and never stands for the person: no jerk can change it. The base x fixture pairs are not even
built (`DistanceModel(static_fixture_pairs=False)`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import CriticalPair, DistanceModel, human_agent_id
from .human import RIGHT_ARM
from .multi import MultiRowQP
from .safety import (
    RHO_MIN, FilterOutput, IndexParams, InvalidParameter, JSSAFilter, admissible_jerk, distance_derivatives,
    predicted_relative_state, safety_index,
)


@dataclass(frozen=True)
class GuardParams:
    """What the default guard adds to the index parameters (m, s, m/s)."""

    activation: float = 0.5        # m: person pairs closer than this get a row (and those with phi >= 0)
    fixture_d_min: float = 0.02    # m: the margin kept from fixtures
    fixture_lambda1: float = 0.2   # s
    fixture_lambda2: float = 0.01  # s^2 (1 + 0.2 s + 0.01 s^2 = (1 + 0.1 s)^2: a double root at -10)
    fixture_activation: float = 0.3  # m: fixture pairs closer than this get a row
    hand_speed: float = 0.25       # m/s: cap of the speed toward the receiving hand (ISO 10218-1)
    hand_lambda: float = 0.1       # s: time constant of that cap's row
    shield_margin: float = 0.01    # m: every brake path keeps d_min + this from every person
    plan_margin: float = 0.05      # m: a new plan's path keeps d_min + this from every person as they stand
    quiet_ticks: int = 6           # ticks without a safety action before the replans (the original's 6)

    def __post_init__(self) -> None:
        for name in ("activation", "fixture_lambda1", "fixture_activation", "hand_speed", "hand_lambda"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidParameter(f"{name} = {v!r} must be a finite number > 0")
        for name in ("fixture_d_min", "fixture_lambda2", "shield_margin", "plan_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidParameter(f"{name} = {v!r} must be a finite number >= 0")
        if self.fixture_lambda2 > self.fixture_lambda1 ** 2 / 4:
            raise InvalidParameter(f"fixture_lambda2 = {self.fixture_lambda2:g} > fixture_lambda1^2 / 4: the "
                                   "roots of 1 + l1 s + l2 s^2 are not negative real")
        if not (isinstance(self.quiet_ticks, int) and self.quiet_ticks >= 1):
            raise InvalidParameter(f"quiet_ticks = {self.quiet_ticks!r} must be an integer >= 1")


def derivative_gradients(delta: np.ndarray, radius_sum: float) -> tuple[float, float, float, np.ndarray]:
    """(d, d-dot, d-ddot) of the relative state delta (9,) as in (12), and their gradients with
    respect to delta, rows of a (3, 9) array. With rho = |dp|, w = dp'dv:

        d-dot = w / rho:        d/d dp = (dv - d-dot n) / rho,   d/d dv = n
        d-ddot = (dv'dv + dp'da - d-dot^2) / rho:
                 d/d dp = (da - 2 d-dot d(d-dot)/d dp - d-ddot n) / rho,
                 d/d dv = 2 (dv - d-dot n) / rho,   d/d da = n

    with n = dp / rho."""
    dp, dv, da = delta[0:3], delta[3:6], delta[6:9]
    rho = max(math.sqrt(float(dp @ dp)), RHO_MIN)
    n = dp / rho
    d, d_dot, d_ddot = distance_derivatives(delta, radius_sum)
    tangential = (dv - d_dot * n) / rho          # d(d-dot)/d dp
    G = np.zeros((3, 9))
    G[0, 0:3] = n
    G[1, 0:3] = tangential
    G[1, 3:6] = n
    G[2, 0:3] = (da - 2.0 * d_dot * tangential - d_ddot * n) / rho
    G[2, 3:6] = 2.0 * tangential
    G[2, 6:9] = n
    return d, d_dot, d_ddot, G


def fixture_index(d: float, d_dot: float, d_ddot: float, g: GuardParams) -> float:
    """The fixture's index psi = d_f - d - l1 d-dot - l2 d-ddot (m)."""
    return g.fixture_d_min - d - g.fixture_lambda1 * d_dot - g.fixture_lambda2 * d_ddot


def approach_speed_index(d_dot: float, d_ddot: float, g: GuardParams) -> float:
    """The receiving hand's index chi = -d-dot - l_v d-ddot - v_cap (m/s): positive when the robot
    closes on the hand faster than v_cap (or accelerates toward it)."""
    return -d_dot - g.hand_lambda * d_ddot - g.hand_speed


def decay_bound(index: float, tau: float, time_constant: float) -> float:
    """What a linear index must not exceed at k+1: 0 inside its safe set; outside, its value
    decayed by one tick of `time_constant` (s), the rate the row's own dynamics allow."""
    return 0.0 if index <= 0.0 else index * max(0.0, 1.0 - tau / time_constant)


def linear_row(Delta: np.ndarray, BJ: np.ndarray, radius_sum: float, weights: np.ndarray, offset: float,
               bound: float) -> tuple[np.ndarray, float]:
    """The row L u >= S of an index linear in (d, d-dot, d-ddot),
    index = offset - weights' (d, d-dot, d-ddot), kept <= bound at delta = Delta + BJ u (first
    order in u, as (13)): S = index(Delta) - bound, L = weights' G BJ."""
    d, d_dot, d_ddot, G = derivative_gradients(Delta, radius_sum)
    value = offset - (weights[0] * d + weights[1] * d_dot + weights[2] * d_ddot)
    return (weights @ G) @ BJ, value - bound


class GuardFilter(JSSAFilter):
    """JSSA with a row for every pair that means something (module docstring)."""

    name = "jssa"
    wants_all_pairs = True

    def __init__(self, robot, params: IndexParams, tau: float, guard: GuardParams | None = None):
        super().__init__(robot, params, tau)
        self.guard = guard or GuardParams()
        self.multi_qp = MultiRowQP(robot.nq, robot.limits.jerk)
        self.receiving_hand: int | None = None  # agent id of the hand a handover delivers to
        self.rows = 0
        g = self.guard
        self._fixture_w = np.array([1.0, g.fixture_lambda1, g.fixture_lambda2])
        self._hand_w = np.array([0.0, -1.0, -g.hand_lambda])

    def candidate_pairs(self, distance: DistanceModel, human_segments: np.ndarray, human_velocity: np.ndarray,
                        activation: float | None = None) -> list[CriticalPair]:
        """Every pair of a movable robot capsule that may need a row, the critical pair of the
        last `critical_pair` call left out: person pairs closer than `activation` or whose index
        may be non-negative (the bound of `MultiJSSAFilter.candidate_pairs`), fixture pairs closer
        than `fixture_activation` or whose fixture index may be non-negative."""
        p, g = self.params, self.guard
        d = distance.distances()
        v_robot, a_robot = self.robot.capsule_motion_bounds()
        v_human = np.sqrt(np.vecdot(human_velocity, human_velocity)).max(axis=1)
        rows = distance.pair_human_row
        person = rows >= 0
        v_h = np.where(person, v_human[np.maximum(rows, 0)], 0.0)
        ri = distance.pair_robot
        phi_max = p.d_min * p.d_min - d * d + p.lambda1 * (v_robot[ri] + v_h) + p.lambda2 * a_robot[ri]
        psi_max = g.fixture_d_min - d + g.fixture_lambda1 * v_robot[ri] + g.fixture_lambda2 * a_robot[ri]
        act = g.activation if activation is None else activation
        keep = np.where(person, (d < act) | (phi_max >= 0.0), (d < g.fixture_activation) | (psi_max >= 0.0))
        return distance.other_pairs(keep & distance.movable_pair, human_segments, human_velocity)

    def pair_row(self, q, dq, ddq, pair: CriticalPair):
        """(L, S, index, delta) of one pair, by its kind: the person's JSSA row (13) with the
        switching bound, the fixture's linear row, or the receiving hand's speed cap."""
        g, tau = self.guard, self.tau
        pk, delta = self._kinematics(q, dq, ddq, pair)
        r = pair.radius_sum
        Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, tau)
        BJ = self.BC @ pk.J
        if not pair.agent_is_human:
            d, d_dot, d_ddot = distance_derivatives(delta, r)
            psi = fixture_index(d, d_dot, d_ddot, g)
            L, S = linear_row(Delta, BJ, r, self._fixture_w, g.fixture_d_min, decay_bound(psi, tau, g.fixture_lambda1))
            return L, S, psi, delta
        if pair.agent_id == self.receiving_hand:
            d, d_dot, d_ddot = distance_derivatives(delta, r)
            chi = approach_speed_index(d_dot, d_ddot, g)
            L, S = linear_row(Delta, BJ, r, self._hand_w, -g.hand_speed, decay_bound(chi, tau, g.hand_lambda))
            return L, S, chi, delta
        L, S, phi, _, _, delta = self.constraint_row(q, dq, ddq, pair)
        return L, S, phi, delta

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, others: list[CriticalPair] = ()) -> FilterOutput:
        """The rows of `pair` (the closest movable person pair) and of `others`, in one QP.
        `active` when the rows changed the command (a clip to U alone is not a safety action)."""
        lo, hi = admissible_jerk(ddq, self.robot.limits, self.tau, q, dq)
        Ls, Ss, ds = [], [], []
        for other in (pair, *others):
            L, S, index, delta = self.pair_row(q, dq, ddq, other)
            if other is pair:
                delta0 = delta
            Ls.append(L)
            Ss.append(S)
            ds.append(other.distance if other.agent_is_human else other.distance + 1.0)  # people give way last
        d, d_dot, d_ddot = distance_derivatives(delta0, pair.radius_sum)
        phi = safety_index(d, d_dot, d_ddot, self.params)
        L, S = np.vstack(Ls), np.array(Ss)
        self.rows = len(S)
        u0 = np.minimum(np.maximum(u_nom, lo), hi)
        out = dict(d=pair.distance, d_dot=d_dot, d_ddot=d_ddot, phi=phi)
        speeds = self._relative_speeds(delta0)
        if np.all(L @ u0 >= S):
            return FilterOutput(u0, False, False, rel_velocity=speeds[0], rel_acceleration=speeds[1], **out)
        u, infeasible = self.multi_qp.solve(u_nom, L, S, np.array(ds), lo, hi)
        return FilterOutput(u, True, infeasible, rel_velocity=speeds[0], rel_acceleration=speeds[1], **out)


def receiving_hand_id() -> int:
    """Agent id of the hand a handover delivers to: the first person's right arm."""
    return human_agent_id(0, RIGHT_ARM)
