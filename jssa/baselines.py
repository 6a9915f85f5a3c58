"""The baselines a user would pick instead of JSSA, behind the same `SafetyFilter` interface
(by name in `jssa.filters`).

`ssm`: ISO/TS 15066 speed and separation monitoring, what industrial cells do today. The
protective separation distance of the standard,

    S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r,

is computed every tick with the arm's own stopping time T_s and stopping distance S_s from its
current state under the jerk and acceleration bounds. When the separation falls below it the arm
brakes with bounded jerk to rest (a protective stop, counted as one trigger); it resumes (the
controller replans the task) once the separation is clear again, with a hysteresis.

`cbf`: a discrete control barrier function filter on JSSA's own index (6),
phi(x_{k+1}) <= (1 - gamma) phi(x_k), i.e. h_{k+1} >= (1 - gamma) h_k for h = -phi, linearised
and solved exactly as JSSA's constraint (13)-(14) on every tick (no switching rule).

Stopping distance (the choice). Per joint, the brake that `ssm` commands is the time-optimal
bounded-jerk brake (`brake_jerk`: jerk toward -a_max, hold, jerk back to zero acceleration as the
speed runs out, landing exactly at rest on a tick). Its travel is bounded by
`jssa.braking.stopping_distance` (rad), taken in both directions since a joint that is already
reversing its acceleration overshoots backwards. The robot point's stopping distance is then
S_s = sum_j |J_j| s_j with J_j the j-th column of that point's Jacobian: to first order in the
joint travel an upper bound of how far the point moves during the stop (the Jacobian is frozen
at x_k; the stops are short). The bound is pessimistic, by about 40 % for joint 1 braking from
1 rad/s (stopping_distance counts the full speed while the acceleration ramps down). T_s is the longest joint's time-optimal stopping time plus
three ticks for the discrete landing. Closed forms in plain floats: no simulation, no allocation
beyond a few small arrays. Only the robot point of the watched pair is considered, like every
filter here: a faster point of the arm that is not the closest one is not monitored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .braking import brake_jerk, brake_time, joint_stop_reach
from .geometry import CriticalPair
from .robot import RobotModel
from .safety import (
    FilterInput, FilterOutput, IndexParams, InvalidParameter, JSSAFilter, SafetyFilter, distance_derivatives,
)


def _check(name: str, value: float, unit: str, low: float = 0.0, high: float = math.inf,
           low_open: bool = False) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and (value > low if low_open else value >= low) \
        and value <= high
    if not ok:
        rng = f"{'(' if low_open else '['}{low:g}, {high:g}{']' if math.isfinite(high) else ')'}"
        raise InvalidParameter(f"{name} = {value!r} must be a finite number in {rng} ({unit})")


# ---- ISO/TS 15066 speed and separation monitoring -----------------------------------------------
def protective_separation_distance(v_h: float, v_r: float, T_r: float, T_s: float, S_s: float,
                                   C: float, Z_d: float, Z_r: float) -> float:
    """ISO/TS 15066 protective separation distance (m):

        S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r

    v_h the person's speed toward the robot (m/s), v_r the robot's speed toward the person (m/s),
    T_r the reaction time and T_s the stopping time (s), S_s the robot's stopping distance, C the
    intrusion distance, Z_d and Z_r the sensing and robot position uncertainties (m)."""
    return v_h * (T_r + T_s) + v_r * T_r + S_s + C + Z_d + Z_r


@dataclass(frozen=True)
class SSMParams:
    """Parameters of speed and separation monitoring (defaults: the worked example of
    ../shared/reference/facts.md, section 5, and ISO 13855's walking speed).

    v_h (m/s) the person's approach speed (1.6 walking, 2.0 reaching); T_r (s) the reaction time;
    C (m) the intrusion distance; Z_d, Z_r (m) the sensing and robot position uncertainties;
    hysteresis (m): how much clearer than the protective distance the separation must be before
    the arm resumes; static_obstacles: also monitor a static obstacle when it is the critical
    pair, with the terms that hold for a fixed, known object (v_h = C = Z_d = 0). Off by default,
    as in a cell, where SSM watches people and the program's paths are checked against the
    fixtures: on, an arm that must work close to a table is stopped short of it on every approach.
    """

    v_h: float = 1.6
    T_r: float = 0.15
    C: float = 0.20
    Z_d: float = 0.04
    Z_r: float = 0.001
    hysteresis: float = 0.05
    static_obstacles: bool = False

    def __post_init__(self) -> None:
        _check("v_h", self.v_h, "m/s", high=10.0)
        _check("T_r", self.T_r, "s", high=10.0)
        _check("C", self.C, "m", high=10.0)
        _check("Z_d", self.Z_d, "m", high=10.0)
        _check("Z_r", self.Z_r, "m", high=10.0)
        _check("hysteresis", self.hysteresis, "m", high=10.0)
        if not isinstance(self.static_obstacles, bool):
            raise InvalidParameter(f"static_obstacles = {self.static_obstacles!r} must be true or false")


class SSMFilter(SafetyFilter):
    """ISO/TS 15066 speed and separation monitoring with a bounded-jerk protective stop.

    Every tick: the arm's stopping time T_s and the robot point's stopping distance S_s from the
    current state (module docstring), the robot's speed toward the person v_r (the robot point's
    velocity along M -> H, not below zero) and S_p. The separation is the pair's surface
    distance d beyond the margin d_min of IndexParams, so the stop is meant to leave d >= d_min
    like the other filters; phi = S_p - (d - d_min) (> 0: too close).

    The pair watched is the critical pair when it is a person. When a static obstacle is closer,
    it is the closest person among the other pairs `apply` takes (`candidate_pairs`: the pairs
    within the controller's activation distance, 0.5 m by default); a person beyond that and behind a
    closer fixture is not seen. The fixture itself is passed (the nominal, no stop), or monitored
    too with v_h = C = Z_d = 0 (SSMParams.static_obstacles).

    phi > 0 engages the protective stop: the nominal is replaced by `brake_jerk` (clipped to U)
    until the separation is clear again, d - d_min > max(S_p, S_p at the trigger) + hysteresis.
    Requiring the S_p the arm had when it triggered keeps an arm that is resumed at speed from
    being stopped again at once. With no person in sight the stop ends. `active` is True for the
    whole protective stop (the nominal is discarded, even on the ticks where the brake's jerk
    happens to equal it, both zero at rest), and when clear whenever U clipped the nominal; each
    stop is then one trigger of the controller, and its end makes the controller replan the task
    ("resumes when clear"). The reported d, d_dot, d_ddot are the critical pair's, phi the
    watched pair's. The filter keeps its latch between ticks; `reset()` clears it.
    """

    name = "ssm"
    needs_bounds = True

    def __init__(self, robot: RobotModel, params: IndexParams, tau: float, ssm: SSMParams | None = None):
        super().__init__(robot, params, tau)
        self.ssm = ssm or SSMParams()
        self._u = np.empty(robot.nq)
        self.reset()

    def reset(self) -> None:
        self.stopping = False
        self.trigger_human = False
        self.trigger_sp = 0.0
        self.last_sp = 0.0
        self.last_ts = 0.0
        self.last_ss = 0.0
        self.watched: CriticalPair | None = None

    def stopping_time_and_distance(self, dq: np.ndarray, ddq: np.ndarray, J: np.ndarray) -> tuple[float, float]:
        """(T_s (s), S_s (m)) of the bounded-jerk brake from (dq, ddq), for a point with
        Jacobian J (3 x n)."""
        lim = self.robot.limits
        T_s = float(np.max(brake_time(dq, ddq, lim.acceleration, lim.jerk))) + 3.0 * self.tau
        reach = joint_stop_reach(dq, ddq, lim.acceleration, lim.jerk)
        gain = np.sqrt(np.einsum("ij,ij->j", J, J))
        return T_s, float(gain @ reach)

    def protective_distance(self, v_r: float, T_s: float, S_s: float, human: bool = True) -> float:
        """S_p (m) with this filter's parameters."""
        s = self.ssm
        if human:
            return protective_separation_distance(s.v_h, v_r, s.T_r, T_s, S_s, s.C, s.Z_d, s.Z_r)
        return protective_separation_distance(0.0, v_r, s.T_r, T_s, S_s, 0.0, 0.0, s.Z_r)

    def _separation(self, q, dq, ddq, pair: CriticalPair, pk=None) -> tuple[float, float, float, float]:
        """(phi, S_p, T_s, S_s) of one pair at x_k (pk: its robot point's kinematics, if known);
        S_p = 0 for a static pair that is not monitored."""
        human = pair.agent_is_human
        if not (human or self.ssm.static_obstacles):
            return self.params.d_min - pair.distance, 0.0, 0.0, 0.0
        if pk is None:
            pk = self._point(q, dq, ddq, pair.joint_id, pair.point_in_joint)
        T_s, S_s = self.stopping_time_and_distance(dq, ddq, pk.J)
        px, py, pz = (pair.agent_point - pk.p).tolist()     # M -> H
        rho = math.sqrt(px * px + py * py + pz * pz)
        vx, vy, vz = pk.v.tolist()
        v_r = max(0.0, (vx * px + vy * py + vz * pz) / rho) if rho > 1e-9 else math.sqrt(vx * vx + vy * vy + vz * vz)
        S_p = self.protective_distance(v_r, T_s, S_s, human)
        return S_p - (pair.distance - self.params.d_min), S_p, T_s, S_s

    def apply(self, x: FilterInput) -> FilterOutput:
        """One tick with the other pairs within `x.activation` (`candidate_pairs`) as `others`."""
        others = self.candidate_pairs(x.distance, x.human_segments, x.human_velocity, x.activation)
        return self(x.q, x.dq, x.ddq, x.u_nom, x.pair, others, bounds=x.bounds)

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, others: list[CriticalPair] = (),
                 bounds=None) -> FilterOutput:
        """`bounds`: U as (lo, hi), or None (computed here)."""
        s, lim, tau = self.ssm, self.robot.limits, self.tau
        pk, delta = self._kinematics(q, dq, ddq, pair)
        _, d_dot, d_ddot = distance_derivatives(delta, pair.radius_sum)
        # the pair SSM watches: the closest person among the pairs it is given (a person behind a
        # closer fixture is in `others` when within the controller's activation distance)
        watched = pair
        if not pair.agent_is_human:
            people = [o for o in others if o.agent_is_human]
            if people:
                watched = min(people, key=lambda o: o.distance)
        human = watched.agent_is_human
        phi, S_p, T_s, S_s = self._separation(q, dq, ddq, watched, pk if watched is pair else None)
        if watched is not pair and s.static_obstacles:  # the fixture too: the tighter of the two
            phi2, *rest = self._separation(q, dq, ddq, pair, pk)
            if phi2 > phi:
                watched, human, phi, (S_p, T_s, S_s) = pair, False, phi2, rest
        sep = watched.distance - self.params.d_min
        self.last_sp, self.last_ts, self.last_ss = S_p, T_s, S_s
        self.watched = watched
        if not (human or s.static_obstacles):
            self.stopping = False          # no person in sight: nothing to monitor
        elif self.stopping:
            ref = max(S_p, self.trigger_sp) if human and self.trigger_human else S_p
            if sep > ref + s.hysteresis:
                self.stopping = False
        elif phi > 0.0:
            self.stopping, self.trigger_human, self.trigger_sp = True, human, S_p
        lo, hi = self.admissible(q, dq, ddq, bounds)
        if self.stopping:
            u = np.clip(brake_jerk(dq, ddq, lim.acceleration, lim.jerk, tau, self._u), lo, hi)
            active = True
        else:
            u = np.clip(u_nom, lo, hi)
            active = bool(np.any(u != u_nom))
        return FilterOutput(u, active, False, pair.distance, d_dot, d_ddot, phi,
                            float(np.linalg.norm(delta[3:6])), float(np.linalg.norm(delta[6:9])))


