"""The several-row QP (14) of the guard and of the paper's every-pair filter compiled with numba:
`jssa.multi.MultiRowQP.solve` in one kernel, `multi_row_qp`, and its solver `jssa.multi.dual_active_set`
(Goldfarb-Idnani) in another, by the same steps as the Python reference.

    min |u - u_nom|^2   s.t.   L u >= S (m rows),   lo <= u <= hi

scaled as MultiRowQP (x = u / scale), the rows that hold over the whole box dropped and the rest
normalised, and, when they cannot all be met, the relaxed QP with one slack per row weighted by
how close its pair is. The kernel takes the reference's active-set steps, keeping the
factorisation of the active normals (at most 6 + m of them) from step to step where the reference
factorises them afresh. The Python MultiRowQP stays the reference (`--backend reference`);
they agree to round-off (`tests/test_compiled.py`).

The paper's single pair has one row: its QP (14) (`jssa.safety.SafeControlQP`, V diagonal) is
`safe_control_qp`, the exact walk of `jssa.safety.one_row_qp` (`tests/test_safety.py`).
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import njit
from .multi import DEPENDENT, FEASIBLE, HOLDS, MAX_STEPS, MOVABLE


@njit(cache=True, nogil=True)
def _rotate_columns(J, i, k, cs, sn):
    """J's columns i, k <- cs J_i + sn J_k, cs J_k - sn J_i (a Givens rotation on the right)."""
    for row in range(J.shape[0]):
        a, b = J[row, i], J[row, k]
        J[row, i] = cs * a + sn * b
        J[row, k] = cs * b - sn * a


@njit(cache=True, nogil=True)
def _dual_active_set(h, c, A, b, x):
    """`jssa.multi.dual_active_set` by the same steps: writes the minimiser into x and returns its
    outcome (SOLVED 0, INFEASIBLE 1, GAVE_UP 2). Where the reference factorises the active
    normals afresh, the kernel keeps their factorisation N~' = J[:, :q] R (J orthogonal, R upper
    triangular, as Goldfarb and Idnani do): a constraint that joins rotates J's free columns onto
    it and adds a column to R, one that leaves takes its column out of R and rotates R back to
    triangular (J alike)."""
    nv, nc = A.shape[1], A.shape[0]
    root = np.sqrt(h)
    At = np.empty((nc, nv))
    for k in range(nc):
        for i in range(nv):
            At[k, i] = A[k, i] / root[i]
    y = np.empty(nv)
    for i in range(nv):
        y[i] = -c[i] / root[i]
    J = np.eye(nv)
    R = np.zeros((nv, nv))
    d = np.empty(nv)
    z = np.empty(nv)
    r = np.empty(nv)
    lam = np.zeros(nc)
    active = np.empty(nv, np.int64)
    is_active = np.zeros(nc, np.bool_)
    q = 0
    for _ in range(MAX_STEPS):
        # the most violated constraint
        p, worst = -1, -FEASIBLE
        for k in range(nc):
            if not is_active[k]:
                s = -b[k]
                for i in range(nv):
                    s += At[k, i] * y[i]
                if s < worst:
                    p, worst = k, s
        if p < 0:   # every inactive constraint holds: SOLVED, if every one does (HOLDS)
            for i in range(nv):
                x[i] = y[i] / root[i]
            for k in range(nc):
                s = -b[k]
                for i in range(nv):
                    s += At[k, i] * y[i]
                if s < -HOLDS:
                    return 2
            return 0
        while True:  # step until constraint p holds (dropping blocking constraints on the way)
            full = 0.0
            for i in range(nv):   # d = J' a~_p
                v = 0.0
                for k in range(nv):
                    v += J[k, i] * At[p, k]
                d[i] = v
                full += At[p, i] * At[p, i]
            for a in range(q - 1, -1, -1):   # R r = d[:q]
                v = d[a]
                for e in range(a + 1, q):
                    v -= R[a, e] * r[e]
                r[a] = v / R[a, a]
            zn = 0.0
            for i in range(q, nv):
                zn += d[i] * d[i]
            for k in range(nv):   # z = J[:, q:] d[q:]
                v = 0.0
                for i in range(q, nv):
                    v += J[k, i] * d[i]
                z[k] = v
            dependent = q == nv or zn <= DEPENDENT * full  # (p in the span of the active normals)
            # the dual step that keeps every active multiplier >= 0
            t1, t2, j = math.inf, math.inf, -1
            for a in range(q):
                if r[a] > 1e-14:
                    ratio = lam[active[a]] / r[a]
                    if ratio < t1:
                        t1, j = ratio, a
            if dependent:  # p depends on the active constraints: a step in the dual only
                if j < 0:
                    for i in range(nv):
                        x[i] = y[i] / root[i]
                    return 1
                t = t1
            else:
                s = -b[p]
                for i in range(nv):
                    s += At[p, i] * y[i]
                t2 = -s / zn
                t = min(t1, t2)
                for i in range(nv):
                    y[i] += t * z[i]
            for a in range(q):
                lam[active[a]] -= t * r[a]
            lam[p] += t
            if not dependent and t == t2:  # p holds with equality: it joins the active set
                for i in range(nv - 1, q, -1):   # J's free columns rotated so that d[q + 1:] = 0
                    if d[i] == 0.0:
                        continue
                    rr = math.sqrt(d[i - 1] * d[i - 1] + d[i] * d[i])
                    cs, sn = d[i - 1] / rr, d[i] / rr
                    _rotate_columns(J, i - 1, i, cs, sn)
                    d[i - 1], d[i] = rr, 0.0
                for e in range(q + 1):
                    R[e, q] = d[e]
                active[q] = p
                is_active[p] = True
                q += 1
                break
            # the blocking constraint leaves: its column out of R, R rotated back to triangular
            kj = active[j]
            lam[kj] = 0.0
            is_active[kj] = False
            for col in range(j, q - 1):
                for row in range(q):
                    R[row, col] = R[row, col + 1]
            for row in range(q):
                R[row, q - 1] = 0.0
            for k in range(j, q - 1):
                a1, a2 = R[k, k], R[k + 1, k]
                rr = math.sqrt(a1 * a1 + a2 * a2)
                if rr == 0.0:
                    continue
                cs, sn = a1 / rr, a2 / rr
                for col in range(k, q - 1):
                    u1, u2 = R[k, col], R[k + 1, col]
                    R[k, col] = cs * u1 + sn * u2
                    R[k + 1, col] = cs * u2 - sn * u1
                R[k + 1, k] = 0.0
                _rotate_columns(J, k, k + 1, cs, sn)
            for a in range(j, q - 1):
                active[a] = active[a + 1]
            q -= 1
    for i in range(nv):
        x[i] = y[i] / root[i]
    return 2


