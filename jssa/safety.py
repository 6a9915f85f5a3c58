"""Safety index and safe control: the jerk-based safe set algorithm (paper Sec. III), the
original SSA, and the interface every safety filter has (`FilterInput` -> `SafetyFilter.apply`
-> `FilterOutput`). The filters by name, the baselines among them, are in `jssa.filters`.

Notation. M (robot) and H (agent) are the critical pair of points. They sit on the two capsule
axes (on the surface for a box), so rho = |p_M - p_H| is the centre-line distance and
d = rho - r is the surface distance, r the sum of the radii. Translation does not change r, so
d-dot = rho-dot and d-ddot = rho-ddot: with r = 0 everything below is the paper's formula, and
the 1/d of eq. (12) becomes 1/rho, which stays finite when the surfaces touch.

The relative state is delta = M - H = [dp; dv; da] in R^9 (eq. 9).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import piqp

from .dynamics import cartesian_transition
from .geometry import CriticalPair, DistanceModel
from .joint_limits import JointLimitIndex, joint_limit_jerk_bounds
from .robot import Limits, PointKinematics, RobotModel

RHO_MIN = 1e-6
"""Smallest centre-line distance used in a division (m); below it the direction is undefined."""


class InvalidParameter(ValueError):
    """A safety parameter that the theory does not allow, with the reason."""


def check_lambdas(lambda1: float, lambda2: float) -> None:
    """The roots of 1 + lambda1 s + lambda2 s^2 must be negative real (Sec. III-A, the condition
    for the forward invariance of X_S*(phi)). Raises InvalidParameter saying why not."""
    poly = f"1 + {lambda1:g} s + {lambda2:g} s^2"
    if not (math.isfinite(lambda1) and math.isfinite(lambda2)):
        raise InvalidParameter(f"lambda1 and lambda2 must be finite numbers, got {lambda1!r}, {lambda2!r}")
    if lambda2 < 0:
        raise InvalidParameter(f"lambda2 = {lambda2:g} < 0: {poly} has a positive real root")
    if lambda2 == 0:
        if lambda1 <= 0:
            raise InvalidParameter(f"lambda1 = {lambda1:g} <= 0: {poly} has no negative root")
        return
    if lambda1 <= 0:
        raise InvalidParameter(f"lambda1 = {lambda1:g} <= 0: the roots of {poly} do not both lie in s < 0")
    disc = lambda1 * lambda1 - 4.0 * lambda2
    if disc < 0:
        re, im = -lambda1 / (2 * lambda2), math.sqrt(-disc) / (2 * lambda2)
        raise InvalidParameter(
            f"lambda2 = {lambda2:g} > lambda1^2 / 4 = {lambda1 * lambda1 / 4:g}: the roots of {poly} are "
            f"complex ({re:.3g} +- {im:.3g}i), not negative real"
        )


ALGORITHMS = ("jssa", "ssa", "none", "ssm", "cbf")
"""The safety filters by name: the paper's JSSA and SSA, no filter, and the baselines SSM and CBF
(`jssa.filters.FILTERS` maps each to its class)."""
BOUND_CREDITS = ("robot", "all")
"""What may count toward the fall of a positive index (`index_bound`): only the arm's own share
(`robot`, the default) or any change, the person's motion included (`all`, the paper's rule)."""
BOUND_RATES = ("closing", "fixed")
"""How fast a positive index must fall (`index_bound`): at least eta and kappa phi per second and
fast enough to reach phi <= 0 before d reaches d_min at its present closing speed (`closing`, the
default), or by eta and kappa alone (`fixed`, the paper's rule)."""


@dataclass(frozen=True)
class IndexParams:
    """Parameters of the safety index (6) and of the switching rule.

    d_min (m) safety margin; lambda1 (s), lambda2 (s^2) the index's coefficients; eta (1/s, in
    units of phi) and kappa (1/s) the absolute and relative rates at which phi must fall while it
    is positive; `credit` and `rate` the form of that rule (see `index_bound`).
    ``IndexParams(credit="all", rate="fixed")`` is the paper's rule.
    """

    d_min: float = 0.05
    lambda1: float = 3.0
    lambda2: float = 1.0
    eta: float = 0.5
    kappa: float = 0.0
    credit: str = "robot"
    rate: str = "closing"

    def __post_init__(self) -> None:
        if self.credit not in BOUND_CREDITS:
            raise InvalidParameter(f"credit = {self.credit!r}: choose one of {', '.join(BOUND_CREDITS)}")
        if self.rate not in BOUND_RATES:
            raise InvalidParameter(f"rate = {self.rate!r}: choose one of {', '.join(BOUND_RATES)}")
        if not (math.isfinite(self.d_min) and self.d_min >= 0):
            raise InvalidParameter(f"d_min = {self.d_min!r} must be a finite distance >= 0 (m)")
        if not (math.isfinite(self.eta) and self.eta >= 0):
            raise InvalidParameter(f"eta = {self.eta!r} must be finite and >= 0")
        if not (math.isfinite(self.kappa) and 0 <= self.kappa <= 100):
            raise InvalidParameter(f"kappa = {self.kappa!r} must be in [0, 100] (1/s)")
        check_lambdas(self.lambda1, self.lambda2)


# ---- the index --------------------------------------------------------------------------------
def safety_index(d: float, d_dot: float, d_ddot: float, p: IndexParams) -> float:
    """Safety index (6): phi = d_min^2 - d^2 - lambda1 d-dot - lambda2 d-ddot (m^2), from the
    distance d (m), its rate d-dot (m/s) and its second derivative d-ddot (m/s^2)."""
    return p.d_min * p.d_min - d * d - p.lambda1 * d_dot - p.lambda2 * d_ddot


def distance_derivatives(delta: np.ndarray, radius_sum: float) -> tuple[float, float, float]:
    """Distance and its derivatives from the relative state (12):

        rho^2 = dp'dp (U1),   rho-dot = dp'dv / rho (U2),
        rho-ddot = (dv'dv + dp'da - rho-dot^2) / rho (U3, U4).

    Returns (d, d-dot, d-ddot) with d = rho - radius_sum (m, m/s, m/s^2).
    """
    px, py, pz, vx, vy, vz, ax, ay, az = delta.tolist()  # floats: far cheaper than 3-vector numpy
    rho = max(math.sqrt(px * px + py * py + pz * pz), RHO_MIN)
    d_dot = (px * vx + py * vy + pz * vz) / rho
    d_ddot = (vx * vx + vy * vy + vz * vz + px * ax + py * ay + pz * az - d_dot * d_dot) / rho
    return rho - radius_sum, d_dot, d_ddot


def index_times_distance(delta: np.ndarray, p: IndexParams, radius_sum: float) -> tuple[float, np.ndarray]:
    """phi * rho as in (13), and its exact gradient with respect to delta (9,).

    With w = dp'dv, v2 = dv'dv, pa = dp'da and d = rho - r:
        phi rho = (d_min^2 - d^2) rho - lambda1 w - lambda2 (v2 + pa - w^2 / rho^2).
    The paper's L writes this gradient as 2 (lambda1 U2 + lambda2 U3 + lambda2 U4)' delta, which
    treats U2 and U4 as symmetric and drops the rho terms; here every term is differentiated:
        d/d dp = (d_min^2 - d^2 - 2 d rho - 2 lambda2 w^2 / rho^3) dp / rho
                 + (2 lambda2 w / rho^2 - lambda1) dv - lambda2 da
        d/d dv = (2 lambda2 w / rho^2 - lambda1) dp - 2 lambda2 dv
        d/d da = -lambda2 dp
    """
    px, py, pz, vx, vy, vz, ax, ay, az = delta.tolist()
    l1, l2 = p.lambda1, p.lambda2
    rho = max(math.sqrt(px * px + py * py + pz * pz), RHO_MIN)
    d = rho - radius_sum
    w = px * vx + py * vy + pz * vz
    w_rho2 = w / (rho * rho)
    margin = p.d_min * p.d_min - d * d
    value = margin * rho - l1 * w - l2 * (vx * vx + vy * vy + vz * vz + px * ax + py * ay + pz * az - w * w_rho2)
    dw = 2.0 * l2 * w_rho2 - l1
    cp = (margin - 2.0 * d * rho - 2.0 * l2 * w * w_rho2 / rho) / rho
    grad = np.array([
        cp * px + dw * vx - l2 * ax, cp * py + dw * vy - l2 * ay, cp * pz + dw * vz - l2 * az,
        dw * px - 2.0 * l2 * vx, dw * py - 2.0 * l2 * vy, dw * pz - 2.0 * l2 * vz,
        -l2 * px, -l2 * py, -l2 * pz,
    ])
    return value, grad


def index_bound(phi: float, p: IndexParams, tau: float, phi_human: float | None = None,
                t_close: float = math.inf) -> float:
    """The bound b that phi(x_{k+1}) <= b enforces (outside the safe set the strict
    phi(x_{k+1}) <= 0 cannot be met in one tick with bounded jerk: the index must fall instead).

    Inside the safe set (phi_k <= 0) it is the paper's phi(x_{k+1}) <= 0. Outside it, where one
    bounded-jerk tick cannot reach phi <= 0, the index must fall:

        b = max(0, ref - fall),   fall = max(eta tau, kappa tau phi_k, tau phi_k / t_close).

    The paper's rule (`credit="all"`, `rate="fixed"`) is ref = phi_k, fall = max(eta tau,
    kappa tau phi_k). Its weakness: a small fixed fall is met by the geometry alone (d-ddot grows
    while the person closes in, phi falls several times faster than asked) while the arm does
    nothing and d keeps falling. Two remedies, each optional:

    - `phi_human` (credit = robot): phi after one tick of the person's constant-velocity motion
      with the arm's relative state held (`index_after_human_step`). With ref = min(phi_k,
      phi_human) the arm's own share of the change, phi(x_{k+1}) - phi_human, must be <= -fall:
      a person whose motion lowers phi is not credited, one whose motion raises it is still
      charged.
    - `t_close` (rate = closing): the time d takes to reach d_min at its present speed
      (`closing_time`). Falling by tau phi_k / t_close per tick takes phi to 0 by the time d
      would reach d_min, whatever the units of phi; t_close <= tau asks for b = 0 at once. A slow
      approach (a handover's last centimetres, t_close of seconds) asks for little more than eta.
    """
    if phi <= 0.0:
        return 0.0
    ref = phi if phi_human is None else min(phi, phi_human)
    fall = max(p.eta * tau, p.kappa * tau * phi)
    if t_close < math.inf:
        fall = max(fall, phi if t_close <= tau else phi * tau / t_close)
    return max(0.0, ref - fall)


def closing_time(d: float, d_dot: float, d_min: float) -> float:
    """How long (s) the distance takes to fall from d to d_min at its present speed d_dot:
    infinite while it does not fall, zero once d <= d_min."""
    if d <= d_min:
        return 0.0
    if d_dot >= 0.0:
        return math.inf
    return (d - d_min) / -d_dot


def index_after_human_step(delta: np.ndarray, agent_velocity: np.ndarray, p: IndexParams, radius_sum: float,
                           tau: float) -> float:
    """phi at the relative state delta (9,) with the person moved one tick along the
    constant-velocity model (4) and the robot's state held (its position, velocity and
    acceleration at k): the index that the person's motion alone would leave."""
    moved = delta.copy()
    moved[0:3] -= tau * agent_velocity
    return safety_index(*distance_derivatives(moved, radius_sum), p)


def predicted_relative_state(
    p_M: np.ndarray, v_M: np.ndarray, a_M: np.ndarray, drift: np.ndarray,
    p_H: np.ndarray, v_H: np.ndarray, tau: float,
) -> np.ndarray:
    """Delta of (11): the relative state at k+1 with zero joint jerk,

        Delta = A^C M_k + B^C (J-ddot theta-dot + 2 J-dot theta-ddot) - H_{k+1},

    M_k = [p_M; v_M; a_M] the robot point's state, `drift` = J-ddot theta-dot + 2 J-dot
    theta-ddot its Cartesian jerk at zero joint jerk, and H_{k+1} = [p_H + tau v_H; v_H; 0] from
    the constant-velocity model (4). Then delta_{k+1} = Delta + B^C J u. (The compiled step
    writes the same per axis, in floats: `jssa.compiled`.)
    """
    A, B = _transition(tau)
    M_k = np.concatenate((p_M, v_M, a_M))
    H_next = np.concatenate((p_H + tau * v_H, v_H, np.zeros(3)))
    return A @ M_k + B @ drift - H_next


@functools.lru_cache(maxsize=8)
def _transition(tau: float) -> tuple[np.ndarray, np.ndarray]:
    """A^C(tau), B^C(tau) of `cartesian_transition`, built once per tau."""
    return cartesian_transition(tau)


def linearized_constraint(
    Delta: np.ndarray, BJ: np.ndarray, p: IndexParams, radius_sum: float, bound: float = 0.0
) -> tuple[np.ndarray, float]:
    """S and L of (13): (phi - bound) * rho at delta = Delta + BJ u, to first order in u,

        (phi - b) rho ~= S - L u,   S = (phi - b) rho at Delta,   L = -grad' BJ,

    so the constraint phi(x_{k+1}) <= b reads L u >= S. BJ (9 x n) maps the control to delta
    (B^C J for the jerk). Multiplying by rho (> 0) keeps the bound: phi rho is compared with
    b rho, not with phi_k rho_k (rho falls as the person closes in, so phi rho can fall while
    phi does not, and the filter would let go too early). Delta: [p (m); v (m/s); a (m/s^2)];
    radius_sum (m); bound (m^2). Returns (L (n,), S): L in m^3 per (rad/s^3), S in m^3.
    """
    value, grad = index_times_distance(Delta, p, radius_sum)
    if bound != 0.0:
        dp = Delta[0:3]
        rho = max(math.sqrt(float(dp @ dp)), RHO_MIN)
        value -= bound * rho
        grad[0:3] -= (bound / rho) * dp
    return -(grad @ BJ), value


_JOINT_INDEX: dict[int, tuple[Limits, JointLimitIndex]] = {}


def joint_limit_index(limits: Limits) -> JointLimitIndex:
    """The joint-limit indices of `limits` (`JointLimitIndex.from_limits`), computed once per
    Limits object."""
    entry = _JOINT_INDEX.get(id(limits))
    if entry is None or entry[0] is not limits:
        entry = _JOINT_INDEX[id(limits)] = (limits, JointLimitIndex.from_limits(limits))
    return entry[1]


def admissible_jerk(ddq: np.ndarray, limits: Limits, tau: float, q: np.ndarray | None = None,
                    dq: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """U: the jerk box intersected with the jerks that keep the next joint acceleration within
    its limit, |ddq + tau u| <= a_max, and (given q and dq) with the jerks that hold the
    joint-limit indices of the form (6) (`jssa.joint_limits`: each joint's range and speed).
    The paper's U has no state limits; without them a cornered arm is driven through its joint
    stops. Where an index asks for more than the acceleration box allows, the box wins.
    Returns (lo, hi) (rad/s^3), lo <= hi always."""
    jmax, amax = limits.jerk, limits.acceleration
    hi = np.minimum(jmax, np.maximum((amax - ddq) / tau, -jmax))
    lo = np.maximum(-jmax, np.minimum((-amax - ddq) / tau, hi))
    if q is None:
        return lo, hi
    state_lo, state_hi = joint_limit_jerk_bounds(q, dq, ddq, limits, tau, joint_limit_index(limits))
    hi = np.maximum(np.minimum(hi, state_hi), lo)
    lo = np.minimum(np.maximum(lo, state_lo), hi)
    return lo, hi


# ---- the safe control (14) ------------------------------------------------------------------
def one_row_qp(h: np.ndarray, x_nom: np.ndarray, g: np.ndarray, s: float, xl: np.ndarray,
               xu: np.ndarray) -> np.ndarray:
    """min sum_i h_i (x_i - x_nom_i)^2 / 2  s.t.  g' x >= s,  xl <= x <= xu (h > 0), exactly, for
    a row that some x in the box meets. Its KKT conditions give x(lam) = clip(x_nom + lam g / h,
    xl, xu) with the row's multiplier lam >= 0, and f(lam) = g' x(lam) rises with lam, piecewise
    linearly: variable i moves, adding g_i^2 / h_i to the slope, from the lam where it leaves the
    bound behind it to the lam where it reaches the one ahead. lam = 0 if the clipped nominal
    meets the row, else the lam where f(lam) = s, found by walking those kinks. xu may be inf
    (a slack). (A few floats: plain Python beats numpy's dispatch here.)"""
    x = np.minimum(np.maximum(x_nom, xl), xu)
    f = float(g @ x)
    if f >= s:
        return x
    slope, kinks = 0.0, []
    for gi, hi, xi, lo_i, up_i in zip(g.tolist(), h.tolist(), x_nom.tolist(), xl.tolist(), xu.tolist()):
        if gi == 0.0:
            continue
        behind, ahead = (lo_i, up_i) if gi > 0.0 else (up_i, lo_i)
        start, stop = (behind - xi) * hi / gi, (ahead - xi) * hi / gi   # start <= stop
        if stop <= 0.0:
            continue                  # at the bound ahead already: it stays there
        w = gi * gi / hi
        if start <= 0.0:
            slope += w
        else:
            kinks.append((start, w))
        if stop < math.inf:
            kinks.append((stop, -w))
    kinks.sort()
    lam = 0.0
    for at, dw in kinks:
        if slope > 0.0 and f + slope * (at - lam) >= s:
            break
        f += slope * (at - lam)
        lam, slope = at, slope + dw
    if slope <= 0.0:   # (round-off at the best corner)
        return np.where(g > 0.0, xu, np.where(g < 0.0, xl, x))
    lam += (s - f) / slope
    return np.minimum(np.maximum(x_nom + lam * g / h, xl), xu)


class SafeControlQP:
    """Safe control (14): min (u - u_nom)' V (u - u_nom) s.t. L u >= S, lo <= u <= hi: exactly
    (`one_row_qp`) when V is diagonal (the default, V = I), else with piqp.

    The variables are scaled by `scale` (the jerk bound), x = u / scale, so the box is about
    [-1, 1] and the cost is normalised to a mean diagonal of one. When no u in the box meets the
    constraint, the relaxed problem adds a slack s >= 0 in the units of S (phi * rho),
    L u + s >= S, with cost `slack_weight` s^2: the jerk in U that buys the most index for the
    deviation it costs. A pair whose index the arm can barely change (a small L: the closest point
    near a fixed joint, say) then moves the arm little instead of throwing every joint to its
    bound. `infeasible` tells which problem was solved.
    """

    def __init__(self, n: int, scale: np.ndarray, V: np.ndarray | None = None, slack_weight: float = 1e4):
        self.n = n
        self.scale = np.asarray(scale, dtype=float)
        V = np.eye(n) if V is None else np.asarray(V, dtype=float)
        if V.shape != (n, n) or not np.all(np.linalg.eigvalsh(0.5 * (V + V.T)) > 0):
            raise InvalidParameter(f"V must be a positive definite {n}x{n} matrix")
        D = np.diag(self.scale)
        P = D @ V @ D
        self.P = np.asfortranarray(2.0 * P / np.mean(np.diag(P)))
        self.slack_weight = float(slack_weight)
        # V diagonal (the default, V = I): both problems solved exactly (`one_row_qp`), else piqp
        self.h = np.diagonal(self.P).copy() if np.count_nonzero(self.P - np.diag(np.diagonal(self.P))) == 0 else None
        self._kernel = None
        if self.h is None:
            self._setup_piqp(n)

    def _setup_piqp(self, n: int) -> None:
        """piqp's two problems, for a non-diagonal V: the row (unit normal) and the relaxed one."""
        self._G = np.zeros((1, n), order="F")
        self._h = np.zeros(1)
        inf = np.array([np.inf])
        self.qp = piqp.DenseSolver()
        self.qp.settings.verbose = False
        self.qp.setup(self.P, np.zeros(n), None, None, self._G, self._h, inf, -np.ones(n), np.ones(n))
        Pr = np.zeros((n + 1, n + 1))
        Pr[:n, :n] = self.P
        Pr[n, n] = 2.0 * self.slack_weight
        self._Gr = np.zeros((1, n + 1), order="F")
        self._Gr[0, n] = 1.0
        self.relaxed = piqp.DenseSolver()
        self.relaxed.settings.verbose = False
        self.relaxed.setup(np.asfortranarray(Pr), np.zeros(n + 1), None, None, self._Gr, self._h, inf,
                           np.r_[-np.ones(n), 0.0], np.r_[np.ones(n), np.inf])

    def use_compiled(self, on: bool) -> None:
        """Solve with the compiled kernel (`jssa.compiled_qp.CompiledSafeControlQP`, the same
        exact solve) when V is diagonal; off: this class's own Python (the reference)."""
        self._kernel = None
        if on and self.h is not None:
            from .compiled_qp import CompiledSafeControlQP

            self._kernel = CompiledSafeControlQP(self)

    def solve(self, u_nom, L, S, lo, hi) -> tuple[np.ndarray, bool]:
        """Returns (u, infeasible). u always lies in [lo, hi]."""
        if self._kernel is not None:
            return self._kernel.solve(u_nom, L, S, lo, hi)
        sc = self.scale
        x_nom, xl, xu = u_nom / sc, lo / sc, hi / sc
        Lx = L * sc
        # the most L x reaches in the box: each variable at the bound its coefficient favours
        best = sum(l * (h if l > 0 else w) for l, w, h in zip(Lx.tolist(), xl.tolist(), xu.tolist()))
        if best >= S:
            norm = math.sqrt(float(Lx @ Lx))  # unit row: better conditioned
            if norm == 0.0:  # no control authority, and the constraint holds (S <= 0)
                return np.minimum(np.maximum(u_nom, lo), hi), False
            if self.h is not None:
                x = one_row_qp(self.h, x_nom, Lx / norm, S / norm, xl, xu)
                return np.minimum(np.maximum(x * sc, lo), hi), False
            self._G[0] = Lx / norm
            self._h[0] = S / norm
            self.qp.update(c=-(self.P @ x_nom), G=self._G, h_l=self._h, x_l=xl, x_u=xu)
            if self.qp.solve() == piqp.PIQP_SOLVED:
                return np.minimum(np.maximum(self.qp.result.x * sc, lo), hi), False
        # relaxed: the slack s >= 0 one more variable, costing slack_weight s^2
        if self.h is not None:
            x = one_row_qp(np.append(self.h, 2.0 * self.slack_weight), np.append(x_nom, 0.0), np.append(Lx, 1.0),
                           S, np.append(xl, 0.0), np.append(xu, math.inf))
            return np.minimum(np.maximum(x[:self.n] * sc, lo), hi), True
        self._Gr[0, : self.n] = Lx
        self._h[0] = S
        self.relaxed.update(c=np.concatenate((-(self.P @ x_nom), (0.0,))), G=self._Gr, h_l=self._h,
                            x_l=np.concatenate((xl, (0.0,))), x_u=np.concatenate((xu, (np.inf,))))
        if self.relaxed.solve() == piqp.PIQP_SOLVED:
            return np.minimum(np.maximum(self.relaxed.result.x[: self.n] * sc, lo), hi), True
        # the LP on the box: the vertex that maximises L u
        return np.where(Lx > 0, hi, lo), True


# ---- filters -----------------------------------------------------------------------------------
@dataclass(slots=True)
class FilterInput:
    """What one tick gives a safety filter (`SafetyFilter.apply`), whichever filter it is.

    The joint state x_k: q (rad), dq (rad/s), ddq (rad/s^2); the nominal jerk u_nom (rad/s^3);
    the critical pair at x_k; the DistanceModel of the last `critical_pair` call (its distances
    are those of x_k); the people's capsule segments and their endpoints' velocities (m, m/s);
    U, the admissible jerk box (lo, hi) of `admissible_jerk` at x_k (rad/s^3), or None when the
    caller did not compute it (a filter that needs it then does); and the activation distance (m)
    within which a filter that looks at every pair takes the others."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    u_nom: np.ndarray
    pair: CriticalPair
    distance: DistanceModel
    human_segments: np.ndarray
    human_velocity: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray] | None = None
    activation: float = 0.5


@dataclass
class FilterOutput:
    """One tick of a safety filter: the command u (rad/s^3) and what it saw."""

    u: np.ndarray
    active: bool        # the nominal was modified
    infeasible: bool    # no u in U met the constraint: the relaxed solution was used
    d: float            # critical distance (m)
    d_dot: float        # m/s
    d_ddot: float       # m/s^2
    phi: float          # the filter's own index at x_k
    rel_velocity: float       # |v_M - v_H| (m/s)
    rel_acceleration: float   # |a_M - a_H| (m/s^2)


class SafetyFilter:
    """Common part: the critical point's kinematics and the relative state at x_k."""

    name = "none"
    needs_bounds = False
    """Whether `apply` uses U (`FilterInput.bounds`): the controller then computes it for the filter."""
    reads_placements = False
    """Whether `apply` reads the robot's kinematics of x_k from `robot.data` (`RobotModel.prepare`):
    the controller then prepares them, which the compiled critical pair does not need."""

    def __init__(self, robot: RobotModel, params: IndexParams, tau: float):
        self.robot = robot
        self.params = params
        self.tau = tau
        self.BC = cartesian_transition(tau)[1]  # B^C (9 x 3): the jerk's effect on delta in one tick
        n = robot.nq
        self.qp = SafeControlQP(n, robot.limits.jerk)
        self.use_compiled(None)

    def use_compiled(self, chain) -> None:
        """Compute the critical point's kinematics (10) and U (`jerk_box`) on `chain` (a
        `jssa.compiled.SerialChain`: the same figures to about 1e-12, U bit for bit) instead of by
        pinocchio and numpy, and solve the QP (14) compiled; None: the reference."""
        self.qp.use_compiled(chain is not None)   # (the QP (14) too)
        if chain is None:
            self._point = self.robot.point_kinematics
            self.jerk_box = lambda q, dq, ddq: admissible_jerk(ddq, self.robot.limits, self.tau, q, dq)
            return
        from .compiled import JerkBox, point_kinematics

        def point(q, dq, ddq, joint_id, point_in_joint):
            p, v, a, J, drift = point_kinematics(chain, q, dq, ddq, joint_id, point_in_joint)
            return PointKinematics(p=p, v=v, a=a, J=J, drift=drift)
        self._point = point
        self.jerk_box = JerkBox(self.robot.limits, self.tau)

    def compiled_tick(self, distance: DistanceModel):
        """The whole safety step of this filter on `distance`'s critical pair as one compiled call
        (`jssa.compiled.SinglePairTick`), or None: the controller runs the pieces."""
        return None

    def admissible(self, q, dq, ddq, bounds=None) -> tuple[np.ndarray, np.ndarray]:
        """U at x_k: `bounds` when the caller computed it (the controller shares it with the
        shield), else `jerk_box(q, dq, ddq)`."""
        return self.jerk_box(q, dq, ddq) if bounds is None else bounds

    def reset(self) -> None:
        """The arm was put back at rest: forget what is kept between ticks (nothing here)."""

    def set_task(self, name: str) -> None:
        """The controller's task is now `name` (home | waypoints | handover | hold); nothing here
        (the default guard exempts the handover's receiving hand)."""

    def _kinematics(self, q, dq, ddq, pair: CriticalPair):
        """The critical point's kinematics (10) and the relative state delta = M - H at x_k (9):
        [p_M - p_H; v_M - v_H; a_M] (the agent's acceleration is zero in the model (4))."""
        pk = self._point(q, dq, ddq, pair.joint_id, pair.point_in_joint)
        delta = np.array([m - h for m, h in zip(pk.p.tolist(), pair.agent_point.tolist())]
                         + [m - h for m, h in zip(pk.v.tolist(), pair.agent_velocity.tolist())]
                         + pk.a.tolist())
        return pk, delta

    @staticmethod
    def _relative_speeds(delta: np.ndarray) -> tuple[float, float]:
        """(|dv|, |da|) of the relative state (telemetry), both norms in one numpy call."""
        _, v2, a2 = np.vecdot(delta.reshape(3, 3), delta.reshape(3, 3)).tolist()
        return math.sqrt(v2), math.sqrt(a2)

    def _output(self, u, active, infeasible, delta, pair, phi=None) -> FilterOutput:
        d, d_dot, d_ddot = distance_derivatives(delta, pair.radius_sum)
        if phi is None:
            phi = safety_index(d, d_dot, d_ddot, self.params)
        return FilterOutput(u, active, infeasible, pair.distance, d_dot, d_ddot, phi, *self._relative_speeds(delta))

    def candidate_pairs(self, distance, human_segments: np.ndarray, human_velocity: np.ndarray,
                        activation: float) -> list[CriticalPair]:
        """For a filter that looks at every pair (its `apply` passes them to `__call__`): the
        pairs besides the critical one, from the last `critical_pair` call of `distance` (a
        DistanceModel): those closer than `activation` (m)."""
        return distance.nearby_pairs(human_segments, human_velocity, activation)

    def apply(self, x: FilterInput) -> FilterOutput:
        """One tick, the one call every filter answers: here `self(q, dq, ddq, u_nom, pair,
        bounds)`, the critical pair alone (a filter that needs more of `x` says so in its own
        `apply`)."""
        return self(x.q, x.dq, x.ddq, x.u_nom, x.pair, bounds=x.bounds)

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, bounds=None) -> FilterOutput:
        """`none`: the nominal control, unchanged."""
        _, delta = self._kinematics(q, dq, ddq, pair)
        return self._output(u_nom.copy(), False, False, delta, pair)


class NoFilter(SafetyFilter):
    name = "none"


class JSSAFilter(SafetyFilter):
    """The jerk-based safe set algorithm: index (6), prediction (11), constraint (13), QP (14)."""

    name = "jssa"
    needs_bounds = True
    _row = None

    def use_compiled(self, chain) -> None:
        """The critical point's kinematics (10) and U on `chain`, and, with the paper's switching
        bound (`JSSAFilter.bound` not overridden), the whole row (6), (11)-(13) in one kernel
        (`jssa.compiled.CompiledRow`: the same row to about 1e-12)."""
        super().use_compiled(chain)
        self._row = None
        if chain is not None and type(self).bound is JSSAFilter.bound:
            from .compiled import CompiledRow

            self._row = CompiledRow(chain, self.params, self.tau)

    def compiled_tick(self, distance: DistanceModel):
        """With the compiled row, on a compiled DistanceModel, for this class's own single-pair
        step (not a subclass's rows): the step in one kernel (`jssa.compiled.SinglePairTick`)."""
        own = type(self).apply is SafetyFilter.apply and type(self).__call__ is JSSAFilter.__call__
        if self._row is None or distance.chain is None or not own:
            return None
        from .compiled import SinglePairTick

        return SinglePairTick(distance.chain, distance, self, self._row, self.jerk_box)

    def constraint_row(self, q, dq, ddq, pair: CriticalPair):
        """(L, S, phi, d-dot, d-ddot, delta) of one pair: the index (6) at x_k, Delta (11) and the
        linearised constraint (13) with the switching bound, L u >= S."""
        if self._row is not None:
            return self._row(q, dq, ddq, pair)
        p, tau = self.params, self.tau
        pk, delta = self._kinematics(q, dq, ddq, pair)
        r = pair.radius_sum
        d, d_dot, d_ddot = distance_derivatives(delta, r)
        phi = safety_index(d, d_dot, d_ddot, p)
        Delta = predicted_relative_state(pk.p, pk.v, pk.a, pk.drift, pair.agent_point, pair.agent_velocity, tau)
        L, S = linearized_constraint(Delta, self.BC @ pk.J, p, r, self.bound(phi, d, d_dot, delta, pair))
        return L, S, phi, d_dot, d_ddot, delta

    def bound(self, phi: float, d: float, d_dot: float, delta: np.ndarray, pair: CriticalPair) -> float:
        """What phi(x_{k+1}) must not exceed for the row of `pair` (phi, d, d-dot and the relative
        state delta (9,) at x_k): the switching rule of `index_bound` with the credit and rate of
        the parameters."""
        p = self.params
        if phi <= 0.0:
            return 0.0
        phi_h = None
        if p.credit == "robot":
            phi_h = index_after_human_step(delta, pair.agent_velocity, p, pair.radius_sum, self.tau)
        t_close = closing_time(d, d_dot, p.d_min) if p.rate == "closing" else math.inf
        return index_bound(phi, p, self.tau, phi_h, t_close)

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, bounds=None) -> FilterOutput:
        """The safe jerk (14) for the critical pair; `bounds`: U as (lo, hi), or None (computed)."""
        L, S, phi, d_dot, d_ddot, delta = self.constraint_row(q, dq, ddq, pair)
        lo, hi = self.admissible(q, dq, ddq, bounds)
        u0 = np.minimum(np.maximum(u_nom, lo), hi)  # (np.clip costs 3x more on 6-vectors)
        if float(L @ u0) >= S:
            return FilterOutput(u0, bool((u0 != u_nom).any()), False, pair.distance, d_dot, d_ddot, phi,
                                *self._relative_speeds(delta))
        u, infeasible = self.qp.solve(u_nom, L, S, lo, hi)
        return FilterOutput(u, True, infeasible, pair.distance, d_dot, d_ddot, phi, *self._relative_speeds(delta))


