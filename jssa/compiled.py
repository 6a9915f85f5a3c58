"""The safety path compiled with numba: the same formulas as the Python reference
(`jssa.guard.person_pairs`, `jssa.guard.jssa_rows`, `jssa.shield.BrakingShield`; for every other
filter the critical point's kinematics and row, `jssa.safety.JSSAFilter.constraint_row`; the jerk
box U, `jssa.safety.admissible_jerk`; every robot x agent distance, the fixtures' included), in
kernels that loop over scalars instead of dispatching numpy on 3-vectors. The guard's filter and
the single-pair filter of the paper's row (jssa, cbf) run a whole tick in one kernel call
(`GuardTick`, `SinglePairTick`): the Python between the pieces cost more than the pieces.

Kinematics of a serial chain of revolute joints, in the world frame. Joint j hangs from its
parent p at the placement (R_pj, p_pj) and turns by q_j about its unit axis e_j:

    R_j = R_p R_pj Rot(e_j, q_j),   o_j = o_p + R_p p_pj,   z_j = R_p R_pj e_j
    w_j = w_p + z_j dq_j,           alpha_j = alpha_p + z_j ddq_j + z'_j dq_j
    z'_j = w_j x z_j,               z''_j = alpha_j x z_j + w_j x z'_j
    o'_j = o'_p + w_p x r,          o''_j = o''_p + alpha_p x r + w_p x (w_p x r),  r = o_j - o_p

A point x of body k has, over the joints j that support k (r_j = x - o_j):

    J_j = z_j x r_j                                          (J: 3 x n, v = J dq)
    J'_j = z'_j x r_j + z_j x r'_j,     r'_j = v - o'_j     (a = J ddq + J' dq)
    J''_j = z''_j x r_j + 2 z'_j x r'_j + z_j x r''_j,  r''_j = a - o''_j
    drift = J'' dq + 2 J' ddq                                (eq. 10: the jerk at u = 0)

which are pinocchio's `getPointClassicAccelerationDerivatives` terms of `RobotModel.point_kinematics`
(the tests check them to 1e-9). A chain with another joint type has no compiled path
(`SerialChain.from_robot` returns None and the reference runs).

The kernels are cached on disk (`cache=True`): the first run compiles them once (a few seconds),
later runs load them. They release the interpreter lock while they run (`nogil=True`: they touch
no Python object), so the demo's GUI and rerun threads and the Stream Motion link thread go on
during a kernel, the planner's above all.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np

from .safety import RHO_MIN, FilterOutput

try:  # numba is a dependency; without it (an unusual install) the reference step runs
    import numba
    from numba import njit
except ImportError:  # pragma: no cover - exercised only on installs without numba
    numba = None

    def njit(*args, **kwargs):
        return (lambda f: f) if not args or not callable(args[0]) else args[0]



def available() -> bool:
    """Whether the compiled kernels can run (numba imports)."""
    return numba is not None

BACKENDS = ("compiled", "reference")

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class SerialChain:
    """A robot's revolute joints as arrays (pinocchio joint ids; 0 is the fixed universe):
    parent (nj,), placement rotation (nj, 3, 3) and translation (nj, 3), unit axis (nj, 3), velocity
    index (nj,), support (nj, nj: joint i moves body k), and the capsules' joints and axis ends in
    their joint frames."""

    parent: np.ndarray
    R_placement: np.ndarray
    p_placement: np.ndarray
    axis: np.ndarray
    v_index: np.ndarray
    support: np.ndarray
    capsule_joint: np.ndarray     # (c,)
    capsule_ends: np.ndarray      # (c, 2, 3)
    capsule_radius: np.ndarray    # (c,)
    nv: int

    @staticmethod
    def from_robot(robot) -> "SerialChain | None":
        """The chain of `robot` (a RobotModel), or None when a joint is not a 1-dof revolute one."""
        model = robot.model
        nj = model.njoints
        axis = np.zeros((nj, 3))
        for j in range(1, nj):
            jm = model.joints[j]
            name = jm.shortname()
            if name in _AXES:
                axis[j] = _AXES[name]
            elif name == "JointModelRevoluteUnaligned":
                axis[j] = np.asarray(jm.extract().axis, dtype=float)
            else:
                return None
            if jm.nq != 1 or jm.nv != 1:
                return None
        support = np.zeros((nj, nj), dtype=np.bool_)
        for k in range(nj):
            for j in model.supports[k]:
                support[j, k] = j != 0
        return SerialChain(
            parent=np.array(list(model.parents), dtype=np.int64),
            R_placement=np.array([np.asarray(M.rotation) for M in model.jointPlacements]),
            p_placement=np.array([np.asarray(M.translation) for M in model.jointPlacements]),
            axis=axis,
            v_index=np.array([model.joints[j].idx_v if j else -1 for j in range(nj)], dtype=np.int64),
            support=support,
            capsule_joint=np.asarray(robot.capsule_joint, dtype=np.int64),
            capsule_ends=np.array([np.array(e, dtype=float) for e in robot.capsule_in_joint]).reshape(-1, 2, 3),
            capsule_radius=np.array([c.radius for c in robot.capsules], dtype=float),
            nv=model.nv,
        )


# ---- small vector kernels -------------------------------------------------------------------
@njit(cache=True, nogil=True, inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True, nogil=True)
def _mm(A, B, out):
    """out = A B for 3 x 3 matrices (no BLAS call for a 3 x 3)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True, nogil=True)
def _mv(A, x, out):
    """out = A x for a 3 x 3 matrix."""
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]


@njit(cache=True, nogil=True)
def _segment_st(p1, q1, p2, q2):
    """`jssa.geometry.segment_parameters` for one pair of segments (the same clamped steps)."""
    d1x, d1y, d1z = q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2]
    d2x, d2y, d2z = q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2]
    rx, ry, rz = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-12
    denom = a * e - b * b
    s = 0.0
    if denom > eps:
        s = min(max((b * f - c * e) / denom, 0.0), 1.0)
    t = 0.0
    if e > eps:
        t = min(max((b * s + f) / e, 0.0), 1.0)
    s = 0.0
    if a > eps:
        s = min(max((b * t - c) / a, 0.0), 1.0)
    return s, t


@njit(cache=True, nogil=True)
def _segment_distance(p1, q1, p2, q2):
    s, t = _segment_st(p1, q1, p2, q2)
    gx = (p1[0] - p2[0]) + s * (q1[0] - p1[0]) - t * (q2[0] - p2[0])
    gy = (p1[1] - p2[1]) + s * (q1[1] - p1[1]) - t * (q2[1] - p2[1])
    gz = (p1[2] - p2[2]) + s * (q1[2] - p1[2]) - t * (q2[2] - p2[2])
    return math.sqrt(gx * gx + gy * gy + gz * gz)


@njit(cache=True, nogil=True)
def _rotation(e, angle, out):
    """Rot(e, angle) (Rodrigues), e a unit axis."""
    c, s = math.cos(angle), math.sin(angle)
    k = 1.0 - c
    x, y, z = e[0], e[1], e[2]
    out[0, 0] = c + k * x * x
    out[0, 1] = k * x * y - s * z
    out[0, 2] = k * x * z + s * y
    out[1, 0] = k * y * x + s * z
    out[1, 1] = c + k * y * y
    out[1, 2] = k * y * z - s * x
    out[2, 0] = k * z * x - s * y
    out[2, 1] = k * z * y + s * x
    out[2, 2] = c + k * z * z


# ---- the chain ------------------------------------------------------------------------------
# (the kernels write into arrays they are given: an allocation costs more than the arithmetic)
@njit(cache=True, nogil=True)
def _workspace(nj, n):
    """Scratch arrays of the chain kernels: R (nj, 3, 3), the eight (nj, 3) motion arrays O, Z, W,
    alpha, z', z'', o', o'' as one (8, nj, 3), rot and R_p R_pj (2, 3, 3), J and J' (2, 3, n)."""
    return np.empty((nj, 3, 3)), np.empty((8, nj, 3)), np.empty((2, 3, 3)), np.empty((2, 3, n))


@njit(cache=True, nogil=True)
def _placements(parent, Rp, pp, axis, v_index, q, R, O, rot):
    """World rotation R and origin O of every joint frame at q (module docstring, first line)."""
    nj = parent.shape[0]
    for i in range(3):
        O[0, i] = 0.0
        for j in range(3):
            R[0, i, j] = 1.0 if i == j else 0.0
    Rpj = rot[1]
    for j in range(1, nj):
        p = parent[j]
        _mm(R[p], Rp[j], Rpj)
        for i in range(3):
            O[j, i] = O[p, i] + R[p, i, 0] * pp[j, 0] + R[p, i, 1] * pp[j, 1] + R[p, i, 2] * pp[j, 2]
        _rotation(axis[j], q[v_index[j]], rot[0])
        _mm(Rpj, rot[0], R[j])


@njit(cache=True, nogil=True)
def _chain(parent, Rp, pp, axis, v_index, q, dq, ddq, R, motion, rot):
    """The joint frames and their motion at (q, dq, ddq) (module docstring) into R and
    motion = (O, Z, W, alpha, z', z'', o', o'')."""
    O, Z, W, Al, Zd, Zdd, Od, Odd = (motion[0], motion[1], motion[2], motion[3], motion[4], motion[5], motion[6],
                                     motion[7])
    _placements(parent, Rp, pp, axis, v_index, q, R, O, rot)
    nj = parent.shape[0]
    for i in range(8):
        for x in range(3):
            motion[i, 0, x] = 0.0
    Rpj = rot[1]
    for j in range(1, nj):
        p = parent[j]
        c = v_index[j]
        _mm(R[p], Rp[j], Rpj)
        _mv(Rpj, axis[j], Z[j])
        r0, r1, r2 = O[j, 0] - O[p, 0], O[j, 1] - O[p, 1], O[j, 2] - O[p, 2]
        v0, v1, v2 = _cross(W[p, 0], W[p, 1], W[p, 2], r0, r1, r2)               # w_p x r
        a0, a1, a2 = _cross(Al[p, 0], Al[p, 1], Al[p, 2], r0, r1, r2)            # alpha_p x r
        c0, c1, c2 = _cross(W[p, 0], W[p, 1], W[p, 2], v0, v1, v2)               # w_p x (w_p x r)
        Od[j, 0], Od[j, 1], Od[j, 2] = Od[p, 0] + v0, Od[p, 1] + v1, Od[p, 2] + v2
        Odd[j, 0], Odd[j, 1], Odd[j, 2] = Odd[p, 0] + a0 + c0, Odd[p, 1] + a1 + c1, Odd[p, 2] + a2 + c2
        for x in range(3):
            W[j, x] = W[p, x] + Z[j, x] * dq[c]
        Zd[j, 0], Zd[j, 1], Zd[j, 2] = _cross(W[j, 0], W[j, 1], W[j, 2], Z[j, 0], Z[j, 1], Z[j, 2])
        for x in range(3):
            Al[j, x] = Al[p, x] + Z[j, x] * ddq[c] + Zd[j, x] * dq[c]
        e0, e1, e2 = _cross(Al[j, 0], Al[j, 1], Al[j, 2], Z[j, 0], Z[j, 1], Z[j, 2])
        f0, f1, f2 = _cross(W[j, 0], W[j, 1], W[j, 2], Zd[j, 0], Zd[j, 1], Zd[j, 2])
        Zdd[j, 0], Zdd[j, 1], Zdd[j, 2] = e0 + f0, e1 + f1, e2 + f2


