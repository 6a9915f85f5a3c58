"""Every constraint at once: the paper's future work ("integrate multiple collision
constraints"). One row of (13) for every robot capsule x agent pair within an activation distance
or whose index is non-negative (the closest pair always), all in one QP (14); guarding only the
closest pair can push another pair closer (the critical pair switches from tick to tick), and a second person running in from
afar has phi >= 0 long before they are near.

When the rows conflict (no jerk in U meets them all) each row gets a slack s_i >= 0, weighted by
how close its pair is: w_i = slack_weight (d_ref / (d_ref + max(d_i, 0)))^2, so the closest
pairs give way last. The tick is flagged infeasible; the nominal is never passed unchecked.

Both QPs are strictly convex with a diagonal Hessian and a handful of variables (6, or 6 + m), so
they are solved exactly, by the dual active-set method of Goldfarb and Idnani (`dual_active_set`),
rather than to an interior point's tolerance (piqp's 1e-8 left commands up to 4e-2 rad/s^3 apart
from the exact ones, and the compiled kernel, `jssa.compiled_qp`, solves them exactly).
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import CriticalPair, DistanceModel
from .safety import FilterInput, FilterOutput, IndexParams, InvalidParameter, JSSAFilter

SOLVED, INFEASIBLE, GAVE_UP = 0, 1, 2
"""`dual_active_set`'s outcomes."""
MAX_STEPS = 500   # active-set changes before a solve gives up (each adds or drops a constraint)
FEASIBLE = 1e-11  # a constraint holds within this (the scaled units: |x| <= 1, unit normals)
HOLDS = 1e-7      # an answer is SOLVED only if every constraint, the active ones too, holds within this
DEPENDENT = 1e-12  # a~_p depends on the active normals when |z|^2 <= DEPENDENT |a~_p|^2
MOVABLE = 1e-9    # a row the jerk can move: |L scale| above this (below it is round-off, and S / |G| ~1e9
                  # would leave the QP's answer to round-off: the row is one the arm cannot change)


def dual_active_set(h: np.ndarray, c: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, int]:
    """min 1/2 x' diag(h) x + c' x  s.t.  A x >= b, by the dual active-set method (D. Goldfarb and
    A. Idnani, Math. Programming 27, 1983), in y = sqrt(h) x where the cost is 1/2 |y|^2 + c~' y
    and the normals are a~ = a / sqrt(h): from the unconstrained minimum, take the most violated
    constraint p and step until it holds, in the primal along z, the part of a~_p orthogonal to
    the active normals (N~ z = 0: they keep their values), and in the dual (the active multipliers
    move by -t r, N~' r the rest of a~_p, p's by +t); an active constraint whose multiplier would
    turn negative leaves first. z and r come from a QR factorisation of the active normals
    (N~' = Q R: z = a~ - Q Q' a~, R r = Q' a~), which keeps them accurate when the normals are
    nearly dependent (the normal equations N~ N~' r = N~ a~ square their conditioning). Returns
    (x, SOLVED | INFEASIBLE (p depends on the active constraints and no multiplier can give way:
    no x meets them all) | GAVE_UP (MAX_STEPS, or an end where some constraint does not hold
    within HOLDS))."""
    n = len(h)
    root = np.sqrt(h)
    At = A / root
    y = -c / root
    lam = np.zeros(len(b))
    active: list[int] = []
    for _ in range(MAX_STEPS):
        s = At @ y - b
        s[active] = np.inf
        p = int(np.argmin(s))
        if not s[p] < -FEASIBLE:
            return y / root, SOLVED if float((At @ y - b).min()) >= -HOLDS else GAVE_UP
        a = At[p]
        while True:
            if active:
                Q, R = np.linalg.qr(At[active].T)                    # the active normals, (n, q) = Q R
                d = Q.T @ a
                r = np.linalg.solve(R, d)                            # the dual step
                z = a - Q @ d                                        # the primal step
            else:
                r, z = np.zeros(0), a.copy()
            zn = float(z @ z)
            dependent = len(active) == n or zn <= DEPENDENT * float(a @ a)
            t1, j = math.inf, -1                                     # the largest dual step: lam_A - t r >= 0
            for k in np.flatnonzero(r > 1e-14):
                if lam[active[k]] / r[k] < t1:
                    t1, j = lam[active[k]] / r[k], int(k)
            if dependent:
                if j < 0:
                    return y / root, INFEASIBLE
                t = t1
            else:
                t2 = -float(a @ y - b[p]) / zn                       # the full step: p holds with equality
                t = min(t1, t2)
                y = y + t * z
            lam[active] -= t * r
            lam[p] += t
            if not dependent and t == t2:
                active.append(p)
                break
            lam[active[j]] = 0.0                                     # the blocking constraint leaves
            del active[j]
    return y / root, GAVE_UP