class SSAFilter(SafetyFilter):
    """The original safe set algorithm on the acceleration (paper Sec. IV-C).

    phi = d_min^2 - d^2 - lambda1 d-dot (lambda2 = 0), relative degree one in the joint
    acceleration. The safe acceleration comes from the same projection (14) over the acceleration
    box; the jerk is then (ddq^S - ddq_k) / tau, saturated to U.
    """

    name = "ssa"
    needs_bounds = True

    def __init__(self, robot: RobotModel, params: IndexParams, tau: float):
        super().__init__(robot, IndexParams(d_min=params.d_min, lambda1=params.lambda1, lambda2=0.0,
                                            eta=params.eta, kappa=params.kappa), tau)
        self.qp = SafeControlQP(robot.nq, robot.limits.acceleration)
        t2 = 0.5 * tau * tau
        self.B_acc = np.zeros((9, 3))
        self.B_acc[0:3] = t2 * np.eye(3)
        self.B_acc[3:6] = tau * np.eye(3)

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, bounds=None) -> FilterOutput:
        p, tau = self.params, self.tau
        pk, delta = self._kinematics(q, dq, ddq, pair)
        r = pair.radius_sum
        d, d_dot, d_ddot = distance_derivatives(delta, r)
        phi = p.d_min * p.d_min - d * d - p.lambda1 * d_dot
        c = pk.a - pk.J @ ddq  # J-dot theta-dot: the point acceleration at zero joint acceleration
        Delta = np.zeros(9)
        Delta[0:3] = delta[0:3] + tau * delta[3:6] + 0.5 * tau * tau * c
        Delta[3:6] = delta[3:6] + tau * c
        L, S = linearized_constraint(Delta, self.B_acc @ pk.J, p, r, index_bound(phi, p, tau))
        amax = self.robot.limits.acceleration
        a_nom = np.clip(ddq + tau * u_nom, -amax, amax)
        lo, hi = self.admissible(q, dq, ddq, bounds)
        if float(L @ a_nom) >= S:
            u = np.clip(u_nom, lo, hi)
            return self._output(u, bool(np.any(u != u_nom)), False, delta, pair, phi)
        a_safe, infeasible = self.qp.solve(a_nom, L, S, -amax, amax)
        u = np.clip((a_safe - ddq) / tau, lo, hi)
        return self._output(u, True, infeasible, delta, pair, phi)