@njit(cache=True, nogil=True)
def _with_box(G, S, nv, xl, xu):
    """[G; I; -I] and [S; xl; -xu]: the rows, then the box lo <= x <= hi of the first nv variables
    (G may have more columns: the slacks, whose s >= 0 are rows of G)."""
    m, n = G.shape
    A = np.zeros((m + 2 * nv, n))
    b = np.empty(m + 2 * nv)
    A[:m] = G
    b[:m] = S
    for i in range(nv):
        A[m + i, i] = 1.0
        b[m + i] = xl[i]
        A[m + nv + i, i] = -1.0
        b[m + nv + i] = -xu[i]
    return A, b


@njit(cache=True, nogil=True)
def multi_row_qp(u_nom, L, S, distances, lo, hi, scale, P_diag, slack_weight, d_ref):
    """`MultiRowQP.solve`: (u, infeasible), by the same steps."""
    n = u_nom.shape[0]
    x_nom, xl, xu = u_nom / scale, lo / scale, hi / scale
    G = L * scale
    m0 = G.shape[0]
    keep = np.zeros(m0, np.bool_)
    stuck = False
    for k in range(m0):
        worst, norm2 = 0.0, 0.0
        for i in range(n):
            worst += G[k, i] * (xl[i] if G[k, i] > 0 else xu[i])
            norm2 += G[k, i] * G[k, i]
        norm = math.sqrt(norm2)
        keep[k] = (worst < S[k]) and (norm > MOVABLE)
        stuck |= (norm <= MOVABLE) and (S[k] > 0)
    idx = np.flatnonzero(keep)
    m = idx.shape[0]
    u = np.empty(n)
    if m == 0:
        for i in range(n):
            u[i] = min(max(u_nom[i], lo[i]), hi[i])
        return u, stuck
    Gm = np.empty((m, n))
    Sm = np.empty(m)
    dm = np.empty(m)
    norms = np.empty(m)
    all_alone = True  # each row alone can be met inside the box
    for r in range(m):
        k = idx[r]
        norm = math.sqrt(np.sum(G[k] * G[k]))
        norms[r] = norm
        best = 0.0
        for i in range(n):
            Gm[r, i] = G[k, i] / norm
            best += Gm[r, i] * (xu[i] if Gm[r, i] > 0 else xl[i])
        Sm[r] = S[k] / norm
        dm[r] = distances[k]
        all_alone &= best >= Sm[r]
    c = -(P_diag * x_nom)
    x = np.empty(n)
    if all_alone:
        A, b = _with_box(Gm, Sm, n, xl, xu)
        if _dual_active_set(P_diag, c, A, b, x) == 0:
            for i in range(n):
                u[i] = min(max(x[i] * scale[i], lo[i]), hi[i])
            return u, stuck
    # relaxed: a slack per row, the closer pairs dearer to relax
    h = np.empty(n + m)
    cr = np.zeros(n + m)
    h[:n] = P_diag
    cr[:n] = c
    Gr = np.zeros((2 * m, n + m))
    Sr = np.zeros(2 * m)
    for r in range(m):
        w = slack_weight * (d_ref / (d_ref + max(dm[r], 0.0))) ** 2 * norms[r] ** 2
        h[n + r] = 2.0 * w
        Gr[r, :n] = Gm[r]
        Gr[r, n + r] = 1.0
        Sr[r] = Sm[r]
        Gr[m + r, n + r] = 1.0  # s_r >= 0
    A, b = _with_box(Gr, Sr, n, xl, xu)
    xr = np.empty(n + m)
    if _dual_active_set(h, cr, A, b, xr) == 0:
        for i in range(n):
            u[i] = min(max(xr[i] * scale[i], lo[i]), hi[i])
        return u, True
    # no solution found: push the closest pair's row as far as U allows (MultiRowQP's fallback)
    g = Gm[np.argmin(dm)]
    for i in range(n):
        u[i] = hi[i] if g[i] > 1e-9 else lo[i] if g[i] < -1e-9 else min(max(u_nom[i], lo[i]), hi[i])
    return u, True


