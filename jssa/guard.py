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

from . import compiled
from .dynamics import step_joints
from .geometry import CriticalPair, DistanceModel, human_agent_id, human_index, segment_parameters
from .human import RIGHT_ARM
from .multi import MultiRowQP
from .safety import (
    RHO_MIN, FilterInput, FilterOutput, IndexParams, InvalidParameter, JSSAFilter, distance_derivatives, predicted_relative_state,
)


GUARD_INDEX = IndexParams(lambda1=1.0, lambda2=0.25)
"""The default guard's index (6): lambda1 = 1 s, lambda2 = 0.25 s^2 (a double root at -2). The
braking shield holds the arm to what it can still stop from, so the index only shapes the
evasion; the paper's lambda1 = 3 s starts fleeing a 1 m/s walker 1.7 m away and halves the work
done in the safety campaign (docs/safety.md). Sampled condition (7): 8.8 % of boundary states
without a helpful jerk, against 12.5 % for the paper's (3, 1)."""


def default_params(algorithm: str, paper: bool = False) -> IndexParams:
    """The index parameters a run uses when none are given: the guard's for jssa without
    `paper`, the paper's (IndexParams()) otherwise."""
    return GUARD_INDEX if algorithm == "jssa" and not paper else IndexParams()


@dataclass(frozen=True)
class GuardParams:
    """What the default guard adds to the index parameters (m, s, m/s)."""

    activation: float = 0.5        # m: person pairs closer than this get a row (and those with phi >= 0)
    fixture_d_min: float = 0.02    # m: the margin kept from fixtures
    fixture_lambda1: float = 0.1   # s
    fixture_lambda2: float = 0.0025  # s^2 (1 + 0.1 s + 0.0025 s^2 = (1 + 0.05 s)^2: a double root at -20)
    fixture_activation: float = 0.3  # m: fixture pairs closer than this get a row
    hand_speed: float = 0.25       # m/s: cap of the speed toward the receiving hand (ISO 10218-1)
    hand_lambda: float = 0.1       # s: time constant of that cap's row
    shield_margin: float = 0.01    # m: every brake path keeps d_min + this from every person
    plan_margin: float = 0.05      # m: a new plan's path keeps d_min + this from every person as they stand
    quiet_time: float = 0.048      # s without a safety action before the replans (the original's 6 ticks of 8 ms)
    replan_time: float = 0.096     # s: while the rows act, the host plans again from the arm's state this often

    def __post_init__(self) -> None:
        for name in ("activation", "fixture_lambda1", "fixture_activation", "hand_speed", "hand_lambda", "quiet_time",
                     "replan_time"):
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

    def ticks(self, seconds: float, tau: float) -> int:
        """A duration of the guard (s) in ticks of tau (s), at least one: `quiet_time` and
        `replan_time` are times, so that the host plans as often at 1 kHz as at 125 Hz."""
        return max(1, int(round(seconds / tau)))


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

    def __init__(self, robot, params: IndexParams, tau: float, guard: GuardParams | None = None,
                 chain: "compiled.SerialChain | None" = None):
        """`chain`: the robot's compiled chain (`jssa.compiled`): the pairs and rows run compiled;
        None: the Python reference."""
        super().__init__(robot, params, tau)
        self.guard = guard or GuardParams()
        self.chain = chain
        self.multi_qp = MultiRowQP(robot.nq, robot.limits.jerk)
        self.receiving_hand: int | None = None  # agent id of the hand a handover delivers to
        self.rows = 0
        g = self.guard
        self._fixture_w = np.array([1.0, g.fixture_lambda1, g.fixture_lambda2])
        self._capsule_index = np.array([c.id for c in robot.capsules])  # capsule index -> link id
        self._capsule_row = {c.id: i for i, c in enumerate(robot.capsules)}  # link id -> capsule index
        self._reach_jerk = float(robot.reach @ robot.limits.jerk)
        self._fixtures = None
        self._hand_w = np.array([0.0, 1.0, g.hand_lambda])

    def set_task(self, name: str) -> None:
        """In a handover the receiving hand is the goal, not a person in the way: its row only
        caps the speed toward it."""
        self.receiving_hand = receiving_hand_id() if name == "handover" else None

    @property
    def receiving_index(self) -> int:
        """The receiving hand's capsule row among the people's (-1: no handover)."""
        return -1 if self.receiving_hand is None else human_index(self.receiving_hand)

    def compiled_tick(self, distance: DistanceModel):
        """On a compiled DistanceModel: the guard's whole filter in one kernel (`jssa.compiled.GuardTick`)."""
        return None if self.chain is None or distance.chain is None else compiled.GuardTick(self.chain, distance, self)

    def fixture_pairs(self, distance: DistanceModel, human_segments: np.ndarray, human_velocity: np.ndarray,
                      dq: np.ndarray, ddq: np.ndarray) -> list[CriticalPair]:
        """The fixture pairs of movable robot capsules that need a row, from the distances of the
        last `critical_pair` call: closer than `fixture_activation`, or whose fixture index may be
        non-negative: psi <= d_f - d + l1 V + l2 A with the bounds V, A of the arm's point speed
        and acceleration at joint velocity dq and acceleration ddq (`motion_bounds`)."""
        g = self.guard
        fixture = self._fixture_mask(distance)
        if not fixture.any():
            return []
        d = distance.distances()
        V, A, _ = self.motion_bounds(dq, ddq)
        keep = fixture & ((d < g.fixture_activation) | (g.fixture_d_min - d + g.fixture_lambda1 * V + g.fixture_lambda2 * A >= 0.0))
        return [distance.pair(k, human_segments, human_velocity) for k in np.flatnonzero(keep).tolist()]

    def _fixture_mask(self, distance: DistanceModel) -> np.ndarray:
        if self._fixtures is None or self._fixtures[0] is not distance:
            self._fixtures = (distance, ~distance.person_pair & distance.movable_pair)
        return self._fixtures[1]

    def motion_bounds(self, dq: np.ndarray, ddq: np.ndarray) -> tuple[float, float, float]:
        """Upper bounds of any capsule point's speed V (m/s), classic acceleration A (m/s^2) and
        jerk J (m/s^3, at any admissible joint jerk), from the joints' reach r (`RobotModel.reach`)
        and w = sum|dq| (the largest angular speed of a link): V = r'|dq|, A = r'|ddq| +
        2 w r'|dq|, J = r' jmax + 6 w r'|ddq| + 4 w^2 r'|dq| (the velocity-product terms of a
        chain bounded joint by joint, each counted twice over)."""
        r = self.robot.reach
        adq, addq = np.abs(dq), np.abs(ddq)
        w = float(adq.sum())
        rv, ra = float(r @ adq), float(r @ addq)
        return rv, ra + 2.0 * rv * w, self._reach_jerk + 6.0 * ra * w + 4.0 * rv * w * w

    def reach_limit(self, dq: np.ndarray, ddq: np.ndarray, human_velocity: np.ndarray) -> float:
        """The distance (m) beyond which no person pair can need a row this tick: beyond
        `activation`, and where even the fastest arm point and person cannot make phi, plus one
        tick's rise, reach zero. With the arm's bounds V, A, J (`motion_bounds`) plus the people's
        largest point speed in V, phi + rise <= d_min^2 - d^2 + lambda1 V + lambda2 A +
        tau (2 (d + 3) V + lambda1 A + lambda2 J) (the rise's d bounded by d + 3 m), negative for
        d > tau V + sqrt(tau^2 V^2 + C), C the terms without d."""
        p, tau = self.params, self.tau
        V, A, J = self.motion_bounds(dq, ddq)
        V += math.sqrt(float(np.vecdot(human_velocity, human_velocity).max()))
        C = p.d_min * p.d_min + p.lambda1 * V + p.lambda2 * A + tau * (6.0 * V + p.lambda1 * A + p.lambda2 * J)
        return max(self.guard.activation, tau * V + math.sqrt(tau * tau * V * V + C))

    def people_far(self, d0: float, dq: np.ndarray, ddq: np.ndarray, human_velocity: np.ndarray) -> bool:
        """Whether a capsule whose closest person is d0 (m) away can need no row (`reach_limit`)."""
        return d0 > self.reach_limit(dq, ddq, human_velocity)

    def fixture_row(self, q, dq, ddq, pair: CriticalPair) -> tuple[np.ndarray, float]:
        """The fixture's linear row: psi(x_{k+1}) <= its decay bound (`decay_bound`)."""
        g, tau = self.guard, self.tau
        pk, delta = self._kinematics(q, dq, ddq, pair)
        d, d_dot, d_ddot = distance_derivatives(delta, pair.radius_sum)
        Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, tau)
        bound = decay_bound(fixture_index(d, d_dot, d_ddot, g), tau, g.fixture_lambda1)
        return linear_row(Delta, self.BC @ pk.J, pair.radius_sum, self._fixture_w, g.fixture_d_min, bound)

    def apply(self, x: FilterInput) -> FilterOutput:
        """One tick from everything in `x` (`x.bounds` None: U computed here)."""
        return self(x.q, x.dq, x.ddq, x.u_nom, x.pair, x.distance, x.human_segments, x.human_velocity,
                    self.admissible(x.q, x.dq, x.ddq, x.bounds))

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, distance: DistanceModel, human_segments: np.ndarray,
                 human_velocity: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> FilterOutput:
        """One QP over the rows of `constraint_rows`. `pair`: the closest movable person pair
        (telemetry: its d, d-dot, d-ddot, phi). `active` when the rows changed the command (a clip
        to U alone is not a safety action). `bounds`: U, (lo, hi) of `admissible_jerk` at this
        state (rad/s^3)."""
        lo, hi = bounds
        u0 = np.minimum(np.maximum(u_nom, lo), hi)
        rows = self.constraint_rows(q, dq, ddq, pair, distance, human_segments, human_velocity)
        if rows is None:
            self.rows = 0
            return FilterOutput(u0, False, False, pair.distance, 0.0, 0.0, -math.inf, 0.0, 0.0)
        L, S, ds, out, speeds = rows
        self.rows = len(S)
        if not len(S) or np.all(L @ u0 >= S):
            return FilterOutput(u0, False, False, rel_velocity=speeds[0], rel_acceleration=speeds[1], **out)
        u, infeasible = self.multi_qp.solve(u_nom, L, S, ds, lo, hi)
        return FilterOutput(u, True, infeasible, rel_velocity=speeds[0], rel_acceleration=speeds[1], **out)

    def constraint_rows(self, q, dq, ddq, pair: CriticalPair, distance: DistanceModel, human_segments: np.ndarray,
                        human_velocity: np.ndarray):
        """The rows of every person pair that is near or may reach phi >= 0 this tick, the
        receiving hand's speed caps and the fixture rows (`fixture_pairs`), from the last
        `critical_pair` call of `distance`: (L, S, ds, telemetry, speeds) with L u >= S, ds the
        rows' distances (a fixture's + 100 m: the people give way last), the critical pair's d,
        d-dot, d-ddot and phi, and its |dv|, |da|; None when no capsule is near a person and no
        fixture pair needs a row."""
        fixtures = self.fixture_pairs(distance, human_segments, human_velocity, dq, ddq)
        capsule_distances, movable, human_radii = distance.capsule_person_distances(), distance.movable, distance.human_radii
        p, g, tau = self.params, self.guard, self.tau
        # the capsules some person may need a row with (every other one is far: `people_far`)
        limit = self.reach_limit(dq, ddq, human_velocity)
        near = [c for c, d_c in enumerate(capsule_distances.tolist()) if movable[c] and d_c <= limit]
        if not near and not fixtures:
            return None
        hand_row = self.receiving_index
        if self.chain is not None:   # the same rows and figures, compiled (jssa.compiled.guard_rows)
            critical = (self._capsule_row.get(pair.robot_link, -1),
                        human_index(pair.agent_id) if pair.agent_is_human else -1)
            rows, tel = compiled.guard_rows(self.chain, near, q, dq, ddq, human_segments, human_velocity, human_radii,
                                            p, g, hand_row, self.robot.limits.jerk, tau, critical)
            n = len(q)
            Ls, Ss, ds = ([rows[:, :n]], [rows[:, n]], [rows[:, n + 1]]) if len(rows) else ([], [], [])
            found, d_dot_c, d_ddot_c, phi_c, v_c, a_c = tel.tolist()
            out = dict(d=pair.distance, d_dot=d_dot_c, d_ddot=d_ddot_c, phi=phi_c if found else -math.inf)
            speeds = (v_c, a_c)
        else:
            pp = person_pairs(self.robot, near, q, dq, ddq, human_segments, human_velocity, human_radii, tau)
            _, d, d_dot, d_ddot = batch_derivatives(pp.delta, pp.radius_sum)
            phi = p.d_min * p.d_min - d * d - p.lambda1 * d_dot - p.lambda2 * d_ddot
            # how far phi can rise in one tick: tau |phi-dot|, with the point's jerk at most |J| jmax
            jerk_reach = np.abs(pp.BJ[:, 6:9]).sum(axis=1) @ self.robot.limits.jerk / tau
            slack = tau * (2.0 * np.abs(d * d_dot) + p.lambda1 * np.abs(d_ddot) + p.lambda2 * jerk_reach)
            hand = pp.human == hand_row
            keep = ((d < g.activation) | (phi >= -slack)) & ~hand
            Ls, Ss, ds = [], [], []
            if keep.any():
                L, S = jssa_rows(pp.take(keep), phi[keep], d[keep], d_dot[keep], p, tau)
                Ls.append(L), Ss.append(S), ds.append(d[keep])
            for i in np.flatnonzero(hand & (d < g.activation)).tolist():
                chi = approach_speed_index(d_dot[i], d_ddot[i], g)
                L, S = linear_row(pp.Delta[i], pp.BJ[i], pp.radius_sum[i], self._hand_w, -g.hand_speed,
                                  decay_bound(chi, tau, g.hand_lambda))
                Ls.append(L[None]), Ss.append([S]), ds.append([d[i]])
            # telemetry: the critical pair's own figures
            match = np.flatnonzero((self._capsule_index[pp.robot] == pair.robot_link)
                                   & (pp.human == (human_index(pair.agent_id) if pair.agent_is_human else -1)))
            c = int(match[0]) if match.size else None
            out = dict(d=pair.distance, d_dot=float(d_dot[c]) if c is not None else 0.0,
                       d_ddot=float(d_ddot[c]) if c is not None else 0.0,
                       phi=float(phi[c]) if c is not None else -math.inf)
            speeds = self._relative_speeds(pp.delta[c]) if c is not None else (0.0, 0.0)
        for f in fixtures:
            L, S = self.fixture_row(q, dq, ddq, f)
            Ls.append(L[None]), Ss.append([S]), ds.append([f.distance + 100.0])  # the people give way last
        n = len(q)
        if not Ls:
            return np.empty((0, n)), np.empty(0), np.empty(0), out, speeds
        return (np.vstack(Ls), np.concatenate([np.atleast_1d(np.asarray(x, dtype=float)) for x in Ss]),
                np.concatenate([np.atleast_1d(x) for x in ds]), out, speeds)