@njit(cache=True, nogil=True)
def _point(k, x0, x1, x2, support, v_index, dq, ddq, motion, Jw, out):
    """Kinematics of the world point x of body k into out = [p, v, a, drift, J (3 x n row-major)]
    (the layout of `jssa.guard.person_pairs`' capsule-end rows); Jw: scratch (2, 3, n)."""
    O, Z, Zd, Zdd, Od, Odd = motion[0], motion[1], motion[4], motion[5], motion[6], motion[7]
    n = dq.shape[0]
    nj = support.shape[0]
    J, Jd = Jw[0], Jw[1]
    for i in range(3):
        for c in range(n):
            J[i, c] = 0.0
            Jd[i, c] = 0.0
    out[0], out[1], out[2] = x0, x1, x2
    v0 = v1 = v2 = 0.0
    for j in range(1, nj):
        if not support[j, k]:
            continue
        c = v_index[j]
        J[0, c], J[1, c], J[2, c] = _cross(Z[j, 0], Z[j, 1], Z[j, 2], x0 - O[j, 0], x1 - O[j, 1], x2 - O[j, 2])
        v0 += J[0, c] * dq[c]
        v1 += J[1, c] * dq[c]
        v2 += J[2, c] * dq[c]
    a0 = a1 = a2 = 0.0
    for j in range(1, nj):
        if not support[j, k]:
            continue
        c = v_index[j]
        r0, r1, r2 = x0 - O[j, 0], x1 - O[j, 1], x2 - O[j, 2]
        rd0, rd1, rd2 = v0 - Od[j, 0], v1 - Od[j, 1], v2 - Od[j, 2]
        y0, y1, y2 = _cross(Zd[j, 0], Zd[j, 1], Zd[j, 2], r0, r1, r2)
        z0, z1, z2 = _cross(Z[j, 0], Z[j, 1], Z[j, 2], rd0, rd1, rd2)
        Jd[0, c], Jd[1, c], Jd[2, c] = y0 + z0, y1 + z1, y2 + z2
        a0 += J[0, c] * ddq[c] + Jd[0, c] * dq[c]
        a1 += J[1, c] * ddq[c] + Jd[1, c] * dq[c]
        a2 += J[2, c] * ddq[c] + Jd[2, c] * dq[c]
    j0 = j1 = j2 = 0.0
    for j in range(1, nj):
        if not support[j, k]:
            continue
        c = v_index[j]
        r0, r1, r2 = x0 - O[j, 0], x1 - O[j, 1], x2 - O[j, 2]
        rd0, rd1, rd2 = v0 - Od[j, 0], v1 - Od[j, 1], v2 - Od[j, 2]
        rdd0, rdd1, rdd2 = a0 - Odd[j, 0], a1 - Odd[j, 1], a2 - Odd[j, 2]
        y0, y1, y2 = _cross(Zdd[j, 0], Zdd[j, 1], Zdd[j, 2], r0, r1, r2)
        z0, z1, z2 = _cross(Zd[j, 0], Zd[j, 1], Zd[j, 2], rd0, rd1, rd2)
        w0, w1, w2 = _cross(Z[j, 0], Z[j, 1], Z[j, 2], rdd0, rdd1, rdd2)
        j0 += (y0 + 2.0 * z0 + w0) * dq[c] + 2.0 * Jd[0, c] * ddq[c]
        j1 += (y1 + 2.0 * z1 + w1) * dq[c] + 2.0 * Jd[1, c] * ddq[c]
        j2 += (y2 + 2.0 * z2 + w2) * dq[c] + 2.0 * Jd[2, c] * ddq[c]
    out[3], out[4], out[5] = v0, v1, v2
    out[6], out[7], out[8] = a0, a1, a2
    out[9], out[10], out[11] = j0, j1, j2
    for i in range(3):
        for c in range(n):
            out[12 + i * n + c] = J[i, c]


@njit(cache=True, nogil=True)
def _capsule_end_kinematics(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, caps, q, dq, ddq):
    """[p, v, a, drift, J] of both axis ends of the capsules `caps`: (c, 2, 12 + 3 n)."""
    n = dq.shape[0]
    R, motion, rot, Jw = _workspace(parent.shape[0], n)
    _chain(parent, Rp, pp, axis, v_index, q, dq, ddq, R, motion, rot)
    O = motion[0]
    K = np.empty((caps.shape[0], 2, 12 + 3 * n))
    for i in range(caps.shape[0]):
        c = caps[i]
        k = cap_joint[c]
        for e in range(2):
            E = cap_ends[c, e]
            x0 = R[k, 0, 0] * E[0] + R[k, 0, 1] * E[1] + R[k, 0, 2] * E[2] + O[k, 0]
            x1 = R[k, 1, 0] * E[0] + R[k, 1, 1] * E[1] + R[k, 1, 2] * E[2] + O[k, 1]
            x2 = R[k, 2, 0] * E[0] + R[k, 2, 1] * E[1] + R[k, 2, 2] * E[2] + O[k, 2]
            _point(k, x0, x1, x2, support, v_index, dq, ddq, motion, Jw, K[i, e])
    return K


def capsule_end_kinematics(chain: SerialChain, caps: np.ndarray, q, dq, ddq) -> np.ndarray:
    """[p, v, a, drift, J (3 n)] of both ends of each capsule of `caps` (indices) at (q, dq, ddq):
    (c, 2, 12 + 3 n), the rows `jssa.guard.person_pairs` interpolates."""
    return _capsule_end_kinematics(chain.parent, chain.R_placement, chain.p_placement, chain.axis, chain.v_index,
                                   chain.support, chain.capsule_joint, chain.capsule_ends,
                                   np.asarray(caps, dtype=np.int64), np.asarray(q, float), np.asarray(dq, float),
                                   np.asarray(ddq, float))


@njit(cache=True, nogil=True)
def _point_kinematics(parent, Rp, pp, axis, v_index, support, k, E, q, dq, ddq):
    """[p, v, a, drift, J (3 n)] of the point E (in joint k's frame) at (q, dq, ddq): (12 + 3 n,)."""
    n = dq.shape[0]
    R, motion, rot, Jw = _workspace(parent.shape[0], n)
    _chain(parent, Rp, pp, axis, v_index, q, dq, ddq, R, motion, rot)
    O = motion[0]
    out = np.empty(12 + 3 * n)
    x0 = R[k, 0, 0] * E[0] + R[k, 0, 1] * E[1] + R[k, 0, 2] * E[2] + O[k, 0]
    x1 = R[k, 1, 0] * E[0] + R[k, 1, 1] * E[1] + R[k, 1, 2] * E[2] + O[k, 1]
    x2 = R[k, 2, 0] * E[0] + R[k, 2, 1] * E[1] + R[k, 2, 2] * E[2] + O[k, 2]
    _point(k, x0, x1, x2, support, v_index, dq, ddq, motion, Jw, out)
    return out


def point_kinematics(chain: SerialChain, q, dq, ddq, joint_id: int, point_in_joint) -> tuple:
    """`RobotModel.point_kinematics` (eq. 10) compiled: (p, v, a, J, drift) of the point
    `point_in_joint` (m, in joint `joint_id`'s frame) at (q, dq, ddq) (rad, rad/s, rad/s^2)."""
    c = chain
    out = _point_kinematics(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.support, joint_id,
                            np.asarray(point_in_joint, dtype=float), q, dq, ddq)
    return out[0:3], out[3:6], out[6:9], out[12:].reshape(3, -1), out[9:12]


# ---- the admissible jerk box U (jssa.safety.admissible_jerk) ---------------------------------
@njit(cache=True, nogil=True)
def _admissible_jerk(q, dq, ddq, jmax, amax, tau, C, lo, hi):
    """`jssa.safety.admissible_jerk` with the joint-limit indices of `jssa.joint_limits.TickBounds`,
    whose (4, n) coefficient rows are stacked in C (8, 4, n): c_q, c_v, c_a, c_0, d_v, d_a,
    inv_gain, decay. The same operations in the same order, per joint."""
    for i in range(q.shape[0]):
        h = min(jmax[i], max((amax[i] - ddq[i]) / tau, -jmax[i]))
        l = max(-jmax[i], min((-amax[i] - ddq[i]) / tau, h))
        u = np.empty(4)
        for r in range(4):
            now = C[0, r, i] * q[i] + C[1, r, i] * dq[i] + C[2, r, i] * ddq[i] + C[3, r, i]
            free = now + C[4, r, i] * dq[i] + C[5, r, i] * ddq[i]
            u[r] = (max(now, 0.0) * C[7, r, i] - free) * C[6, r, i]
        h = max(min(h, min(u[0], u[2])), l)
        lo[i] = min(max(l, max(u[1], u[3])), h)
        hi[i] = h


class JerkBox:
    """U, the admissible jerk box of one robot's limits at one tau (`jssa.safety.admissible_jerk`
    with the joint-limit indices), compiled: `box(q, dq, ddq) -> (lo, hi)` (rad/s^3)."""

    def __init__(self, limits, tau: float):
        from .joint_limits import TickBounds
        from .safety import joint_limit_index

        b = TickBounds(limits, tau, joint_limit_index(limits))
        self.C = np.ascontiguousarray(np.stack([b.c_q, b.c_v, b.c_a, b.c_0, b.d_v, b.d_a, b.inv_gain, b.decay]),
                                      dtype=float)
        self.jmax = np.asarray(limits.jerk, dtype=float)
        self.amax = np.asarray(limits.acceleration, dtype=float)
        self.tau = float(tau)

    def __call__(self, q, dq, ddq) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.empty(q.shape[0]), np.empty(q.shape[0])
        _admissible_jerk(q, dq, ddq, self.jmax, self.amax, self.tau, self.C, lo, hi)
        return lo, hi


# ---- every robot x person pair (jssa.guard.person_pairs) ------------------------------------
@njit(cache=True, nogil=True)
def _person_pairs(K, caps, cap_radius, segs, vels, h_radii, tau, jmax):
    """Every pair of the capsules `caps` (their ends' kinematics K) with every person capsule: the
    robot capsule, the human row, the closest points M and H, the radii's sum, H's velocity,
    delta = [dp, dv, a_M], where along the robot axis M lies (s) and how fast M's jerk can move
    it, sum_c |tau J_c| jmax_c (per tau: the reach of `_guard_rows`). The prediction of a pair
    that gets a row (Delta, B J) is `_pair_prediction`'s."""
    nc, nh = K.shape[0], segs.shape[0]
    n = (K.shape[2] - 12) // 3
    m = nc * nh
    robot = np.empty(m, dtype=np.int64)
    human = np.empty(m, dtype=np.int64)
    M = np.empty((m, 3))
    H = np.empty((m, 3))
    radius = np.empty(m)
    v_H = np.empty((m, 3))
    delta = np.empty((m, 9))
    along = np.empty(m)
    reach = np.zeros(m)
    for i in range(nc):
        for h in range(nh):
            k = i * nh + h
            s, t = _segment_st(K[i, 0, 0:3], K[i, 1, 0:3], segs[h, 0], segs[h, 1])
            robot[k] = caps[i]
            human[k] = h
            along[k] = s
            radius[k] = cap_radius[caps[i]] + h_radii[h]
            for x in range(3):
                Mx = (1.0 - s) * K[i, 0, x] + s * K[i, 1, x]
                vM = (1.0 - s) * K[i, 0, 3 + x] + s * K[i, 1, 3 + x]
                aM = (1.0 - s) * K[i, 0, 6 + x] + s * K[i, 1, 6 + x]
                Hx = (1.0 - t) * segs[h, 0, x] + t * segs[h, 1, x]
                vH = (1.0 - t) * vels[h, 0, x] + t * vels[h, 1, x]
                M[k, x], H[k, x], v_H[k, x] = Mx, Hx, vH
                delta[k, x], delta[k, 3 + x], delta[k, 6 + x] = Mx - Hx, vM - vH, aM
                for c in range(n):
                    Jx = (1.0 - s) * K[i, 0, 12 + x * n + c] + s * K[i, 1, 12 + x * n + c]
                    reach[k] += abs(tau * Jx) * jmax[c]
    return robot, human, M, H, radius, v_H, delta, along, reach


@njit(cache=True, nogil=True)
def _pair_prediction(K, i, s, delta_k, tau, Delta_k, BJ_k):
    """Of the pair of robot capsule i (K's row) whose M lies at s along it: the relative state
    one tick on without the jerk, Delta_k (9,), and B J_k (9, n), the jerk's share (11)."""
    n = BJ_k.shape[1]
    t2, t3 = 0.5 * tau * tau, tau * tau * tau / 6.0
    for x in range(3):
        dp, dv, aM = delta_k[x], delta_k[3 + x], delta_k[6 + x]
        dr = (1.0 - s) * K[i, 0, 9 + x] + s * K[i, 1, 9 + x]
        Delta_k[x] = dp + tau * dv + t2 * aM + t3 * dr
        Delta_k[3 + x] = dv + tau * aM + t2 * dr
        Delta_k[6 + x] = aM + tau * dr
        for c in range(n):
            Jx = (1.0 - s) * K[i, 0, 12 + x * n + c] + s * K[i, 1, 12 + x * n + c]
            BJ_k[x, c] = t3 * Jx
            BJ_k[3 + x, c] = t2 * Jx
            BJ_k[6 + x, c] = tau * Jx