def with_box(G: np.ndarray, S: np.ndarray, xl: np.ndarray, xu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A, b of G x >= S and xl <= x <= xu for the first len(xl) variables: [G; I; -I], [S; xl; -xu]."""
    n, nv = G.shape[1], len(xl)
    eye = np.eye(nv, n)
    return np.vstack([G, eye, -eye]), np.concatenate([S, xl, -xu])

CONSTRAINTS = ("single", "all")
"""What jssa guards: the critical pair only (`single`, the paper) or every pair nearby (`all`)."""


class MultiRowQP:
    """min |u - u_nom|^2 s.t. L u >= S (m rows), lo <= u <= hi: the Euclidean metric (V = I),
    scaled as SafeControlQP (x = u / scale), solved exactly (`dual_active_set`). Rows that hold
    over the whole box are dropped first; when the rest cannot all be met, each gets a slack
    (module docstring) and the result is flagged."""

    def __init__(self, n: int, scale: np.ndarray, slack_weight: float = 1e4, d_ref: float = 0.1):
        self.n = n
        self.scale = np.asarray(scale, dtype=float)
        P = self.scale ** 2
        self.h = 2.0 * P / np.mean(P)  # the Hessian's diagonal in x
        self.slack_weight = slack_weight
        self.d_ref = d_ref

    def solve(self, u_nom, L: np.ndarray, S: np.ndarray, distances: np.ndarray, lo, hi) -> tuple[np.ndarray, bool]:
        sc = self.scale
        x_nom, xl, xu = u_nom / sc, lo / sc, hi / sc
        G = L * sc
        # rows that hold over the whole box constrain nothing; rows the arm cannot change hold or not
        worst = np.where(G > 0, G * xl, G * xu).sum(axis=1)
        norms = np.linalg.norm(G, axis=1)
        live = (worst < S) & (norms > MOVABLE)
        stuck = (norms <= MOVABLE) & (S > 0)
        G, S, distances, norms = G[live] / norms[live, None], S[live] / norms[live], distances[live], norms[live]
        m = len(S)
        c = -(self.h * x_nom)
        if m == 0:
            return np.clip(u_nom, lo, hi), bool(stuck.any())
        best = np.where(G > 0, G * xu, G * xl).sum(axis=1)
        if np.all(best >= S):  # each row alone can be met: try them all together
            x = self._qp(self.h, c, G, S, xl, xu)
            if x is not None:
                return np.clip(x * sc, lo, hi), bool(stuck.any())
        # relaxed: one slack per row (in the units of S: phi rho), the closer pairs dearer to relax
        w = self.slack_weight * (self.d_ref / (self.d_ref + np.maximum(distances, 0.0))) ** 2 * norms ** 2
        x = self._relaxed_qp(self.h, c, G, S, xl, xu, w)
        if x is not None:
            return np.clip(x * sc, lo, hi), True
        # no solution found: push the closest pair's row as far as U allows; a joint the row does
        # not depend on (|G| ~ 0: its sign is round-off) keeps its nominal
        g = G[int(np.argmin(distances))]
        return np.where(g > 1e-9, hi, np.where(g < -1e-9, lo, np.clip(u_nom, lo, hi))), True

    @staticmethod
    def _qp(h, c, G, S, xl, xu) -> np.ndarray | None:
        """min 1/2 x' diag(h) x + c' x s.t. G x >= S, xl <= x <= xu; None when not solved."""
        x, status = dual_active_set(h, c, *with_box(G, S, xl, xu))
        return x if status == SOLVED else None

    @staticmethod
    def _relaxed_qp(h, c, G, S, xl, xu, w) -> np.ndarray | None:
        """The same with a slack s_i >= 0 per row, G x + s >= S, costing w_i s_i^2: x, or None."""
        m, n = G.shape
        Gr = np.vstack([np.hstack([G, np.eye(m)]), np.hstack([np.zeros((m, n)), np.eye(m)])])  # rows; s >= 0
        x, status = dual_active_set(np.r_[h, 2.0 * w], np.r_[c, np.zeros(m)], *with_box(Gr, np.r_[S, np.zeros(m)], xl, xu))
        return x[:n] if status == SOLVED else None


class MultiJSSAFilter(JSSAFilter):
    """JSSA with one constraint row per nearby pair (`activation`, m: pairs closer than it count)."""

    name = "jssa"
    reads_placements = True   # (candidate_pairs: `RobotModel.capsule_motion_bounds`)

    def __init__(self, robot, params: IndexParams, tau: float, activation: float = 0.5):
        super().__init__(robot, params, tau)
        if not (activation > 0):
            raise InvalidParameter(f"activation distance {activation!r} must be > 0 (m)")
        self.activation = activation
        self.multi_qp = MultiRowQP(robot.nq, robot.limits.jerk)
        self.rows = 0  # rows in the last QP (telemetry)

    def compiled_tick(self, distance: DistanceModel):
        """With the compiled row, on a compiled DistanceModel: the tick in one kernel
        (`jssa.compiled.EveryPairTick`)."""
        if self._row is None or distance.chain is None:
            return None
        from .compiled import EveryPairTick

        return EveryPairTick(distance.chain, distance, self, self._row, self.jerk_box)

    def candidate_pairs(self, distance: DistanceModel, human_segments: np.ndarray,
                        human_velocity: np.ndarray, activation: float | None = None) -> list[CriticalPair]:
        """The pairs besides the critical one that may need a row, from the distances of the last
        `critical_pair` call (robot state prepared): those closer than `activation` (default the
        filter's), and those whose index may be non-negative. With |d-dot| <= |v_M - v_H| and d-ddot >= -|a_M| (the
        person's acceleration is zero in (4)),

            phi <= d_min^2 - d^2 + lambda1 (v_M,max + v_H,max) + lambda2 a_M,max,

        the largest speeds and acceleration of the two capsules' points; a pair where this bound
        is negative cannot have phi >= 0 and is not built. `__call__` keeps the others' rows where
        phi >= 0 indeed (or within `activation`)."""
        p = self.params
        d = distance.distances()
        v_robot, a_robot = self.robot.capsule_motion_bounds()
        v_human = np.sqrt(np.vecdot(human_velocity, human_velocity)).max(axis=1)   # per human capsule
        rows = distance.pair_human_row
        v_h = np.where(rows >= 0, v_human[np.maximum(rows, 0)], 0.0)
        ri = distance.pair_robot
        phi_max = p.d_min * p.d_min - d * d + p.lambda1 * (v_robot[ri] + v_h) + p.lambda2 * a_robot[ri]
        near = d < (self.activation if activation is None else activation)
        return distance.other_pairs(near | (phi_max >= 0.0), human_segments, human_velocity)

    def apply(self, x: FilterInput) -> FilterOutput:
        """One tick with `candidate_pairs` (within `x.activation`, or phi >= 0 possible) as `others`."""
        others = self.candidate_pairs(x.distance, x.human_segments, x.human_velocity, x.activation)
        return self(x.q, x.dq, x.ddq, x.u_nom, x.pair, others, bounds=x.bounds)

    def __call__(self, q, dq, ddq, u_nom, pair: CriticalPair, others: list[CriticalPair] = (),
                 bounds=None) -> FilterOutput:
        """The critical pair's row and one for every other pair closer than `activation` or with
        phi >= 0 (`others`: the candidates, e.g. from `candidate_pairs`); `bounds`: U as (lo, hi),
        or None (computed here)."""
        L0, S0, phi, d_dot, d_ddot, delta = self.constraint_row(q, dq, ddq, pair)
        lo, hi = self.admissible(q, dq, ddq, bounds)
        Ls, Ss, ds = [L0], [S0], [pair.distance]
        for other in others:
            L, S, phi_other, *_ = self.constraint_row(q, dq, ddq, other)
            if other.distance >= self.activation and phi_other < 0.0:
                continue
            Ls.append(L)
            Ss.append(S)
            ds.append(other.distance)
        L, S = np.vstack(Ls), np.array(Ss)
        self.rows = len(S)
        u0 = np.clip(u_nom, lo, hi)
        rel_velocity, rel_acceleration = self._relative_speeds(delta)
        out = dict(d=pair.distance, d_dot=d_dot, d_ddot=d_ddot, phi=phi,
                   rel_velocity=rel_velocity, rel_acceleration=rel_acceleration)
        if np.all(L @ u0 >= S):
            return FilterOutput(u0, bool(np.any(u0 != u_nom)), False, **out)
        u, infeasible = self.multi_qp.solve(u_nom, L, S, np.array(ds), lo, hi)
        return FilterOutput(u, True, infeasible, **out)