def receiving_hand_id() -> int:
    """Agent id of the hand a handover delivers to: the first person's right arm."""
    return human_agent_id(0, RIGHT_ARM)


# ---- every robot x person pair at once ------------------------------------------------------
@dataclass
class PersonPairs:
    """Every movable robot capsule x person capsule pair at x_k, batched over m pairs (m, ...):
    the capsules' indices, the closest points M and H on the two axes, the radius sum, the
    relative state delta = M - H (9) of (9) at x_k and Delta (11) at k+1 with zero jerk, and
    B^C J (9 x n), the map from the joint jerk to delta_{k+1}."""

    robot: np.ndarray       # (m,) robot capsule index
    human: np.ndarray       # (m,) row of the human capsule
    M: np.ndarray           # (m, 3)
    H: np.ndarray           # (m, 3)
    radius_sum: np.ndarray  # (m,)
    v_H: np.ndarray         # (m, 3)
    delta: np.ndarray       # (m, 9)
    Delta: np.ndarray       # (m, 9)
    BJ: np.ndarray          # (m, 9, n)

    def take(self, keep: np.ndarray) -> "PersonPairs":
        return PersonPairs(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))


def person_pairs(robot, capsules, q, dq, ddq, human_segments: np.ndarray, human_velocity: np.ndarray,
                 human_radii: np.ndarray, tau: float) -> PersonPairs:
    """Every pair of the robot capsules `capsules` (indices, or a bool mask) with every human
    capsule (the state of the last `robot.prepare`).

    The kinematics of a point of a rigid body (position, velocity, classic acceleration, Jacobian
    and jerk drift of (10)) are affine in the point, so those of the closest point M at s along a
    capsule's axis interpolate those of its two ends: two `point_kinematics` calls per capsule
    serve every pair. H's velocity interpolates its capsule's endpoint velocities likewise."""
    caps = np.flatnonzero(capsules) if np.asarray(capsules).dtype == bool else np.asarray(capsules, dtype=int)
    n = robot.nq
    if len(caps) == 0:
        z = np.zeros((0, 3))
        return PersonPairs(caps, caps, z, z, np.zeros(0), z, np.zeros((0, 9)), np.zeros((0, 9)), np.zeros((0, 9, n)))
    # per capsule end one row [p, v, a, drift, J (3 n)]: one interpolation serves them all
    K = np.array([[np.concatenate((k.p, k.v, k.a, k.drift, k.J.ravel()))
                   for k in (robot.point_kinematics(q, dq, ddq, robot.capsule_joint[c], e) for e in robot.capsule_in_joint[c])]
                  for c in caps.tolist()])                    # (c, 2, 12 + 3 n)
    nc, nh = len(caps), len(human_segments)
    s, t = segment_parameters(K[:, None, 0, 0:3], K[:, None, 1, 0:3], human_segments[None, :, 0], human_segments[None, :, 1])
    s, t = s.ravel()[:, None], t.ravel()[:, None]             # (m, 1), pair (i, j) at i * nh + j
    ci, hj = np.repeat(np.arange(nc), nh), np.tile(np.arange(nh), nc)
    Km = (1.0 - s) * K[ci, 0] + s * K[ci, 1]
    M, v_M, a_M, drift = Km[:, 0:3], Km[:, 3:6], Km[:, 6:9], Km[:, 9:12]
    J = Km[:, 12:].reshape(-1, 3, n)
    people = np.concatenate((human_segments, human_velocity), axis=2)   # (h, 2, 6): ends and their velocities
    Hm = (1.0 - t) * people[hj, 0] + t * people[hj, 1]
    H, v_H = Hm[:, 0:3], Hm[:, 3:6]
    dp, dv = M - H, v_M - v_H
    delta = np.concatenate([dp, dv, a_M], axis=1)
    # Delta (11): the relative state one constant-"jerk" step on, the drift in the jerk's place
    Delta = np.concatenate(step_joints(dp, dv, a_M, drift, tau), axis=1)
    t2, t3 = 0.5 * tau * tau, tau * tau * tau / 6.0
    BJ = np.concatenate([t3 * J, t2 * J, tau * J], axis=1)   # (m, 9, n): B^C J
    radius = np.array([robot.capsules[c].radius for c in caps.tolist()])[ci] + np.asarray(human_radii)[hj]
    return PersonPairs(caps[ci], hj, M, H, radius, v_H, delta, Delta, BJ)