# ---- the rows (jssa.guard.jssa_rows) -------------------------------------------------------
@njit(cache=True, nogil=True)
def _jssa_rows(idx, delta, Delta, v_H, radius, BJ, phi, d, d_dot, d_min, l1, l2, eta, kappa, credit_robot,
               rate_closing, tau, rho_min, L, S, barrier=-1.0):
    """`jssa.guard.jssa_rows` (the switching bound of `batch_index_bound`, then the row of
    `index_times_distance` and `linearized_constraint`) of the pairs idx, into the rows of L, S.
    `barrier` = gamma in (0, 1]: the CBF's bound (1 - gamma) phi instead (`jssa.baselines.CBFFilter`)."""
    n = BJ.shape[2]
    grad = np.empty(9)
    for row in range(idx.shape[0]):
        k = idx[row]
        # the switching bound (jssa.guard.batch_index_bound)
        ref = phi[k]
        if credit_robot:
            px, py, pz = delta[k, 0] - tau * v_H[k, 0], delta[k, 1] - tau * v_H[k, 1], delta[k, 2] - tau * v_H[k, 2]
            vx, vy, vz = delta[k, 3], delta[k, 4], delta[k, 5]
            ax, ay, az = delta[k, 6], delta[k, 7], delta[k, 8]
            rho = max(math.sqrt(px * px + py * py + pz * pz), rho_min)
            hd = (px * vx + py * vy + pz * vz) / rho
            hdd = (vx * vx + vy * vy + vz * vz + px * ax + py * ay + pz * az - hd * hd) / rho
            dh = rho - radius[k]
            ref = min(phi[k], d_min * d_min - dh * dh - l1 * hd - l2 * hdd)
        fall = max(eta * tau, kappa * tau * phi[k])
        if rate_closing:
            if d[k] <= d_min:
                t_close = 0.0
            elif d_dot[k] >= 0.0:
                t_close = math.inf
            else:
                t_close = (d[k] - d_min) / -d_dot[k]
            if t_close <= tau:
                fall = max(fall, phi[k])
            elif not math.isinf(t_close):
                fall = max(fall, phi[k] * tau / t_close)
            else:
                fall = max(fall, 0.0 * phi[k])
        b = 0.0 if phi[k] <= 0.0 else max(0.0, ref - fall)
        if barrier >= 0.0:
            b = (1.0 - barrier) * phi[k]
        # the row (index_times_distance and linearized_constraint)
        dpx, dpy, dpz = Delta[k, 0], Delta[k, 1], Delta[k, 2]
        dvx, dvy, dvz = Delta[k, 3], Delta[k, 4], Delta[k, 5]
        dax, day, daz = Delta[k, 6], Delta[k, 7], Delta[k, 8]
        rho = max(math.sqrt(dpx * dpx + dpy * dpy + dpz * dpz), rho_min)
        dd = rho - radius[k]
        w = dpx * dvx + dpy * dvy + dpz * dvz
        w_rho2 = w / (rho * rho)
        margin = d_min * d_min - dd * dd
        value = margin * rho - l1 * w - l2 * (dvx * dvx + dvy * dvy + dvz * dvz + dpx * dax + dpy * day + dpz * daz
                                             - w * w_rho2)
        dw = 2.0 * l2 * w_rho2 - l1
        cp = (margin - 2.0 * dd * rho - 2.0 * l2 * w * w_rho2 / rho) / rho
        grad[0] = cp * dpx + dw * dvx - l2 * dax
        grad[1] = cp * dpy + dw * dvy - l2 * day
        grad[2] = cp * dpz + dw * dvz - l2 * daz
        grad[3] = dw * dpx - 2.0 * l2 * dvx
        grad[4] = dw * dpy - 2.0 * l2 * dvy
        grad[5] = dw * dpz - 2.0 * l2 * dvz
        grad[6] = -l2 * dpx
        grad[7] = -l2 * dpy
        grad[8] = -l2 * dpz
        S[row] = value - b * rho
        br = b / rho
        grad[0] -= br * dpx
        grad[1] -= br * dpy
        grad[2] -= br * dpz
        for c in range(n):
            acc = 0.0
            for i in range(9):
                acc += grad[i] * BJ[k, i, c]
            L[row, c] = -acc


@njit(cache=True, nogil=True)
def _critical_row(parent, Rp, pp, axis, v_index, support, k, E, q, dq, ddq, H, v_H, radius, P, credit_robot,
                  rate_closing):
    """`jssa.safety.JSSAFilter.constraint_row` of one pair, the point E of body k against the
    agent point H moving at v_H: [L (n) | S | phi | d-dot | d-ddot | delta (9)]."""
    K = _point_kinematics(parent, Rp, pp, axis, v_index, support, k, E, q, dq, ddq)
    return _row_of_point(K, dq.shape[0], H, v_H, radius, P, credit_robot, rate_closing)


@njit(cache=True, nogil=True)
def _row_of_point(K, n, H, v_H, radius, P, credit_robot, rate_closing):
    """`_critical_row` from the robot point's kinematics K = [p, v, a, drift, J] (12 + 3 n)."""
    d_min, l1, l2, eta, kappa, tau, rho_min = P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    delta = np.empty((1, 9))
    Delta = np.empty((1, 9))
    BJ = np.empty((1, 9, n))
    t2, t3 = 0.5 * tau * tau, tau * tau * tau / 6.0
    for x in range(3):
        dp, dv, aM, dr = K[x] - H[x], K[3 + x] - v_H[x], K[6 + x], K[9 + x]
        delta[0, x], delta[0, 3 + x], delta[0, 6 + x] = dp, dv, aM
        Delta[0, x] = dp + tau * dv + t2 * aM + t3 * dr          # (11): A^C M_k + B^C drift - H_{k+1}
        Delta[0, 3 + x] = dv + tau * aM + t2 * dr
        Delta[0, 6 + x] = aM + tau * dr
        for c in range(n):
            Jx = K[12 + x * n + c]
            BJ[0, x, c], BJ[0, 3 + x, c], BJ[0, 6 + x, c] = t3 * Jx, t2 * Jx, tau * Jx
    fig = np.empty((4, 1))
    _, fig[0, 0], fig[1, 0], fig[2, 0] = _derivatives(delta[0, 0], delta[0, 1], delta[0, 2], delta[0, 3], delta[0, 4],
                                                      delta[0, 5], delta[0, 6], delta[0, 7], delta[0, 8], radius,
                                                      rho_min)
    d, d_dot, d_ddot = fig[0, 0], fig[1, 0], fig[2, 0]
    fig[3, 0] = d_min * d_min - d * d - l1 * d_dot - l2 * d_ddot          # (6)
    out = np.empty(n + 13)
    radii = np.full(1, radius)
    vh = np.empty((1, 3))
    vh[0, 0], vh[0, 1], vh[0, 2] = v_H[0], v_H[1], v_H[2]
    L = out[:n].reshape(1, n)
    S = out[n:n + 1]
    _jssa_rows(np.zeros(1, dtype=np.int64), delta, Delta, vh, radii, BJ, fig[3], fig[0], fig[1], d_min, l1, l2, eta,
               kappa, credit_robot, rate_closing, tau, rho_min, L, S, P[7])
    out[n + 1], out[n + 2], out[n + 3] = fig[3, 0], d_dot, d_ddot
    out[n + 4:] = delta[0]
    return out


class CompiledRow:
    """`jssa.safety.JSSAFilter.constraint_row` compiled, for one chain and index parameters p at
    one tau: `row(q, dq, ddq, pair) -> (L, S, phi, d-dot, d-ddot, delta)` for the CriticalPair
    `pair` (the switching bound of `index_bound` with p's credit and rate; with `barrier` = gamma,
    the CBF's (1 - gamma) phi)."""

    def __init__(self, chain: SerialChain, p, tau: float, barrier: float | None = None):
        self.chain = chain
        self.P = np.array([p.d_min, p.lambda1, p.lambda2, p.eta, p.kappa, tau, RHO_MIN,
                           -1.0 if barrier is None else barrier])
        self.credit_robot, self.rate_closing = p.credit == "robot", p.rate == "closing"

    def __call__(self, q, dq, ddq, pair) -> tuple:
        c = self.chain
        out = _critical_row(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.support, pair.joint_id,
                            np.asarray(pair.point_in_joint, dtype=float), q, dq, ddq,
                            np.asarray(pair.agent_point, dtype=float), np.asarray(pair.agent_velocity, dtype=float),
                            float(pair.radius_sum), self.P, self.credit_robot, self.rate_closing)
        n = dq.shape[0]
        return out[:n], float(out[n]), float(out[n + 1]), float(out[n + 2]), float(out[n + 3]), out[n + 4:]


# ---- the braking shield (jssa.shield, jssa.braking) ------------------------------------------
@njit(cache=True, nogil=True)
def _brake_phases(v, a, A, J):
    """`jssa.braking.brake_profile` of one joint: (sign, a normalised, t1, t2, t3)."""
    vz = v + a * abs(a) / (2.0 * J)
    sign = 1.0 if vz >= 0.0 else -1.0
    vn = sign * v
    an = max(min(sign * a, A), -A)
    ap = -math.sqrt(max(J * vn + 0.5 * an * an, 0.0))
    t2 = 0.0
    if ap < -A:
        ap = -A
        t2 = max((vn + an * an / (2.0 * J) - A * A / J) / A, 0.0)
    t1 = max((an - ap) / J, 0.0)
    t3 = -ap / J
    if abs(vz) < 1e-12:
        t1 = abs(an) / J
        if an < 0.0:
            sign = -sign
        t2 = 0.0
        t3 = 0.0
        an = abs(an)      # the ramp runs in the flipped frame, where a >= 0
    return sign, an, t1, t2, t3


@njit(cache=True, nogil=True)
def _brake_position(p, v, sign, an, t1, t2, t3, J, t):
    """Position of one joint t (s) into its brake (`BrakeProfile.state_at`)."""
    v0, a0 = sign * v, an
    x1 = min(t, t1)
    p1 = v0 * x1 + 0.5 * a0 * x1 * x1 - J * x1 ** 3 / 6.0
    v1 = v0 + a0 * x1 - 0.5 * J * x1 * x1
    a1 = a0 - J * x1
    x2 = min(max(t - t1, 0.0), t2)
    p2 = p1 + v1 * x2 + 0.5 * a1 * x2 * x2
    v2 = v1 + a1 * x2
    x3 = min(max(t - t1 - t2, 0.0), t3)
    p3 = p2 + v2 * x3 + 0.5 * a1 * x3 * x3 + J * x3 ** 3 / 6.0
    return p + sign * p3


@njit(cache=True, nogil=True)
def _stopping_distance(v, a, A, J):
    t1 = max(a + A, 0.0) / J
    v1 = max(v + a * t1 - 0.5 * J * t1 * t1, 0.0)
    v_peak = v + max(a, 0.0) ** 2 / (2.0 * J)
    return v_peak * t1 + v1 * v1 / (2.0 * A) + v1 * A / (2.0 * J)


@njit(cache=True, nogil=True)
def _clearance(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, qs, times, segs, vels,
               h_radii, use_velocity, per_h, cap):
    """`BrakingShield.clearance`: the smallest movable-capsule x person surface distance over the
    postures qs at the times, the people held still and (use_velocity) moved on at vels; per_h
    (n_h,) receives the smallest per person capsule. Distances of `cap` (m) or more are reported as
    cap, and a pair whose axes' midpoints are that far apart beyond their half lengths is not
    computed (cap = inf: every distance exact)."""
    nj = parent.shape[0]
    R = np.empty((nj, 3, 3))
    O = np.empty((nj, 3))
    rot = np.empty((2, 3, 3))
    a = np.empty(3)
    b = np.empty(3)
    ha = np.empty(3)
    hb = np.empty(3)
    worst = math.inf
    for h in range(segs.shape[0]):
        per_h[h] = math.inf
    for s in range(qs.shape[0]):
        _placements(parent, Rp, pp, axis, v_index, qs[s], R, O, rot)
        for i in range(movable.shape[0]):
            c = movable[i]
            k = cap_joint[c]
            _mv(R[k], cap_ends[c, 0], a)
            _mv(R[k], cap_ends[c, 1], b)
            a += O[k]
            b += O[k]
            half_a = 0.5 * math.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2 + (b[2] - a[2]) ** 2)
            for h in range(segs.shape[0]):
                for moved in range(2 if use_velocity else 1):
                    for x in range(3):
                        ha[x] = segs[h, 0, x] + (times[s] * vels[h, 0, x] if moved else 0.0)
                        hb[x] = segs[h, 1, x] + (times[s] * vels[h, 1, x] if moved else 0.0)
                    d = cap
                    if cap < math.inf:   # |midpoints| - half lengths - radii bounds the distance below
                        m2 = 0.0
                        l2 = 0.0
                        for x in range(3):
                            m2 += (0.5 * (a[x] + b[x] - ha[x] - hb[x])) ** 2
                            l2 += (hb[x] - ha[x]) ** 2
                        if math.sqrt(m2) - half_a - 0.5 * math.sqrt(l2) - robot_radii[i] - h_radii[h] - 1e-9 < cap:
                            d = min(_segment_distance(a, b, ha, hb) - robot_radii[i] - h_radii[h], cap)
                    else:
                        d = _segment_distance(a, b, ha, hb) - robot_radii[i] - h_radii[h]
                    per_h[h] = min(per_h[h], d)
                    worst = min(worst, d)
    return worst