# ---- discrete control barrier function ----------------------------------------------------------
@dataclass(frozen=True)
class CBFParams:
    """gamma in (0, 1]: the fraction of the barrier h = -phi that one tick may use up,
    h_{k+1} >= (1 - gamma) h_k (gamma = 1: only h_{k+1} >= 0, JSSA's constraint inside the safe
    set; small gamma: the arm slows its approach to the boundary earlier)."""

    gamma: float = 0.1

    def __post_init__(self) -> None:
        g = self.gamma
        if not (isinstance(g, (int, float)) and math.isfinite(g) and 0.0 < g <= 1.0):
            raise InvalidParameter(f"gamma = {g!r} must be in (0, 1]: the barrier's decay per tick, "
                                   "h_(k+1) >= (1 - gamma) h_k")


class CBFFilter(JSSAFilter):
    """Discrete CBF on the index (6): phi(x_{k+1}) <= (1 - gamma) phi(x_k), every tick.

    The constraint is linearised in the jerk exactly as JSSA's (prediction (11), constraint (13)
    with the bound b = (1 - gamma) phi_k, negative inside the safe set) and solved by the same
    SafeControlQP with the same relaxed fallback when no u in U meets it. `active`: the nominal
    was modified (by the QP or by the clip to U)."""

    name = "cbf"

    def __init__(self, robot: RobotModel, params: IndexParams, tau: float, cbf: CBFParams | None = None):
        super().__init__(robot, params, tau)
        self.cbf = cbf or CBFParams()

    def use_compiled(self, chain) -> None:
        """As JSSA's, the row compiled with the barrier's bound (`jssa.compiled.CompiledRow`)."""
        super().use_compiled(chain)
        if chain is not None:
            from .compiled import CompiledRow

            self._row = CompiledRow(chain, self.params, self.tau, barrier=self.cbf.gamma)

    def bound(self, phi: float, d: float, d_dot: float, delta: np.ndarray, pair: CriticalPair) -> float:
        """The barrier rule: phi(x_{k+1}) <= (1 - gamma) phi(x_k), every tick, either sign."""
        return (1.0 - self.cbf.gamma) * phi