def batch_derivatives(delta: np.ndarray, radius_sum: np.ndarray):
    """`distance_derivatives` of m relative states (m, 9): (rho, d, d-dot, d-ddot), each (m,)."""
    dp, dv, da = delta[:, 0:3], delta[:, 3:6], delta[:, 6:9]
    rho = np.maximum(np.sqrt(np.vecdot(dp, dp)), RHO_MIN)
    d_dot = np.vecdot(dp, dv) / rho
    d_ddot = (np.vecdot(dv, dv) + np.vecdot(dp, da) - d_dot * d_dot) / rho
    return rho, rho - radius_sum, d_dot, d_ddot


def batch_index_bound(phi, d, d_dot, delta, v_H, radius_sum, p: IndexParams, tau: float) -> np.ndarray:
    """`JSSAFilter.bound` (the switching rule of `index_bound`) for m pairs at once."""
    ref = phi
    if p.credit == "robot":  # phi after one tick of the person's motion, the arm held (index_after_human_step)
        moved = delta.copy()
        moved[:, 0:3] -= tau * v_H
        _, dh, dh_dot, dh_ddot = batch_derivatives(moved, radius_sum)
        ref = np.minimum(phi, p.d_min * p.d_min - dh * dh - p.lambda1 * dh_dot - p.lambda2 * dh_ddot)
    fall = np.maximum(p.eta * tau, p.kappa * tau * phi)
    if p.rate == "closing":  # fall by tau phi / t_close, t_close = (d - d_min) / -d-dot while d falls
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t_close = np.where(d <= p.d_min, 0.0, np.where(d_dot >= 0.0, np.inf, (d - p.d_min) / -d_dot))
            fall = np.maximum(fall, np.where(t_close <= tau, phi, phi * tau / t_close))
    return np.where(phi <= 0.0, 0.0, np.maximum(0.0, ref - fall))