@njit(cache=True, nogil=True)
def _brake_clearance(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, reach, amax, jmax,
                     fractions, q, dq, ddq, segs, vels, h_radii, d_person, v_human, need, per_h, cap):
    """`BrakingShield.brake_clearance`: the clearance along the brake from (q, dq, ddq), inf when
    it cannot come near `need`; per_h (n_h,) the same per person capsule; distances of `cap` or
    more reported as cap (`_clearance`)."""
    n = q.shape[0]
    sign = np.empty(n)
    an = np.empty(n)
    t1 = np.empty(n)
    t2 = np.empty(n)
    t3 = np.empty(n)
    T = 0.0
    travel = 0.0
    for j in range(n):
        sign[j], an[j], t1[j], t2[j], t3[j] = _brake_phases(dq[j], ddq[j], amax[j], jmax[j])
        T = max(T, t1[j] + t2[j] + t3[j])
        fwd = _stopping_distance(max(dq[j], 0.0), ddq[j], amax[j], jmax[j])
        back = _stopping_distance(max(-dq[j], 0.0), -ddq[j], amax[j], jmax[j])
        travel += reach[j] * max(fwd, back)
    if d_person - travel - v_human * T > need:
        for h in range(segs.shape[0]):
            per_h[h] = math.inf
        return math.inf
    ns = fractions.shape[0]
    times = np.empty(ns)
    qs = np.empty((ns, n))
    for s in range(ns):
        times[s] = T * fractions[s]
        for j in range(n):
            qs[s, j] = _brake_position(q[j], dq[j], sign[j], an[j], t1[j], t2[j], t3[j], jmax[j], times[s])
    return _clearance(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, qs, times, segs, vels,
                      h_radii, True, per_h, cap)


@njit(cache=True, nogil=True)
def _capsule_segments(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, qs):
    """World ends of the capsules `movable` at each posture of qs: (m, c, 2, 3)."""
    nj = parent.shape[0]
    R = np.empty((nj, 3, 3))
    O = np.empty((nj, 3))
    rot = np.empty((2, 3, 3))
    out = np.empty((qs.shape[0], movable.shape[0], 2, 3))
    for s in range(qs.shape[0]):
        _placements(parent, Rp, pp, axis, v_index, qs[s], R, O, rot)
        for i in range(movable.shape[0]):
            k = cap_joint[movable[i]]
            for e in range(2):
                _mv(R[k], cap_ends[movable[i], e], out[s, i, e])
                out[s, i, e] += O[k]
    return out


@njit(cache=True, nogil=True)
def _plan_postures(x0, jerks, tau, c3, every):
    """The positions of `jssa.jpc.rollout` (the same running sums) after ticks 0, every,
    2 every, ... and the last: (samples, n)."""
    K, n = jerks.shape
    S = (K - 1) // every + 1 + (1 if (K - 1) % every else 0)
    qs = np.empty((S, n))
    half_tau2 = 0.5 * tau * tau
    for j in range(n):
        p0, v0, a0 = x0[0, j], x0[1, j], x0[2, j]
        C = V = P = 0.0     # the running sums: of the jerks, the velocity and the position increments
        a_prev, v_prev = a0, v0
        s = 0
        sample = 0          # the next multiple of every (no integer division in the loop)
        for k in range(K):
            u = jerks[k, j]
            C += u
            a = a0 + tau * C
            V += tau * a_prev + half_tau2 * u
            v = v0 + V
            P += tau * v_prev + half_tau2 * a_prev + c3 * u
            a_prev, v_prev = a, v
            if k == sample or k == K - 1:
                qs[s, j] = p0 + P
                s += 1
                if k == sample:
                    sample += every
    return qs


@njit(cache=True, nogil=True)
def _plan_clearance(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, cap_reach, x0, jerks,
                    tau, c3, every, segs, h_radii, enough, stop_early):
    """`BrakingShield.plan_clearance`: the smallest movable-capsule x person distance at the
    postures of `_plan_postures`, the people held still.

    A capsule's distances are computed again only where they could come below min(the minimum so
    far, enough): since its last computed posture q_c its axis points moved at most
    sum_j cap_reach[c, j] |q_j - q_c,j|, so its distances are at least their last minimum minus
    that. With enough = inf the minimum is the reference's. With `stop_early` the caller asks only
    whether it is below `enough`: the search stops at the first distance below it (returned), and
    a minimum >= enough may come back as any value >= enough (its capsules skipped)."""
    qs = _plan_postures(x0, jerks, tau, c3, every)
    S, n = qs.shape
    nj = parent.shape[0]
    nc, nh = movable.shape[0], segs.shape[0]
    R = np.empty((nj, 3, 3))
    O = np.empty((nj, 3))
    rot = np.empty((2, 3, 3))
    ea = np.empty(3)
    eb = np.empty(3)
    last_q = np.empty((nc, n))
    last_d = np.full(nc, math.inf)
    done = np.zeros(nc, dtype=np.bool_)
    need = np.zeros(nc, dtype=np.bool_)
    worst = math.inf
    for s in range(S):
        q = qs[s]
        level = min(worst, enough)
        any_need = False
        for i in range(nc):
            need[i] = not done[i]
            if done[i]:
                travel = 0.0
                for j in range(n):
                    travel += cap_reach[i, j] * abs(q[j] - last_q[i, j])
                need[i] = not (last_d[i] - (travel * (1.0 + 1e-9) + 1e-12) >= level)
            any_need |= need[i]
        if not any_need:
            continue
        _placements(parent, Rp, pp, axis, v_index, q, R, O, rot)
        for i in range(nc):
            if not need[i]:
                continue
            c = movable[i]
            kj = cap_joint[c]
            _mv(R[kj], cap_ends[c, 0], ea)
            _mv(R[kj], cap_ends[c, 1], eb)
            ea += O[kj]
            eb += O[kj]
            d_c = math.inf
            for h in range(nh):
                d_c = min(d_c, _segment_distance(ea, eb, segs[h, 0], segs[h, 1]) - robot_radii[i] - h_radii[h])
            worst = min(worst, d_c)
            if stop_early and worst < enough:
                return worst
            last_d[i] = d_c
            done[i] = True
            for j in range(n):
                last_q[i, j] = q[j]
    return worst


def capsule_reach(chain: SerialChain, capsules: np.ndarray) -> np.ndarray:
    """(c, nv): per capsule of `capsules` (indices) and joint (velocity index), an upper bound (m)
    of the distance from the joint's axis to any point of the capsule's axis: the offsets of the
    joints from it to the capsule's joint plus the capsule's farther end; 0 for a joint that does
    not move it. Turning joint j by dq_j moves no axis point further than this times |dq_j|."""
    out = np.zeros((len(capsules), chain.nv))
    offset = np.linalg.norm(chain.p_placement, axis=1)
    for row, c in enumerate(np.asarray(capsules, dtype=np.int64).tolist()):
        k = int(chain.capsule_joint[c])
        end = float(np.linalg.norm(chain.capsule_ends[c], axis=1).max())
        for j in range(1, len(chain.parent)):
            if not chain.support[j, k]:
                continue
            path = [i for i in range(1, len(chain.parent)) if i != j and chain.support[i, k] and chain.support[j, i]]
            out[row, chain.v_index[j]] = float(offset[path].sum()) + end
    return out


class CompiledShieldKernels:
    """The shield's brake path and clearance through the compiled kernels, for one chain and its
    movable capsules (indices)."""

    def __init__(self, chain: SerialChain, movable: np.ndarray):
        self.chain = chain
        self.movable = np.asarray(movable, dtype=np.int64)
        self.robot_radii = chain.capsule_radius[self.movable]
        c = chain
        self._chain_args = (c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.capsule_joint, c.capsule_ends,
                            self.movable)
        self.cap_reach = capsule_reach(chain, self.movable)

    def segments(self, qs: np.ndarray) -> np.ndarray:
        return _capsule_segments(*self._chain_args, np.ascontiguousarray(qs, dtype=float))

    def clearance(self, qs, times, human_segments, human_velocity, human_radii) -> float:
        segs = np.ascontiguousarray(human_segments, dtype=float)
        vels = segs if human_velocity is None else np.ascontiguousarray(human_velocity, dtype=float)
        return _clearance(*self._chain_args, self.robot_radii, np.ascontiguousarray(qs, dtype=float),
                          np.asarray(times, dtype=float), segs, vels, np.asarray(human_radii, dtype=float),
                          human_velocity is not None, np.empty(len(segs)), math.inf)

    def plan_clearance(self, x0, jerks, tau: float, every: int, human_segments, human_radii,
                       enough: float | None = None) -> float:
        return _plan_clearance(*self._chain_args, self.robot_radii, self.cap_reach, np.ascontiguousarray(x0, dtype=float),
                               np.ascontiguousarray(jerks, dtype=float), float(tau), tau ** 3 / 6.0, int(every),
                               np.ascontiguousarray(human_segments, dtype=float), np.asarray(human_radii, dtype=float),
                               math.inf if enough is None else float(enough), enough is not None)

    def brake_clearance(self, reach, amax, jmax, fractions, q, dq, ddq, human_segments, human_velocity, human_radii,
                        d_person: float, v_human: float, need: float, per_h: np.ndarray | None = None) -> float:
        """The clearance along the brake (m); `per_h` (n_h,), if given, receives it per person capsule."""
        segs = np.ascontiguousarray(human_segments, dtype=float)
        return _brake_clearance(*self._chain_args, self.robot_radii, reach, amax, jmax, fractions, q, dq, ddq, segs,
                                np.ascontiguousarray(human_velocity, dtype=float), np.asarray(human_radii, dtype=float),
                                d_person, v_human, need, np.empty(len(segs)) if per_h is None else per_h, math.inf)


# ---- the tool's position IK (jssa.robot.RobotModel.inverse_kinematics_position) --------------
@njit(cache=True, nogil=True)
def _tool_ik(parent, Rp, pp, axis, v_index, support, tool_joint, tool_point, lo, hi, target, q0, iters, tol):
    """`RobotModel.inverse_kinematics_position`: damped least squares on the tool point's
    position, the Jacobian's columns z_j x (p - o_j) (pinocchio's LOCAL_WORLD_ALIGNED frame
    Jacobian, linear rows), clamped to [lo, hi]. Returns (q, residual in m)."""
    nj, n = parent.shape[0], q0.shape[0]
    R = np.empty((nj, 3, 3))
    O = np.empty((nj, 3))
    rot = np.empty((2, 3, 3))
    p = np.empty(3)
    z = np.empty(3)
    err = np.empty(3)
    J = np.zeros((3, n))
    A = np.empty((3, 3))
    y = np.empty(3)
    q = q0.copy()
    err_norm = math.inf
    for it in range(iters + 1):
        _placements(parent, Rp, pp, axis, v_index, q, R, O, rot)
        _mv(R[tool_joint], tool_point, p)
        p += O[tool_joint]
        for x in range(3):
            err[x] = target[x] - p[x]
        err_norm = math.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
        if it == iters or err_norm < tol:   # (after the last step: its residual, as the reference's)
            break
        for j in range(1, nj):
            c = v_index[j]
            if not support[j, tool_joint]:
                for x in range(3):
                    J[x, c] = 0.0
                continue
            _mv(R[j], axis[j], z)
            J[0, c], J[1, c], J[2, c] = _cross(z[0], z[1], z[2], p[0] - O[j, 0], p[1] - O[j, 1], p[2] - O[j, 2])
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for c in range(n):
                    acc += J[a, c] * J[b, c]
                A[a, b] = acc + 1e-4 if a == b else acc     # J J' + damping
            y[a] = err[a]
        for c in range(3):          # A y = err: Gaussian elimination, partial pivoting
            piv = c
            for r in range(c + 1, 3):
                if abs(A[r, c]) > abs(A[piv, c]):
                    piv = r
            if piv != c:
                for x in range(3):
                    A[c, x], A[piv, x] = A[piv, x], A[c, x]
                y[c], y[piv] = y[piv], y[c]
            for r in range(c + 1, 3):
                f = A[r, c] / A[c, c]
                for x in range(c, 3):
                    A[r, x] -= f * A[c, x]
                y[r] -= f * y[c]
        for c in range(2, -1, -1):
            acc = y[c]
            for x in range(c + 1, 3):
                acc -= A[c, x] * y[x]
            y[c] = acc / A[c, c]
        for c in range(n):
            step = J[0, c] * y[0] + J[1, c] * y[1] + J[2, c] * y[2]
            q[c] = min(max(q[c] + step, lo[c]), hi[c])
    return q, err_norm