class CompiledMultiRowQP:
    """`jssa.multi.MultiRowQP`'s face (`solve`), its kernel `multi_row_qp`."""

    def __init__(self, reference):
        self.n = reference.n
        self.scale = np.ascontiguousarray(reference.scale, dtype=float)
        self.P_diag = np.ascontiguousarray(reference.h, dtype=float)
        self.slack_weight = float(reference.slack_weight)
        self.d_ref = float(reference.d_ref)

    def solve(self, u_nom, L, S, distances, lo, hi) -> tuple[np.ndarray, bool]:
        u, infeasible = multi_row_qp(np.ascontiguousarray(u_nom, dtype=float), np.ascontiguousarray(L, dtype=float),
                                     np.ascontiguousarray(S, dtype=float), np.ascontiguousarray(distances, dtype=float),
                                     np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float),
                                     self.scale, self.P_diag, self.slack_weight, self.d_ref)
        return u, bool(infeasible)


# ---- the one-row QP (14) of the paper's single pair (jssa.safety.SafeControlQP, V diagonal) ----
@njit(cache=True, nogil=True)
def _one_row_qp(h, x_nom, g, s, xl, xu, x):
    """`jssa.safety.one_row_qp` by the same walk along its kinks: writes the minimiser into x."""
    n = h.shape[0]
    f = 0.0
    for i in range(n):
        x[i] = min(max(x_nom[i], xl[i]), xu[i])
        f += g[i] * x[i]
    if f >= s:
        return
    slope = 0.0
    at = np.empty(2 * n)
    dw = np.empty(2 * n)
    m = 0
    for i in range(n):
        gi = g[i]
        if gi == 0.0:
            continue
        behind, ahead = (xl[i], xu[i]) if gi > 0.0 else (xu[i], xl[i])
        start, stop = (behind - x_nom[i]) * h[i] / gi, (ahead - x_nom[i]) * h[i] / gi
        if stop <= 0.0:
            continue
        w = gi * gi / h[i]
        if start <= 0.0:
            slope += w
        else:
            at[m], dw[m] = start, w
            m += 1
        if stop < math.inf:
            at[m], dw[m] = stop, -w
            m += 1
    order = np.argsort(at[:m], kind="mergesort")
    lam = 0.0
    for j in range(m):
        a, d = at[order[j]], dw[order[j]]
        if slope > 0.0 and f + slope * (a - lam) >= s:
            break
        f += slope * (a - lam)
        lam, slope = a, slope + d
    if slope <= 0.0:   # (round-off at the best corner)
        for i in range(n):
            x[i] = xu[i] if g[i] > 0.0 else xl[i] if g[i] < 0.0 else x[i]
        return
    lam += (s - f) / slope
    for i in range(n):
        x[i] = min(max(x_nom[i] + lam * g[i] / h[i], xl[i]), xu[i])