def jssa_rows(pp: PersonPairs, phi: np.ndarray, d: np.ndarray, d_dot: np.ndarray, p: IndexParams,
              tau: float) -> tuple[np.ndarray, np.ndarray]:
    """The rows L u >= S of (13) with the switching bound for m pairs at once: `index_times_distance`
    and `linearized_constraint` vectorised (the same formulas, term by term)."""
    b = batch_index_bound(phi, d, d_dot, pp.delta, pp.v_H, pp.radius_sum, p, tau)
    D = pp.Delta
    dp, dv, da = D[:, 0:3], D[:, 3:6], D[:, 6:9]
    l1, l2 = p.lambda1, p.lambda2
    rho = np.maximum(np.sqrt(np.vecdot(dp, dp)), RHO_MIN)
    dd = rho - pp.radius_sum
    w = np.vecdot(dp, dv)
    w_rho2 = w / (rho * rho)
    margin = p.d_min * p.d_min - dd * dd
    value = margin * rho - l1 * w - l2 * (np.vecdot(dv, dv) + np.vecdot(dp, da) - w * w_rho2)
    dw = (2.0 * l2 * w_rho2 - l1)[:, None]
    cp = ((margin - 2.0 * dd * rho - 2.0 * l2 * w * w_rho2 / rho) / rho)[:, None]
    grad = np.concatenate([cp * dp + dw * dv - l2 * da, dw * dp - 2.0 * l2 * dv, -l2 * dp], axis=1)
    value = value - b * rho
    grad[:, 0:3] -= (b / rho)[:, None] * dp
    return -np.einsum("mi,min->mn", grad, pp.BJ), value