@njit(cache=True, nogil=True)
def _tool_position(parent, Rp, pp, axis, v_index, tool_joint, tool_point, q):
    """The tool tip's world position at q (m): R_j p + o_j of its joint j."""
    nj = parent.shape[0]
    R, O = np.empty((nj, 3, 3)), np.empty((nj, 3))
    _placements(parent, Rp, pp, axis, v_index, q, R, O, np.empty((2, 3, 3)))
    out = np.empty(3)
    _mv(R[tool_joint], tool_point, out)
    for i in range(3):
        out[i] += O[tool_joint, i]
    return out


class CompiledToolIK:
    """The tool's position IK of one robot through `_tool_ik`, and its forward kinematics
    (`position`, `RobotModel.tool_position`)."""

    def __init__(self, robot, chain: SerialChain):
        frame = robot.model.frames[robot.tool_frame_id]
        self.chain = chain
        self.tool_joint = int(frame.parentJoint)
        self.tool_point = np.array(frame.placement.translation, dtype=float)
        self.lo = np.asarray(robot.limits.lower, dtype=float)
        self.hi = np.asarray(robot.limits.upper, dtype=float)

    def position(self, q) -> np.ndarray:
        """The tool tip's world position at q (m)."""
        c = self.chain
        return _tool_position(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, self.tool_joint,
                              self.tool_point, np.asarray(q, dtype=float))

    def __call__(self, target, q0, iters: int = 100, tol: float = 1e-4) -> tuple[np.ndarray, float]:
        c = self.chain
        return _tool_ik(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.support, self.tool_joint,
                        self.tool_point, self.lo, self.hi, np.asarray(target, dtype=float),
                        np.asarray(q0, dtype=float), int(iters), float(tol))


_TOOL_IK: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def tool_ik(robot) -> "CompiledToolIK | None":
    """The compiled tool IK of `robot` (made once per robot), None when its chain has no compiled
    path (`SerialChain.from_robot`) or numba is missing."""
    if not available():
        return None
    if robot not in _TOOL_IK:
        chain = SerialChain.from_robot(robot)
        _TOOL_IK[robot] = None if chain is None else CompiledToolIK(robot, chain)
    return _TOOL_IK[robot]


# ---- every robot x agent distance (jssa.geometry.DistanceModel.critical_pair) ----------------
PERSON, BOX, CAPSULE = 0, 1, 2
"""The kinds of agent of a pair (`pair_distances`): a person's capsule, a static box, a static capsule."""
COAL_ANSWERS = -2.0
"""`PairTable` row[7] of a box pair that coal answers (`jssa.geometry.DistanceModel`): the robot's
axis reaches into the box (the signed distance is coal's penetration depth), or a movable capsule's
axis lies parallel to the box's closest face within FLAT (the closest point is not unique: coal's
choice is kept, so that both backends guard the same point; a capsule no joint moves has the same
row at every point of its axis)."""
FLAT = 1e-9
"""m: an axis whose distance to a box varies less than this along a piece of it at the least
distance lies parallel to the box's face (coal's GJK, at its tolerance of 1e-9, may answer any
point of that piece)."""


@njit(cache=True, nogil=True)
def _segment_box(a, b, lo, hi):
    """The closest point of segment [a, b] to the axis-aligned box [lo, hi]: (s, g, flat) with the
    point a + s (b - a), g its distance to the box (0: the segment reaches into the box) and flat
    whether the distance stays within FLAT of g along a whole piece (below) at that distance: the
    closest point is not unique. The squared distance is convex and piecewise quadratic in s, its
    pieces split where the point crosses a face's plane: the exact minimum of each piece, the least
    of them."""
    cuts = np.empty(8)
    cuts[0], cuts[1] = 0.0, 1.0
    n = 2
    for i in range(3):
        di = b[i] - a[i]
        if di != 0.0:
            for bound in (lo[i], hi[i]):
                s = (bound - a[i]) / di
                if 0.0 < s < 1.0:
                    cuts[n] = s
                    n += 1
    cuts = np.sort(cuts[:n])
    low = np.empty(n - 1)    # per piece: its least squared distance and the larger of its ends'
    top = np.empty(n - 1)
    best, best_s = np.inf, 0.0
    for j in range(n - 1):
        s0, s1 = cuts[j], cuts[j + 1]
        mid = 0.5 * (s0 + s1)
        num, den = 0.0, 0.0
        for i in range(3):   # the faces the piece's points lie outside of
            di = b[i] - a[i]
            p = a[i] + mid * di
            if p < lo[i]:
                num += di * (a[i] - lo[i])
                den += di * di
            elif p > hi[i]:
                num += di * (a[i] - hi[i])
                den += di * di
        s = s0 if den == 0.0 else min(max(-num / den, s0), s1)
        low[j] = _box_gap2(a, b, lo, hi, s)
        top[j] = max(_box_gap2(a, b, lo, hi, s0), _box_gap2(a, b, lo, hi, s1)) if s1 > s0 else np.inf
        if low[j] < best:
            best, best_s = low[j], s
    g = math.sqrt(best)
    flat = False
    for j in range(n - 1):
        flat = flat or (math.sqrt(low[j]) - g < 1e-15 and math.sqrt(top[j]) - g < FLAT)
    return best_s, g, flat


@njit(cache=True, nogil=True)
def _box_gap2(a, b, lo, hi, s):
    """The squared distance of a + s (b - a) to the box [lo, hi]."""
    f = 0.0
    for i in range(3):
        p = a[i] + s * (b[i] - a[i])
        if p < lo[i]:
            f += (lo[i] - p) ** 2
        elif p > hi[i]:
            f += (p - hi[i]) ** 2
    return f


@njit(cache=True, nogil=True)
def _pair_distances(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, cap_radius, cap_movable, q, pair_robot,
                    pair_kind, pair_agent, segs, h_radii, fixtures, fixture_radius):
    nj, np_ = parent.shape[0], pair_robot.shape[0]
    R = np.empty((nj, 3, 3))
    O = np.empty((nj, 3))
    _placements(parent, Rp, pp, axis, v_index, q, R, O, np.empty((2, 3, 3)))
    out = np.empty((np_, 11))    # d, M, H, t, M in its joint's frame
    a = np.empty(3)
    b = np.empty(3)
    last = -1
    for k in range(np_):
        c, kind, g = pair_robot[k], pair_kind[k], pair_agent[k]
        j = cap_joint[c]
        if c != last:
            _mv(R[j], cap_ends[c, 0], a)
            _mv(R[j], cap_ends[c, 1], b)
            a += O[j]
            b += O[j]
            last = c
        row = out[k]
        if kind == BOX:
            s, gap, flat = _segment_box(a, b, fixtures[g, 0], fixtures[g, 1])
            for x in range(3):
                row[1 + x] = a[x] + s * (b[x] - a[x])
                row[4 + x] = min(max(row[1 + x], fixtures[g, 0, x]), fixtures[g, 1, x])
            row[0] = gap - cap_radius[c]
            row[7] = COAL_ANSWERS if gap == 0.0 or (flat and cap_movable[c]) else -1.0
        else:
            ends = segs[g] if kind == PERSON else fixtures[g]
            s, t = _segment_st(a, b, ends[0], ends[1])
            g2 = 0.0
            for x in range(3):
                row[1 + x] = a[x] + s * (b[x] - a[x])
                row[4 + x] = ends[0, x] + t * (ends[1, x] - ends[0, x])
                g2 += (row[1 + x] - row[4 + x]) ** 2
            row[0] = math.sqrt(g2) - cap_radius[c] - (h_radii[g] if kind == PERSON else fixture_radius[g])
            row[7] = t if kind == PERSON else -1.0
        for x in range(3):   # M in its joint's frame: R_j' (M - o_j)
            row[8 + x] = (R[j, 0, x] * (row[1] - O[j, 0]) + R[j, 1, x] * (row[2] - O[j, 1])
                          + R[j, 2, x] * (row[3] - O[j, 2]))
    return out