@njit(cache=True, nogil=True)
def safe_control_qp(u_nom, L, S, lo, hi, scale, h, slack_weight):
    """`jssa.safety.SafeControlQP.solve` with V diagonal (h: the Hessian's diagonal in x = u /
    scale) in one kernel: (u, infeasible)."""
    n = u_nom.shape[0]
    x_nom, xl, xu, g = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    best, norm2 = 0.0, 0.0
    for i in range(n):
        x_nom[i], xl[i], xu[i], g[i] = u_nom[i] / scale[i], lo[i] / scale[i], hi[i] / scale[i], L[i] * scale[i]
        best += g[i] * (xu[i] if g[i] > 0 else xl[i])
        norm2 += g[i] * g[i]
    u = np.empty(n)
    x = np.empty(n + 1)
    if best >= S:
        if norm2 == 0.0:   # no control authority, and the constraint holds (S <= 0)
            for i in range(n):
                u[i] = min(max(u_nom[i], lo[i]), hi[i])
            return u, False
        norm = math.sqrt(norm2)
        for i in range(n):
            g[i] /= norm
        _one_row_qp(h, x_nom[:n], g[:n], S / norm, xl[:n], xu[:n], x[:n])
        infeasible = False
    else:   # relaxed: the slack s >= 0 one more variable, costing slack_weight s^2
        hr = np.empty(n + 1)
        hr[:n] = h
        hr[n] = 2.0 * slack_weight
        x_nom[n], g[n], xl[n], xu[n] = 0.0, 1.0, 0.0, math.inf
        _one_row_qp(hr, x_nom, g, S, xl, xu, x)
        infeasible = True
    for i in range(n):
        u[i] = min(max(x[i] * scale[i], lo[i]), hi[i])
    return u, infeasible


class CompiledSafeControlQP:
    """`jssa.safety.SafeControlQP`'s face (`solve`) for V diagonal, its kernel `safe_control_qp`."""

    def __init__(self, reference):
        if reference.h is None:
            raise ValueError("the compiled one-row QP needs V diagonal")
        self.n = reference.n
        self.scale = np.ascontiguousarray(reference.scale, dtype=float)
        self.h = np.ascontiguousarray(reference.h, dtype=float)
        self.slack_weight = float(reference.slack_weight)

    def solve(self, u_nom, L, S, lo, hi) -> tuple[np.ndarray, bool]:
        u, infeasible = safe_control_qp(np.ascontiguousarray(u_nom, dtype=float), np.ascontiguousarray(L, dtype=float),
                                        float(S), np.ascontiguousarray(lo, dtype=float),
                                        np.ascontiguousarray(hi, dtype=float), self.scale, self.h, self.slack_weight)
        return u, bool(infeasible)


def warm_up() -> None:
    """Compile the kernels (or load them from the disk cache): a QP whose rows can be met and one
    whose rows cannot, of both kernels."""
    n = 6
    scale, P = np.ones(n), np.full(n, 2.0)
    L = np.vstack([np.eye(n)[0], -np.eye(n)[0]])
    for S in (np.array([0.5, -0.6]), np.array([0.5, 0.5])):
        multi_row_qp(np.zeros(n), L, S, np.array([0.1, 0.2]), -np.ones(n), np.ones(n), scale, P, 1e4, 0.1)
    for S in (0.5, 2.0):   # (the one-row QP: a row that can be met, and one that cannot)
        safe_control_qp(np.zeros(n), np.eye(n)[0], S, -np.ones(n), np.ones(n), scale, P, 1e4)