class PairTable:
    """Every robot capsule x agent pair of a `jssa.geometry.DistanceModel` for the kernel: per pair
    its robot capsule, the kind of its agent (PERSON, BOX, CAPSULE), the agent's row (a person
    capsule's, or a fixture's) and radius; the fixtures as (lo, hi) corners (a box) or axis ends (a
    capsule)."""

    def __init__(self, chain: SerialChain, movable, pair_robot, pair_kind, pair_agent, pair_radius, fixtures,
                 fixture_radius):
        self.chain = chain
        self.pair_radius = np.ascontiguousarray(pair_radius, dtype=float)   # per pair: the agent's radius
        self.movable = np.ascontiguousarray(movable, dtype=np.bool_)   # per capsule (`jssa.geometry.movable_capsules`)
        self.pair_robot = np.ascontiguousarray(pair_robot, dtype=np.int64)
        self.pair_kind = np.ascontiguousarray(pair_kind, dtype=np.int64)
        self.pair_agent = np.ascontiguousarray(pair_agent, dtype=np.int64)
        self.fixtures = np.ascontiguousarray(np.reshape(fixtures, (-1, 2, 3)), dtype=float)
        self.fixture_radius = np.ascontiguousarray(fixture_radius, dtype=float).reshape(-1)
        self.every_pair = np.ones(len(self.pair_robot), dtype=np.bool_)   # the mask of no choice
        # the chain's and the table's arrays, the first arguments of every one-kernel tick
        self.tick_args = (chain.parent, chain.R_placement, chain.p_placement, chain.axis, chain.v_index, chain.support,
                          chain.capsule_joint, chain.capsule_ends, chain.capsule_radius, self.movable, self.pair_robot,
                          self.pair_kind, self.pair_agent, self.pair_radius, self.fixtures, self.fixture_radius)

    def __call__(self, q, human_segments: np.ndarray, human_radii: np.ndarray) -> np.ndarray:
        """Every pair at q, row k for pair k: [d, M, H, t, E]: the surface distance (m), the closest
        points M on the robot capsule's axis and H on the agent (its axis, or the box's surface),
        H's place t in [0, 1] along a person's axis (-1 for a fixture; COAL_ANSWERS for a box pair
        whose d, M and H are coal's to take), and M in its joint's frame. The closed-form closest points of two axes (`jssa.geometry.segment_parameters`) and
        of an axis and a box (`_segment_box`): coal's distances to about 1e-10."""
        c = self.chain
        return _pair_distances(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.capsule_joint,
                               c.capsule_ends, c.capsule_radius, self.movable, q, self.pair_robot, self.pair_kind,
                               self.pair_agent, human_segments, human_radii, self.fixtures, self.fixture_radius)

    def critical(self, q, human_segments: np.ndarray, human_velocity: np.ndarray, human_radii: np.ndarray,
                 among: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, closest): every pair as `__call__` gives them, and the closest of the pairs where
        `among` (bool per pair) holds, as laid out by `_closest` (closest[0] = -1: a box pair that
        coal answers, nothing else computed)."""
        c = self.chain
        return _critical_pair(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.capsule_joint,
                              c.capsule_ends, c.capsule_radius, self.movable, q, self.pair_robot, self.pair_kind,
                              self.pair_agent, self.pair_radius, human_segments, human_velocity, human_radii,
                              self.fixtures, self.fixture_radius, among)


@njit(cache=True, nogil=True)
def _closest(rows, among, pair_robot, pair_kind, pair_agent, pair_radius, cap_radius, vels, out):
    """The closest pair k of the pairs where `among` holds, into out (10,): [k, v_H, the robot's
    surface point M + r_robot n, the agent's H - r_agent n], n the unit normal from M to H and v_H
    a person's at H's place t on its axis (zero for a fixture); out[0] = -1 when a box pair is one
    that coal answers (COAL_ANSWERS)."""
    k = -1
    for i in range(rows.shape[0]):
        if pair_kind[i] == BOX and rows[i, 7] == COAL_ANSWERS:
            out[0] = -1.0
            return -1
        if among[i] and (k < 0 or rows[i, 0] < rows[k, 0]):
            k = i
    out[0] = k
    c = pair_robot[k]
    r_robot, r_agent = cap_radius[c], pair_radius[k]
    for x in range(3):
        out[1 + x] = 0.0
    if pair_kind[k] == PERSON:
        h, t = pair_agent[k], rows[k, 7]
        for x in range(3):
            out[1 + x] = vels[h, 0, x] + t * (vels[h, 1, x] - vels[h, 0, x])
    g0, g1, g2 = rows[k, 4] - rows[k, 1], rows[k, 5] - rows[k, 2], rows[k, 6] - rows[k, 3]
    norm = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    nx, ny, nz = (g0 / norm, g1 / norm, g2 / norm) if norm > 1e-12 else (0.0, 0.0, 1.0)
    for x, nn in ((0, nx), (1, ny), (2, nz)):
        out[4 + x] = rows[k, 1 + x] + r_robot * nn
        out[7 + x] = rows[k, 4 + x] - r_agent * nn
    return k


@njit(cache=True, nogil=True)
def _critical_pair(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, cap_radius, cap_movable, q, pair_robot,
                   pair_kind, pair_agent, pair_radius, segs, vels, h_radii, fixtures, fixture_radius, among):
    rows = _pair_distances(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, cap_radius, cap_movable, q, pair_robot,
                           pair_kind, pair_agent, segs, h_radii, fixtures, fixture_radius)
    closest = np.empty(10)
    _closest(rows, among, pair_robot, pair_kind, pair_agent, pair_radius, cap_radius, vels, closest)
    return rows, closest


# ---- the paper's single-pair tick in one kernel (jssa.safety.JSSAFilter) ---------------------
@njit(cache=True, nogil=True)
def _single_pair_tick(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, cap_radius, cap_movable,
                      pair_robot, pair_kind, pair_agent, pair_radius, fixtures, fixture_radius, q, dq, ddq, u_nom,
                      segs, vels, h_radii, among, P, credit_robot, rate_closing, jmax, amax, C):
    """Every pair (`_pair_distances`), the closest one (`_closest`), its row (`_critical_row`), U
    (`_admissible_jerk`) and the nominal jerk clipped to U: (rows, out), out as laid out by
    `SinglePairTick`; out[4 n + 7] = -1: a box pair that coal answers (nothing else computed)."""
    n = dq.shape[0]
    rows = _pair_distances(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, cap_radius, cap_movable, q, pair_robot,
                           pair_kind, pair_agent, segs, h_radii, fixtures, fixture_radius)
    out = np.empty(4 * n + 17)   # L | S | phi | d-dot | d-ddot | lo | hi | u0 | flags | |dv| | |da| | closest
    e = 4 * n + 7
    k = _closest(rows, among, pair_robot, pair_kind, pair_agent, pair_radius, cap_radius, vels, out[e:])
    if k < 0:
        return rows, out
    c = pair_robot[k]
    row = _critical_row(parent, Rp, pp, axis, v_index, support, cap_joint[c], rows[k, 8:11], q, dq, ddq, rows[k, 4:7],
                        out[e + 1:e + 4], cap_radius[c] + pair_radius[k], P, credit_robot, rate_closing)
    lo, hi, u0 = out[n + 4:2 * n + 4], out[2 * n + 4:3 * n + 4], out[3 * n + 4:4 * n + 4]
    _admissible_jerk(q, dq, ddq, jmax, amax, P[5], C, lo, hi)
    Lu0, clipped = 0.0, 0.0
    for i in range(n):
        u0[i] = min(max(u_nom[i], lo[i]), hi[i])
        clipped = 1.0 if u0[i] != u_nom[i] else clipped
        Lu0 += row[i] * u0[i]
    out[:n + 4] = row[:n + 4]                    # L | S | phi | d-dot | d-ddot
    dv2 = row[n + 7] ** 2 + row[n + 8] ** 2 + row[n + 9] ** 2      # (delta: row[n + 4:])
    da2 = row[n + 10] ** 2 + row[n + 11] ** 2 + row[n + 12] ** 2
    out[4 * n + 4] = (1.0 if Lu0 >= row[n] else 0.0) + 2.0 * clipped
    out[4 * n + 5], out[4 * n + 6] = math.sqrt(dv2), math.sqrt(da2)
    return rows, out


class SinglePairTick:
    """The paper's jssa on its critical pair, one kernel per tick (`_single_pair_tick`) where the
    reference takes `DistanceModel.critical_pair`, U and `JSSAFilter.__call__`: `tick(q, dq, ddq,
    u_nom, human_segments, human_velocity) -> (pair, FilterOutput, U)`, the same figures as the
    compiled pieces (the QP (14), on the ticks that need it, is the filter's piqp). A tick on which
    coal must answer a box pair runs those pieces instead."""

    def __init__(self, chain: SerialChain, distance, jssa_filter, row: CompiledRow, box: JerkBox):
        self.chain, self.distance, self.filter, self.row, self.box = chain, distance, jssa_filter, row, box
        self._table = t = distance._pair_table
        self._args = t.tick_args
        self._consts = (distance.human_radii, t.every_pair, row.P, row.credit_robot, row.rate_closing, box.jmax,
                        box.amax, box.C)   # (the kernel's arguments after the tick's own)
        self.n = chain.nv

    def __call__(self, q, dq, ddq, u_nom, human_segments, human_velocity):
        dm, n = self.distance, self.n
        rows, out = _single_pair_tick(*self._args, q, dq, ddq, u_nom, human_segments, human_velocity, *self._consts)
        e = 4 * n + 7
        vals = out.tolist()
        if vals[e] == -1.0:   # coal answers a box pair: the pieces
            f = self.filter
            pair = dm.critical_pair(human_segments, human_velocity, q=q)
            bounds = self.box(q, dq, ddq)
            return pair, f(q, dq, ddq, u_nom, pair, bounds=bounds), bounds
        pair = dm.compiled_pair(rows, out[e:])
        S, phi, d_dot, d_ddot = vals[n:n + 4]
        flags, rel_v, rel_a = vals[4 * n + 4:e]
        lo, hi = out[n + 4:2 * n + 4], out[2 * n + 4:3 * n + 4]
        f = self.filter
        d = pair.distance
        if flags % 2.0 == 1.0:    # the nominal clipped to U keeps the constraint
            return pair, FilterOutput(out[3 * n + 4:4 * n + 4], flags == 3.0, False, d, d_dot, d_ddot, phi, rel_v,
                                      rel_a), (lo, hi)
        u, infeasible = f.qp.solve(u_nom, out[:n], S, lo, hi)
        return pair, FilterOutput(u, True, infeasible, d, d_dot, d_ddot, phi, rel_v, rel_a), (lo, hi)


# ---- the paper's jssa on every pair in one kernel (jssa.multi.MultiJSSAFilter) --------------
@njit(cache=True, nogil=True)
def _every_pair_tick(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, cap_radius, cap_movable,
                     pair_robot, pair_kind, pair_agent, pair_radius, fixtures, fixture_radius, q, dq, ddq, u_nom, segs,
                     vels, h_radii, among, P, credit_robot, rate_closing, activation, jmax, amax, C):
    """`jssa.multi.MultiJSSAFilter` on a tick in one kernel: every pair, the critical one, the
    candidates (closer than `activation`, or whose phi may be >= 0: `candidate_pairs` with the
    capsules' largest end speeds and accelerations), the critical pair's row and the candidates'
    (`_critical_row`; a far one whose phi < 0 is left out), U and whether the clipped nominal
    keeps every row. Returns (pairs, rows, out): rows [L | S | the pair's distance], critical first;
    out as laid out by `EveryPairTick` (out[3 n + 8] = -1: a box pair that coal answers)."""
    d_min, l1, l2, tau = P[0], P[1], P[2], P[5]
    n, nc = dq.shape[0], cap_joint.shape[0]
    pairs = _pair_distances(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, cap_radius, cap_movable, q,
                            pair_robot, pair_kind, pair_agent, segs, h_radii, fixtures, fixture_radius)
    out = np.empty(3 * n + 18)   # lo | hi | u0 | flags | d-dot, d-ddot, phi, |dv|, |da| | closest (10)
    e = 3 * n + 8
    k = _closest(pairs, among, pair_robot, pair_kind, pair_agent, pair_radius, cap_radius, vels, out[e:])
    if k < 0:
        return pairs, np.empty((0, n + 2)), out
    lo, hi, u0 = out[:n], out[n:2 * n], out[2 * n:3 * n]
    _admissible_jerk(q, dq, ddq, jmax, amax, tau, C, lo, hi)
    clipped = 0.0
    for i in range(n):
        u0[i] = min(max(u_nom[i], lo[i]), hi[i])
        clipped = 1.0 if u0[i] != u_nom[i] else clipped
    # per capsule the largest speed and acceleration of its axis ends (`RobotModel.capsule_motion_bounds`)
    K = _capsule_end_kinematics(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, np.arange(nc), q, dq,
                                ddq)
    v_robot, a_robot = np.zeros(nc), np.zeros(nc)
    for c in range(nc):
        for end in range(2):
            v_robot[c] = max(v_robot[c], math.sqrt(K[c, end, 3] ** 2 + K[c, end, 4] ** 2 + K[c, end, 5] ** 2))
            a_robot[c] = max(a_robot[c], math.sqrt(K[c, end, 6] ** 2 + K[c, end, 7] ** 2 + K[c, end, 8] ** 2))
    v_human = np.zeros(vels.shape[0])
    for h in range(vels.shape[0]):
        for end in range(2):
            v_human[h] = max(v_human[h], math.sqrt(vels[h, end, 0] ** 2 + vels[h, end, 1] ** 2 + vels[h, end, 2] ** 2))
    rows = np.empty((pairs.shape[0], n + 2))
    m = 0
    v_H = np.zeros(3)
    R, motion, rot, Jw = _workspace(parent.shape[0], n)   # the chain's motion, once for every row
    _chain(parent, Rp, pp, axis, v_index, q, dq, ddq, R, motion, rot)
    O = motion[0]
    Kp = np.empty(12 + 3 * n)
    for j in range(-1, pairs.shape[0]):   # the critical pair's row first, then the candidates'
        i = k if j < 0 else j
        if j == k:
            continue
        d = pairs[i, 0]
        c = pair_robot[i]
        if j >= 0:   # a candidate (`candidate_pairs`)
            v_h = v_human[pair_agent[i]] if pair_kind[i] == PERSON else 0.0
            if not (d < activation or d_min * d_min - d * d + l1 * (v_robot[c] + v_h) + l2 * a_robot[c] >= 0.0):
                continue
        v_H[:] = 0.0
        if pair_kind[i] == PERSON:
            h, t = pair_agent[i], pairs[i, 7]
            for x in range(3):
                v_H[x] = vels[h, 0, x] + t * (vels[h, 1, x] - vels[h, 0, x])
        kj, E = cap_joint[c], pairs[i, 8:11]   # (`_critical_row`, on the chain's motion above)
        x0 = R[kj, 0, 0] * E[0] + R[kj, 0, 1] * E[1] + R[kj, 0, 2] * E[2] + O[kj, 0]
        x1 = R[kj, 1, 0] * E[0] + R[kj, 1, 1] * E[1] + R[kj, 1, 2] * E[2] + O[kj, 1]
        x2 = R[kj, 2, 0] * E[0] + R[kj, 2, 1] * E[1] + R[kj, 2, 2] * E[2] + O[kj, 2]
        _point(kj, x0, x1, x2, support, v_index, dq, ddq, motion, Jw, Kp)
        row = _row_of_point(Kp, n, pairs[i, 4:7], v_H, cap_radius[c] + pair_radius[i], P, credit_robot, rate_closing)
        if j < 0:    # the critical pair's figures are the telemetry
            out[3 * n + 1], out[3 * n + 2], out[3 * n + 3] = row[n + 2], row[n + 3], row[n + 1]
            out[3 * n + 4] = math.sqrt(row[n + 7] ** 2 + row[n + 8] ** 2 + row[n + 9] ** 2)
            out[3 * n + 5] = math.sqrt(row[n + 10] ** 2 + row[n + 11] ** 2 + row[n + 12] ** 2)
        elif d >= activation and row[n + 1] < 0.0:   # a far candidate whose phi < 0 gets no row
            continue
        rows[m, :n + 1], rows[m, n + 1] = row[:n + 1], d
        m += 1
    keeps = True
    for j in range(m):
        Lu0 = 0.0
        for i in range(n):
            Lu0 += rows[j, i] * u0[i]
        keeps = keeps and Lu0 >= rows[j, n]
    out[3 * n] = (1.0 if keeps else 0.0) + 2.0 * clipped
    return pairs, rows[:m], out


class EveryPairTick:
    """The paper's jssa with a row per nearby pair (`--constraints all`) on a tick in one kernel
    (`_every_pair_tick`) where the reference takes `DistanceModel.critical_pair`, U,
    `MultiJSSAFilter.candidate_pairs` and `MultiJSSAFilter.__call__`: `tick(q, dq, ddq, u_nom,
    human_segments, human_velocity) -> (pair, FilterOutput, U)`, the same figures as those pieces
    with the filter's activation distance (the controller's, which it passes them; the QP (14)
    over the rows, on the ticks that need it, is solved exactly by `jssa.compiled_qp`). A tick on
    which coal must answer a box pair runs the pieces instead (and the filter's piqp)."""

    def __init__(self, chain: SerialChain, distance, multi_filter, row: CompiledRow, box: JerkBox):
        from .compiled_qp import CompiledMultiRowQP

        self.distance, self.filter, self.row, self.box = distance, multi_filter, row, box
        self.qp = CompiledMultiRowQP(multi_filter.multi_qp)
        self._table = t = distance._pair_table
        self._args = t.tick_args
        self.n = chain.nv

    def __call__(self, q, dq, ddq, u_nom, human_segments, human_velocity):
        dm, f, n, box = self.distance, self.filter, self.n, self.box
        pairs, rows, out = _every_pair_tick(*self._args, q, dq, ddq, u_nom, human_segments, human_velocity,
                                            dm.human_radii, self._table.every_pair, self.row.P, self.row.credit_robot,
                                            self.row.rate_closing, f.activation, box.jmax, box.amax, box.C)
        e = 3 * n + 8
        if out[e] == -1.0:   # coal answers a box pair: the pieces
            pair = dm.critical_pair(human_segments, human_velocity, q=q)
            bounds = box(q, dq, ddq)
            if f.reads_placements:
                f.robot.prepare(q, dq, ddq)
            others = f.candidate_pairs(dm, human_segments, human_velocity, f.activation)
            return pair, f(q, dq, ddq, u_nom, pair, others, bounds=bounds), bounds
        pair = dm.compiled_pair(pairs, out[e:])
        bounds = (out[:n], out[n:2 * n])
        flags, d_dot, d_ddot, phi, rel_v, rel_a = out[3 * n:3 * n + 6].tolist()
        f.rows = len(rows)
        if flags % 2.0 == 1.0:    # the nominal clipped to U keeps every row
            return pair, FilterOutput(out[2 * n:3 * n], flags == 3.0, False, pair.distance, d_dot, d_ddot, phi,
                                      rel_v, rel_a), bounds
        u, infeasible = self.qp.solve(u_nom, rows[:, :n], rows[:, n], rows[:, n + 1], *bounds)
        return pair, FilterOutput(u, True, infeasible, pair.distance, d_dot, d_ddot, phi, rel_v, rel_a), bounds


# ---- the guard's rows at once (jssa.guard.GuardFilter.__call__) ---------------------------
@njit(cache=True, nogil=True)
def _derivatives(dp0, dp1, dp2, dv0, dv1, dv2, da0, da1, da2, radius, rho_min):
    rho = max(math.sqrt(dp0 * dp0 + dp1 * dp1 + dp2 * dp2), rho_min)
    d_dot = (dp0 * dv0 + dp1 * dv1 + dp2 * dv2) / rho
    d_ddot = (dv0 * dv0 + dv1 * dv1 + dv2 * dv2 + dp0 * da0 + dp1 * da1 + dp2 * da2 - d_dot * d_dot) / rho
    return rho, rho - radius, d_dot, d_ddot


@njit(cache=True, nogil=True)
def _speed_cap_row(Delta, BJ, radius, chi, hand_speed, hand_lambda, tau, rho_min, L_out):
    """`jssa.guard.linear_row` of the receiving hand's index chi = -d-dot - l_v d-ddot - v_cap
    (weights (0, 1, l_v)), kept <= its decay bound: fills L_out, returns S."""
    rho, d, d_dot, d_ddot = _derivatives(Delta[0], Delta[1], Delta[2], Delta[3], Delta[4], Delta[5], Delta[6], Delta[7],
                                         Delta[8], radius, rho_min)
    g = np.zeros(9)   # weights' G (derivative_gradients): rows d-dot and l_v d-ddot
    for x in range(3):
        n = Delta[x] / rho
        tangential = (Delta[3 + x] - d_dot * n) / rho
        g[x] = tangential + hand_lambda * (Delta[6 + x] - 2.0 * d_dot * tangential - d_ddot * n) / rho
        g[3 + x] = n + hand_lambda * 2.0 * tangential
        g[6 + x] = hand_lambda * n
    for c in range(BJ.shape[1]):
        acc = 0.0
        for i in range(9):
            acc += g[i] * BJ[i, c]
        L_out[c] = acc
    bound = 0.0 if chi <= 0.0 else chi * max(0.0, 1.0 - tau / hand_lambda)
    return -hand_speed - (d_dot + hand_lambda * d_ddot) - bound




@njit(cache=True, nogil=True)
def _guard_rows(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, cap_radius, caps, q, dq, ddq, segs,
                vels, h_radii, P, credit_robot, rate_closing, hand_row, jmax, telemetry_pair):
    d_min, l1, l2, eta, kappa, activation, hand_speed, hand_lambda, tau, rho_min = (P[0], P[1], P[2], P[3], P[4],
                                                                                    P[5], P[6], P[7], P[8], P[9])
    K = _capsule_end_kinematics(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, caps, q, dq, ddq)
    robot, human, M, H, radius, v_H, delta, along, reach = _person_pairs(K, caps, cap_radius, segs, vels, h_radii,
                                                                         tau, jmax)
    m, n, nh = delta.shape[0], dq.shape[0], segs.shape[0]
    fig = np.empty((4, m))          # d, d-dot, d-ddot, phi
    d, d_dot, d_ddot, phi = fig[0], fig[1], fig[2], fig[3]
    keep = np.zeros(m, dtype=np.bool_)
    hand = np.zeros(m, dtype=np.bool_)
    telemetry = np.zeros(6)         # found, d-dot, d-ddot, phi, |dv|, |da| of the telemetry pair
    for k in range(m):
        _, d[k], d_dot[k], d_ddot[k] = _derivatives(delta[k, 0], delta[k, 1], delta[k, 2], delta[k, 3], delta[k, 4],
                                                    delta[k, 5], delta[k, 6], delta[k, 7], delta[k, 8], radius[k],
                                                    rho_min)
        phi[k] = d_min * d_min - d[k] * d[k] - l1 * d_dot[k] - l2 * d_ddot[k]
        # how far phi can rise in one tick (the point's jerk at most |J| jmax)
        jerk_reach = reach[k] / tau
        slack = tau * (2.0 * abs(d[k] * d_dot[k]) + l1 * abs(d_ddot[k]) + l2 * jerk_reach)
        hand[k] = human[k] == hand_row
        keep[k] = (d[k] < activation or phi[k] >= -slack) and not hand[k]
        if telemetry[0] == 0.0 and robot[k] == telemetry_pair[0] and human[k] == telemetry_pair[1]:
            telemetry[0], telemetry[1], telemetry[2], telemetry[3] = 1.0, d_dot[k], d_ddot[k], phi[k]
            telemetry[4] = math.sqrt(delta[k, 3] ** 2 + delta[k, 4] ** 2 + delta[k, 5] ** 2)
            telemetry[5] = math.sqrt(delta[k, 6] ** 2 + delta[k, 7] ** 2 + delta[k, 8] ** 2)
    idx = np.flatnonzero(keep)
    hands = np.flatnonzero(hand & (d < activation))
    Delta, BJ = np.empty((m, 9)), np.empty((m, 9, n))   # (filled for the pairs with a row only)
    for ks in (idx, hands):
        for j in range(ks.shape[0]):
            k = ks[j]
            _pair_prediction(K, k // nh, along[k], delta[k], tau, Delta[k], BJ[k])
    r = idx.shape[0] + hands.shape[0]
    rows = np.empty((r, n + 2))     # [L | S | the pair's distance]
    _jssa_rows(idx, delta, Delta, v_H, radius, BJ, phi, d, d_dot, d_min, l1, l2, eta, kappa, credit_robot,
               rate_closing, tau, rho_min, rows[:, :n], rows[:, n])
    for row in range(idx.shape[0]):
        rows[row, n + 1] = d[idx[row]]
    for j in range(hands.shape[0]):
        k = hands[j]
        row = idx.shape[0] + j
        chi = -d_dot[k] - hand_lambda * d_ddot[k] - hand_speed
        rows[row, n] = _speed_cap_row(Delta[k], BJ[k], radius[k], chi, hand_speed, hand_lambda, tau, rho_min,
                                      rows[row, :n])
        rows[row, n + 1] = d[k]
    return rows, telemetry


@njit(cache=True, nogil=True)
def _fixture_row(parent, Rp, pp, axis, v_index, support, k, E, q, dq, ddq, H, radius, F, tau, rho_min, L_out):
    """`jssa.guard.GuardFilter.fixture_row` of the point E of body k against the fixture's point H
    (at rest): psi = d_f - d - l1 d-dot - l2 d-ddot kept <= its decay bound (`jssa.guard.linear_row`
    with weights (1, l1, l2), F = [d_f, l1, l2]); fills L_out, returns S."""
    d_f, l1, l2 = F[0], F[1], F[2]
    n = dq.shape[0]
    K = _point_kinematics(parent, Rp, pp, axis, v_index, support, k, E, q, dq, ddq)
    _, d, d_dot, d_ddot = _derivatives(K[0] - H[0], K[1] - H[1], K[2] - H[2], K[3], K[4], K[5], K[6], K[7], K[8],
                                       radius, rho_min)
    psi = d_f - d - l1 * d_dot - l2 * d_ddot
    bound = 0.0 if psi <= 0.0 else psi * max(0.0, 1.0 - tau / l1)
    t2, t3 = 0.5 * tau * tau, tau * tau * tau / 6.0
    Delta = np.empty(9)
    for x in range(3):   # (11), the fixture at rest: A^C M_k + B^C drift - H
        dp, dv, aM, dr = K[x] - H[x], K[3 + x], K[6 + x], K[9 + x]
        Delta[x] = dp + tau * dv + t2 * aM + t3 * dr
        Delta[3 + x] = dv + tau * aM + t2 * dr
        Delta[6 + x] = aM + tau * dr
    rho, dD, dD_dot, dD_ddot = _derivatives(Delta[0], Delta[1], Delta[2], Delta[3], Delta[4], Delta[5], Delta[6],
                                            Delta[7], Delta[8], radius, rho_min)
    g = np.empty(9)   # weights' G (`jssa.guard.derivative_gradients`)
    for x in range(3):
        nx = Delta[x] / rho
        tangential = (Delta[3 + x] - dD_dot * nx) / rho
        g[x] = nx + l1 * tangential + l2 * (Delta[6 + x] - 2.0 * dD_dot * tangential - dD_ddot * nx) / rho
        g[3 + x] = l1 * nx + l2 * 2.0 * tangential
        g[6 + x] = l2 * nx
    for c in range(n):   # L = (weights' G) B^C J
        acc = 0.0
        for x in range(3):
            Jx = K[12 + x * n + c]
            acc += (g[x] * t3 + g[3 + x] * t2 + g[6 + x] * tau) * Jx
        L_out[c] = acc
    return d_f - (dD + l1 * dD_dot + l2 * dD_ddot) - bound


@njit(cache=True, nogil=True)
def _guard_tick(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, cap_radius, cap_movable, pair_robot,
                pair_kind, pair_agent, pair_radius, fixtures, fixture_radius, q, dq, ddq, u_nom, segs, vels, h_radii,
                among, fixture_pair, reach, P, F, credit_robot, rate_closing, hand_row, jmax, amax, C):
    """`jssa.guard.GuardFilter` on a tick in one kernel: every pair, the critical one (the closest
    of `among`), U and the clipped nominal, the capsules a person may need a row with
    (`reach_limit`), the fixture pairs that need a row (`fixture_pairs`), the person and hand rows
    (`_guard_rows`) and the fixture rows (`_fixture_row`), and whether u0 keeps them all. Returns
    (pairs, rows, out): the pair table's rows; [L | S | the pair's distance] (fixtures + 100 m);
    out as laid out by `GuardTick` (out[3 n + 9] = -1: a box pair that coal answers)."""
    d_min, l1, l2, activation, tau, rho_min = P[0], P[1], P[2], P[5], P[8], P[9]
    n, nc = dq.shape[0], cap_joint.shape[0]
    pairs = _pair_distances(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, cap_radius, cap_movable, q,
                            pair_robot, pair_kind, pair_agent, segs, h_radii, fixtures, fixture_radius)
    out = np.empty(3 * n + 19)   # lo | hi | u0 | flags, rows | telemetry (6) | closest (10)
    e = 3 * n + 9
    k = _closest(pairs, among, pair_robot, pair_kind, pair_agent, pair_radius, cap_radius, vels, out[e:])
    if k < 0:
        return pairs, np.empty((0, n + 2)), out
    lo, hi, u0 = out[:n], out[n:2 * n], out[2 * n:3 * n]
    _admissible_jerk(q, dq, ddq, jmax, amax, tau, C, lo, hi)
    for i in range(n):
        u0[i] = min(max(u_nom[i], lo[i]), hi[i])
    # the arm's motion bounds (`motion_bounds`) and the reach of a row (`reach_limit`)
    w, rv, ra, reach_jerk = 0.0, 0.0, 0.0, 0.0
    for i in range(n):
        w += abs(dq[i])
        rv += reach[i] * abs(dq[i])
        ra += reach[i] * abs(ddq[i])
        reach_jerk += reach[i] * jmax[i]
    V, A, J = rv, ra + 2.0 * rv * w, reach_jerk + 6.0 * ra * w + 4.0 * rv * w * w
    v2 = 0.0
    for h in range(vels.shape[0]):
        for end in range(2):
            v2 = max(v2, vels[h, end, 0] ** 2 + vels[h, end, 1] ** 2 + vels[h, end, 2] ** 2)
    Vh = V + math.sqrt(v2)
    Cr = d_min * d_min + l1 * Vh + l2 * A + tau * (6.0 * Vh + l1 * A + l2 * J)
    limit = max(activation, tau * Vh + math.sqrt(tau * tau * Vh * Vh + Cr))
    closest_person = np.full(nc, np.inf)
    for i in range(pairs.shape[0]):
        if pair_kind[i] == PERSON:
            closest_person[pair_robot[i]] = min(closest_person[pair_robot[i]], pairs[i, 0])
    near = np.empty(nc, dtype=np.int64)
    m = 0
    for c in range(nc):
        if cap_movable[c] and closest_person[c] <= limit:
            near[m] = c
            m += 1
    fixed = np.empty(pairs.shape[0], dtype=np.int64)
    f = 0
    for i in range(pairs.shape[0]):
        d = pairs[i, 0]
        if fixture_pair[i] and (d < F[3] or F[0] - d + F[1] * V + F[2] * A >= 0.0):
            fixed[f] = i
            f += 1
    telemetry = out[3 * n + 3:e]
    telemetry[:] = 0.0
    if m == 0 and f == 0:
        out[3 * n], out[3 * n + 1], out[3 * n + 2] = 0.0, 0.0, 0.0    # no row: u0
        return pairs, np.empty((0, n + 2)), out
    person_rows = np.empty((0, n + 2))
    if m > 0:
        crit = np.array([pair_robot[k], pair_agent[k]])
        person_rows, tel = _guard_rows(parent, Rp, pp, axis, v_index, support, cap_joint, cap_ends, cap_radius,
                                       near[:m], q, dq, ddq, segs, vels, h_radii, P, credit_robot, rate_closing,
                                       hand_row, jmax, crit)
        telemetry[:] = tel
    r = person_rows.shape[0]
    rows = np.empty((r + f, n + 2))
    rows[:r] = person_rows
    for j in range(f):
        i = fixed[j]
        c = pair_robot[i]
        rows[r + j, n] = _fixture_row(parent, Rp, pp, axis, v_index, support, cap_joint[c], pairs[i, 8:11], q, dq, ddq,
                                      pairs[i, 4:7], cap_radius[c] + pair_radius[i], F, tau, rho_min, rows[r + j, :n])
        rows[r + j, n + 1] = pairs[i, 0] + 100.0     # the people give way last
    keeps = True
    for j in range(r + f):
        Lu0 = 0.0
        for i in range(n):
            Lu0 += rows[j, i] * u0[i]
        keeps = keeps and Lu0 >= rows[j, n]
    out[3 * n], out[3 * n + 1], out[3 * n + 2] = 1.0, 1.0 if keeps else 0.0, float(m)
    return pairs, rows, out


class GuardTick:
    """The default guard's filter on a tick in one kernel (`_guard_tick`) where the reference takes
    `DistanceModel.critical_pair` (the closest movable person pair), U and `GuardFilter.__call__`:
    `tick(q, dq, ddq, u_nom, human_segments, human_velocity) -> (pair, FilterOutput, U)`, the same
    figures as the compiled pieces (the QP (14) over the rows, on the ticks that need it, solved
    exactly by `jssa.compiled_qp`; `last_rows`: the last tick's [L | S | distance],
    `GuardFilter.constraint_rows`). A tick on which coal must answer a box pair runs those pieces
    instead (and the filter's piqp)."""

    def __init__(self, chain: SerialChain, distance, guard_filter):
        from .compiled_qp import CompiledMultiRowQP

        self.distance, self.filter = distance, guard_filter
        self.qp = CompiledMultiRowQP(guard_filter.multi_qp)
        self.last_rows = np.empty((0, chain.nv + 2))
        self._table = t = distance._pair_table
        self._args = t.tick_args
        self._among = np.ascontiguousarray(distance.person_pair & distance.movable_pair)
        self._fixture_pair = np.ascontiguousarray(~distance.person_pair & distance.movable_pair)
        robot, p, g, tau = guard_filter.robot, guard_filter.params, guard_filter.guard, guard_filter.tau
        self._reach = np.ascontiguousarray(robot.reach, dtype=float)
        self._P = np.array([p.d_min, p.lambda1, p.lambda2, p.eta, p.kappa, g.activation, g.hand_speed, g.hand_lambda,
                            tau, RHO_MIN])
        self._F = np.array([g.fixture_d_min, g.fixture_lambda1, g.fixture_lambda2, g.fixture_activation])
        self._rules = (p.credit == "robot", p.rate == "closing")
        self.box = guard_filter.jerk_box
        self.n = chain.nv

    def __call__(self, q, dq, ddq, u_nom, human_segments, human_velocity):
        dm, f, n, box = self.distance, self.filter, self.n, self.box
        pairs, rows, out = _guard_tick(*self._args, q, dq, ddq, u_nom, human_segments, human_velocity, dm.human_radii,
                                       self._among, self._fixture_pair, self._reach, self._P, self._F, *self._rules,
                                       f.receiving_index, box.jmax, box.amax, box.C)
        e = 3 * n + 9
        if out[e] == -1.0:   # coal answers a box pair: the pieces
            pair = dm.critical_pair(human_segments, human_velocity, self._among, q=q)
            bounds = box(q, dq, ddq)
            return pair, f(q, dq, ddq, u_nom, pair, dm, human_segments, human_velocity, bounds), bounds
        pair = dm.compiled_pair(pairs, out[e:])
        bounds = (out[:n], out[n:2 * n])
        any_rows, keeps, _ = out[3 * n:3 * n + 3].tolist()
        self.last_rows = rows
        f.rows = len(rows)
        if not any_rows:
            return pair, FilterOutput(out[2 * n:3 * n], False, False, pair.distance, 0.0, 0.0, -math.inf, 0.0, 0.0), bounds
        found, d_dot, d_ddot, phi, rel_v, rel_a = out[3 * n + 3:e].tolist()
        phi = phi if found else -math.inf
        if keeps:
            return pair, FilterOutput(out[2 * n:3 * n], False, False, pair.distance, d_dot, d_ddot, phi, rel_v,
                                      rel_a), bounds
        u, infeasible = self.qp.solve(u_nom, rows[:, :n], rows[:, n], rows[:, n + 1], *bounds)
        return pair, FilterOutput(u, True, infeasible, pair.distance, d_dot, d_ddot, phi, rel_v, rel_a), bounds


def guard_rows(chain: SerialChain, caps, q, dq, ddq, human_segments, human_velocity, human_radii, p, g, hand_row: int,
               jmax: np.ndarray, tau: float, telemetry_pair: tuple[int, int] = (-1, -1)):
    """The person rows of `jssa.guard.GuardFilter.__call__` in one kernel: every pair of the robot
    capsules `caps` (indices) with every person capsule, the JSSA rows of the pairs that are near
    or may reach phi >= 0 this tick and the receiving hand's speed caps (`hand_row`: its human
    capsule, -1 none). Returns (rows, telemetry): rows (r, n + 2) = [L | S | the pair's distance]
    and, for the pair (capsule index, human row) `telemetry_pair`, [found, d-dot, d-ddot, phi,
    |dv|, |da|]."""
    c = chain
    P = np.array([p.d_min, p.lambda1, p.lambda2, p.eta, p.kappa, g.activation, g.hand_speed, g.hand_lambda, tau,
                  RHO_MIN])
    return _guard_rows(c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.support, c.capsule_joint,
                       c.capsule_ends, c.capsule_radius, np.asarray(caps, dtype=np.int64), q, dq, ddq,
                       np.ascontiguousarray(human_segments, dtype=float), np.ascontiguousarray(human_velocity, dtype=float),
                       np.asarray(human_radii, dtype=float), P, p.credit == "robot", p.rate == "closing", hand_row,
                       np.asarray(jmax, dtype=float), np.array(telemetry_pair, dtype=np.int64))


def warm_up() -> float:
    """Compile the kernels, or load them from the disk cache: the planner's (`jssa.compiled_plan`),
    the several-row QP's (`jssa.compiled_qp`), then a few guarded ticks of the FANUC with a person near (the receiving hand and a table
    included) and two of the paper's filter on every pair and on its single pair, and the pieces of
    the one-kernel ticks
    (which a tick runs when coal answers a box pair). Returns the seconds it took: tens of seconds
    the first time after an install, under a second after."""
    import time

    from . import compiled_plan, compiled_qp
    from .controller import Controller, ControllerConfig
    from .geometry import Obstacle
    from .guard import GUARD_INDEX
    from .human import HumanPose
    from .robot import RobotModel

    t0 = time.perf_counter()
    compiled_plan.warm_up()
    compiled_qp.warm_up()
    table = Obstacle("box", center=np.array([0.55, 0.0, 0.45]), size=np.array([0.4, 1.2, 0.9]))
    for task in ("home", "handover"):
        ctrl = Controller(RobotModel(), task, ControllerConfig(params=GUARD_INDEX), [table],
                          start=np.radians([0, 30, -10, 0, -60, 0]))
        for x in (2.0, 0.7, 0.5, 0.4):
            tick = ctrl.step(HumanPose(x, 0.0, math.pi, right_hand=np.array([x - 0.3, 0.2, 1.1])))
    # the paper's filter: its critical point's row and U (jssa.safety.JSSAFilter.constraint_row)
    for constraints in ("all", "single"):   # (every pair, then its single pair)
        paper = Controller(RobotModel(), "home", ControllerConfig(paper=True, constraints=constraints), [table],
                           start=np.radians([0, 30, -10, 0, -60, 0]))
        for x in (2.0, 0.5):
            tick = paper.step(HumanPose(x, 0.0, math.pi))
    # and its pieces, which a tick runs when coal answers a box pair (`SinglePairTick`)
    segs, vel = tick.human_segments, np.zeros_like(tick.human_segments)
    pair = paper.distance.critical_pair(segs, vel, q=paper.q)
    paper.filter(paper.q, paper.dq, paper.ddq, tick.u, pair, bounds=paper.filter.jerk_box(paper.q, paper.dq, paper.ddq))
    guard = ctrl.filter    # (the guard's pieces too)
    pair = ctrl.distance.critical_pair(segs, vel, ctrl.distance.person_pair & ctrl.distance.movable_pair, q=ctrl.q)
    guard(ctrl.q, ctrl.dq, ctrl.ddq, tick.u, pair, ctrl.distance, segs, vel, guard.jerk_box(ctrl.q, ctrl.dq, ctrl.ddq))
    # the shield's brake path (its kernel runs only once a brake can come near a person: d_person
    # 0 makes it run here) and its clearance of a path, which the ticks above need not reach
    shield = ctrl.shield
    shield.brake_clearance(ctrl.q, ctrl.dq + 0.1, ctrl.ddq, segs, vel, 0.0, 0.0, np.empty(len(segs)))
    shield.clearance(np.array([ctrl.q]), np.zeros(1), segs, vel)
    # who moved into whom, which runs only on a tick below d_min (d_person 0 makes it run here)
    ctrl._who_moved(ctrl.distance.person_distances(), 0.0, segs, vel)
    shield.segments(np.array([ctrl.q]))   # (the capsules of postures, for a per-person clearance)
    return time.perf_counter() - t0


if __name__ == "__main__":  # python -m jssa.compiled: compile and cache the kernels (make does it once)
    print(f"jssa.compiled: kernels ready in {warm_up():.1f} s")
