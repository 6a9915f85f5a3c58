"""Feasibility of the safety index: condition (7) checked by sampling, and a sufficient condition
on (lambda1, lambda2) derived from it (the paper leaves both as future work, Sec. III-A).

Condition (7) (paper Sec. III-A):

    max_{x : phi(x) = 0}  min_{u in U}  phi-dot(x, u)  <=  0,

i.e. at every state on the boundary of the safe set of the index (6) some admissible jerk keeps
the index from growing. Here everything is continuous time, as the theorem of [9] that (7) feeds.

The boundary phi-dot (derivation, the formula behind `phi_dot_min`)
----------------------------------------------------------------------
M (robot) and H (human) are the critical pair of points, both on capsule axes; delta = M - H =
[dp; dv; da], rho = |dp|, e = dp / rho (the unit normal from H to M), d = rho - r (r the sum of
the radii; d-dot = rho-dot etc., see jssa.safety). The human follows the constant-velocity model
(4): a_H = 0 and j_H = 0, so da = a_M and the relative jerk is the point jerk (10),

    dj = J u + drift,   drift = J-ddot theta-dot + 2 J-dot theta-ddot   (RobotModel.point_kinematics).

From (12), rho rho-dot = dp'dv and rho rho-ddot = dv'dv + dp'da - rho-dot^2; differentiating the
second once more gives rho-dot rho-ddot + rho rho-dddot = 3 dv'da + dp'dj - 2 rho-dot rho-ddot:

    d-dddot = e'(J u + drift) + 3 (dv'da - d-dot d-ddot) / rho.

With (6), phi-dot = -2 d d-dot - lambda1 d-ddot - lambda2 d-dddot, so phi-dot is affine in u:

    phi-dot(x, u) = c0(x) - lambda2 g(x)' u,        g = J' e  (the directional jerk gain, m/rad),
    c0 = -2 d d-dot - lambda1 d-ddot - lambda2 [e' drift + 3 (dv'da - d-dot d-ddot) / rho].

U is a box [lo, hi] (the jerk box, intersected with the next-acceleration box and the jerks
that hold the joint-limit indices, `jssa.safety.admissible_jerk`), so the inner LP of (7) is solved at a
vertex, u*_i = hi_i if g_i > 0 else lo_i, in closed form:

    min_{u in U} phi-dot = c0 - lambda2 G(x),    G(x) = max_{u in U} e'J u = sum_i max(g_i hi_i, g_i lo_i).   (7')

A boundary state violates (7) when (7') is > 0. (The critical points are treated as material
points for one instant, as the filter does: the slide of the witness points along the capsules,
which changes d-ddot and d-dddot of the true minimum distance, is not modelled, here or in
jssa.safety.)

Sampling the boundary (`sample_boundary_states`)
-------------------------------------------------
1. A lambda-independent "kinematic" draw, in batches of BATCH from the generator (two calls
   with the same seed and workspace draw the same states whatever lambdas they place them for):
   (q_i, theta-dot_i, theta-ddot_i) of each joint uniform in [lower_i, upper_i] x
   +-speed_fraction v_max_i x +-acc_fraction a_max_i, conditioned on the joint state lying in
   the set the joint-limit indices keep invariant (jssa.joint_limits.in_invariant_set: states
   outside it are never reached under the filter; viability is joint by joint, so the triples
   that fail are redrawn alone, which is exact rejection sampling); a robot capsule uniformly
   among `capsules`; a seed point
   uniform on its axis plus an offset uniform in direction and in length up to `offset_radius`.
   M is the closest point of the capsule axis to that seed point and e points from the seed
   point to M. Every point on the ray H = M - rho e (rho > 0) has M as its closest axis point,
   so moving H along it keeps the critical robot point fixed. A human capsule radius uniformly
   among the six of HumanShape; the human velocity uniform in direction and in speed on
   [0, human_speed_max] (m/s), zero acceleration (model (4)).
   U itself (admissible_jerk, per state, as the filter calls it) is computed only for the
   states that get placed; rejected then: a state whose U does not hold the joint-limit indices
   at both ends (none seen: the joint draw above conditions on the invariant set) and, if
   `min_gain` is set,
   one whose worst-case gain G(x) < min_gain.
2. Placement on phi = 0. Along the ray, d-dot = e'dv is constant and d-ddot = s2 / rho + e'da with
   s2 = |dv|^2 - d-dot^2, so rho phi(rho) = 0 is the cubic

       -rho^3 + 2 r rho^2 + (d_min^2 - r^2 - lambda1 d-dot - lambda2 e'da) rho - lambda2 s2 = 0,

   solved as the eigenvalues of its companion matrix and polished by Newton steps on phi
   (|phi| < PHI_TOL = 1e-9 m^2 after the polish). A root is kept if
   d = rho - r lies in [d_min, d_max] (the part of phi = 0 inside X_S: the states the invariance
   theorem can reach; d_max bounds "near the arm"); of two such roots one is taken at random.
   Rejected: no root in range, H below the floor (z < 0), or another robot capsule closer to H
   than the chosen one (then the pair would not be critical).

The sufficient condition (`sufficient_condition`)
-------------------------------------------------
On phi = 0, lambda2 d-ddot = lambda1 w - Delta with w = -d-dot (the closing speed) and
Delta = d^2 - d_min^2 >= 0. Substituting d-ddot in (7') removes the 1 / rho^2 blow-up of
3 d-dot d-ddot / rho:

    min_u phi-dot = 2 d w - (lambda1^2 / lambda2) w + (lambda1 / lambda2) Delta + 3 w (Delta - lambda1 w) / rho
                    - lambda2 [e' drift + 3 dv'da / rho] - lambda2 G.

Since d-ddot = s2 / rho + e'a_M >= e'a_M, Delta <= lambda1 w - lambda2 e'a_M; the first three terms
are therefore <= 2 d w + lambda1 (-e'a_M). The fourth is <= 0 when w <= 0 and
<= 3 w Delta / rho <= 3 w (d_max^2 - d_min^2) / (d_max + r) when w > 0 (Delta / rho increases
with d). Hence, for lambda1, lambda2 >= 0, every boundary state with d in [d_min, d_max] has

    min_u phi-dot <= W (2 d_max + 3 (d_max^2 - d_min^2) / (d_max + r_min)) + lambda1 A
                     + lambda2 (D + 3 V A / rho_min - g_min),

with, over the workspace: W the largest closing speed max(0, -d-dot), V the largest relative
speed |v_M - v_H|, A the largest robot-point acceleration |a_M|, D the largest |e' drift|, g_min the
smallest worst-case gain G(x), r_min the smallest radius sum and rho_min = r_min + d_min. So (7)
holds on the workspace if

    lambda2 (g_min - D - 3 V A / rho_min)  >=  W (2 d_max + 3 (d_max^2 - d_min^2) / (d_max + r_min)) + lambda1 A,   (SC)

and, since the roots of 1 + lambda1 s + lambda2 s^2 must be real, lambda2 <= lambda1^2 / 4: (SC)
can be met at all iff g_min > D + 3 V A / rho_min, and then by every pair on or near the
critically damped line lambda2 = lambda1^2 / 4 with lambda1 large enough (`smallest_pair`).
`sufficient_condition` also evaluates the same bound state by state (`holds_pointwise`: the
per-state maximum of a_x + lambda1 b_x + lambda2 c_x, each term the per-state version of the one
above), which is tighter and implied by (SC).

The constants are the extremes over the sampled workspace (the kinematic draws of the same seed
and workspace), not analytic bounds over the continuum. (SC) therefore implies that no boundary
state placed on those draws violates (7), for any lambdas (a theorem; the tests check it), and on
the continuum it holds under the stated assumption that the draws attain the extremes. They do
not quite: W, V, A and D creep up with more draws (on the certified workspace of the tests,
4096 -> 25600 draws moves K = D + 3 V A / rho_min from 12.6 to 15.1 m/s^3), so quote (SC) with
the constants of a large draw and keep a margin. g_min is the constant that decides whether (SC)
can hold at all: it is <= 0 on the full workspace (a joint its limit index forces to brake may
leave no jerk that helps, and the critical point may be unable to move along the normal), hence
`min_gain`, which makes "G >= g0" part of the workspace's definition. Analytic bounds of A and D
from the chain's link lengths exist but are an order of magnitude looser than the sampled
extremes, and with them (SC) holds nowhere useful.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .dynamics import TAU, step_joints
from .human import HUMAN_CAPSULE_NAMES, HumanShape
from .joint_limits import JointLimitIndex, in_invariant_set, joint_indices
from .robot import Limits, RobotModel
from .safety import IndexParams, admissible_jerk, check_lambdas, distance_derivatives, joint_limit_index, safety_index

BATCH = 256
"""Kinematic states drawn per batch (fixed, so the draws depend only on the seed)."""

PHI_TOL = 1e-9
"""|phi| (m^2) a placed boundary state must meet after the Newton polish."""


_DEFAULT_ROBOT: RobotModel | None = None


def default_robot() -> RobotModel:
    """The shipped LR Mate 200iD/7L (loaded once): what every function here uses for robot=None."""
    global _DEFAULT_ROBOT
    if _DEFAULT_ROBOT is None:
        _DEFAULT_ROBOT = RobotModel()
    return _DEFAULT_ROBOT


# ---- the sampled workspace -----------------------------------------------------------------------
@dataclass(frozen=True)
class Workspace:
    """What `sample_boundary_states` draws from (see the module docstring, "Sampling").

    capsules: robot capsule ids to put the critical point on; None = every capsule whose axis
        points can move (`mobile_capsules`). This arm's base capsule lies on the J1 axis, so
        J = 0 on it and nothing the arm does changes d there: for a human walking straight at it
        (d-ddot = 0) phi-dot = -2 d d-dot > 0 whatever the lambdas. Pass (1,) or
        (1, 2, 3, 4, 5) to sample it anyway.
    speed_fraction, acc_fraction: |theta-dot_i| <= speed_fraction v_max_i and
        |theta-ddot_i| <= acc_fraction a_max_i, uniform.
    human_speed_max: bound of the human point speed (m/s), 1.6 = ISO 13855 walking speed.
    d_max: largest surface distance of a boundary state (m); d_min comes from the IndexParams.
    offset_radius: length bound of the seed offset around the capsule axis (m).
    min_gain: reject kinematic states whose worst-case jerk gain G(x) is below this (m/s^3);
        None keeps them all (G < 0 happens: a joint that must brake may leave no jerk that helps).
    tau: sample time of the next-acceleration box of U (s).
    require_critical: reject a placement where another robot capsule is closer to H.
    """

    capsules: tuple[int, ...] | None = None
    speed_fraction: float = 1.0
    acc_fraction: float = 1.0
    human_speed_max: float = 1.6
    d_max: float = 1.5
    offset_radius: float = 0.5
    min_gain: float | None = None
    tau: float = TAU
    require_critical: bool = True

    def capsule_indices(self, robot: RobotModel) -> np.ndarray:
        if self.capsules is None:
            return np.array(mobile_capsules(robot), dtype=int)
        ids = [c.id for c in robot.capsules]
        out = []
        for cid in self.capsules:
            if cid not in ids:
                raise ValueError(f"no robot capsule with id {cid} (ids: {ids})")
            out.append(ids.index(cid))
        return np.array(out, dtype=int)


NEARLY_AT_REST = Workspace(speed_fraction=0.02, acc_fraction=0.02, min_gain=20.0)
"""The arm nearly at rest (2 % of its speed and acceleration limits), a human up to 1.6 m/s
anywhere within 1.5 m of the upper arm, forearm, wrist or tool, at the ~80 % of such states where
the worst-case jerk gain G = max_{u in U} e'J u is at least 20 m/s^3: the workspace on which the
sufficient condition certifies pairs (README, "A sufficient condition")."""


_MOBILE: "weakref.WeakKeyDictionary[RobotModel, list[int]]" = weakref.WeakKeyDictionary()


def mobile_capsules(robot: RobotModel, probes: int = 8) -> list[int]:
    """Indices of the robot capsules with an axis point that moves (a non-zero Jacobian) at some
    probe configuration. On this arm: all but the base, whose axis is the J1 axis."""
    if robot in _MOBILE:
        return list(_MOBILE[robot])
    rng = np.random.default_rng(0)
    out = []
    z = np.zeros(robot.nq)
    for i, (j, (a, b)) in enumerate(zip(robot.capsule_joint, robot.capsule_in_joint)):
        moving = False
        for _ in range(probes):
            q = rng.uniform(robot.limits.lower, robot.limits.upper)
            for s in (0.0, 0.5, 1.0):
                pk = robot.point_kinematics(q, z, z, j, a + s * (b - a))
                if np.max(np.abs(pk.J)) > 1e-9:
                    moving = True
        if moving:
            out.append(i)
    _MOBILE[robot] = out
    return list(out)


# ---- the kinematic draws (lambda-independent) ------------------------------------------------------
def _viable(limits: Limits, q, dq, ddq, index: JointLimitIndex) -> np.ndarray:
    """Elementwise over arrays of any shape (with `limits` and `index` arrays of that shape): is
    the joint state in the set the joint-limit indices keep invariant
    (jssa.joint_limits.in_invariant_set)? Outside it the filter never goes from rest."""
    return in_invariant_set(q, dq, ddq, limits, index)


def _limits_at(limits: Limits, shape, mask=None) -> Limits:
    """The joint limits broadcast to `shape` (n, 6), or their entries at `mask`."""
    parts = [np.broadcast_to(getattr(limits, f), shape) for f in ("lower", "upper", "velocity", "acceleration", "jerk")]
    if mask is not None:
        parts = [p[mask] for p in parts]
    return Limits(*parts)


def draw_viable_joint_states(robot: RobotModel, n: int, rng: np.random.Generator, ws: Workspace,
                             max_rounds: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, dq, ddq), each (n, 6): uniform in the joint range, +-speed_fraction v_max and
    +-acc_fraction a_max, conditioned on joint-limit viability (`_viable`). Viability is joint by
    joint, so redrawing only the (q_i, dq_i, ddq_i) triples that fail gives exactly the uniform
    distribution on the viable part of the box, without the ~1 % acceptance of whole-state
    rejection at full speed. Triples still not viable after max_rounds stay (and are rejected)."""
    lim = robot.limits
    shape = (n, robot.nq)
    full = _limits_at(lim, shape)
    vmax = ws.speed_fraction * full.velocity
    amax = ws.acc_fraction * full.acceleration
    q = rng.uniform(full.lower, full.upper)
    dq = rng.uniform(-1.0, 1.0, size=shape) * vmax
    ddq = rng.uniform(-1.0, 1.0, size=shape) * amax
    index = joint_limit_index(lim)
    bad = ~_viable(full, q, dq, ddq, index)
    for _ in range(max_rounds):
        m = int(bad.sum())
        if m == 0:
            break
        sub = _limits_at(lim, shape, bad)
        qb = rng.uniform(sub.lower, sub.upper)
        dqb = rng.uniform(-1.0, 1.0, size=m) * vmax[bad]
        ddqb = rng.uniform(-1.0, 1.0, size=m) * amax[bad]
        q[bad], dq[bad], ddq[bad] = qb, dqb, ddqb
        sub_index = JointLimitIndex(*(np.broadcast_to(getattr(index, f), shape)[bad]
                                      for f in ("lambda1", "lambda2", "mu", "margin")))
        still = ~_viable(sub, qb, dqb, ddqb, sub_index)
        bad[bad] = still
    return q, dq, ddq


@dataclass
class KinematicStates:
    """Lambda-independent part of a batch of boundary candidates (arrays over the samples)."""

    q: np.ndarray            # (n, 6) rad
    dq: np.ndarray           # (n, 6) rad/s
    ddq: np.ndarray          # (n, 6) rad/s^2
    capsule: np.ndarray      # (n,) index into robot.capsules
    agent: np.ndarray        # (n,) index into the human capsules (gives the radius)
    p_M: np.ndarray          # (n, 3) m, critical robot point on the capsule axis
    point_in_joint: np.ndarray  # (n, 3) M in its joint's frame
    e: np.ndarray            # (n, 3) unit normal from H to M
    v_M: np.ndarray          # (n, 3) m/s
    a_M: np.ndarray          # (n, 3) m/s^2
    J: np.ndarray            # (n, 3, 6) m/rad
    drift: np.ndarray        # (n, 3) m/s^3
    v_H: np.ndarray          # (n, 3) m/s
    radius_sum: np.ndarray   # (n,) m
    segments: np.ndarray     # (n, n_capsules, 2, 3) every robot capsule axis, world (m)
    lo: np.ndarray           # (n, 6) U = [lo, hi] (rad/s^3), filled by `ensure_U` (NaN before)
    hi: np.ndarray           # (n, 6)
    gain: np.ndarray         # (n,) G = max_{u in U} e'J u (m/s^3)
    root_pick: np.ndarray    # (n,) uniform on [0, 1): picks one of two roots
    ok: np.ndarray           # (n,) bool, passed the lambda-independent geometric checks
    reason: np.ndarray       # (n,) str, why not ('' if ok)
    u_known: np.ndarray      # (n,) bool, U computed
    u_ok: np.ndarray         # (n,) bool, U is a valid braking box and G >= min_gain (once known)
    u_reason: np.ndarray     # (n,) str, why not

    def __len__(self) -> int:
        return len(self.capsule)

    def take(self, idx) -> "KinematicStates":
        return KinematicStates(**{k: v[idx] for k, v in self.__dict__.items()})

    @staticmethod
    def concat(parts: list["KinematicStates"]) -> "KinematicStates":
        keys = parts[0].__dict__.keys()
        return KinematicStates(**{k: np.concatenate([p.__dict__[k] for p in parts]) for k in keys})


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    nrm = np.linalg.norm(v, axis=1, keepdims=True)
    nrm[nrm < 1e-12] = 1.0
    return v / nrm


def _closest_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest points of segments [a, b] to points p (broadcasting over leading axes, last axis 3)."""
    ab = b - a
    L2 = np.einsum("...i,...i->...", ab, ab)
    s = np.einsum("...i,...i->...", p - a, ab) / np.where(L2 < 1e-24, 1.0, L2)
    s = np.clip(np.where(L2 < 1e-24, 0.0, s), 0.0, 1.0)
    return a + s[..., None] * ab


def draw_kinematic_states(robot: RobotModel, n: int, rng: np.random.Generator, ws: Workspace) -> KinematicStates:
    """n lambda-independent candidates (step 1 of the module docstring). What is drawn from the
    generator depends on the draws alone, never on lambdas or placements."""
    nq = robot.nq
    caps = ws.capsule_indices(robot)
    radii = HumanShape().radii
    # every random number first, in a fixed order
    q, dq, ddq = draw_viable_joint_states(robot, n, rng, ws)
    capsule = caps[rng.integers(0, len(caps), size=n)]
    s_axis = rng.uniform(0.0, 1.0, size=n)
    offset = _unit_vectors(rng, n) * rng.uniform(0.0, ws.offset_radius, size=(n, 1))
    agent = rng.integers(0, len(radii), size=n)
    v_H = _unit_vectors(rng, n) * rng.uniform(0.0, ws.human_speed_max, size=(n, 1))
    root_pick = rng.uniform(0.0, 1.0, size=n)

    nc = len(robot.capsules)
    segments = np.zeros((n, nc, 2, 3))
    p_M, pij, e = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    v_M, a_M, drift = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    J = np.zeros((n, 3, nq))
    ok = np.ones(n, dtype=bool)
    reason = np.full(n, "", dtype=object)
    cap_r = np.array([c.radius for c in robot.capsules])
    radius_sum = cap_r[capsule] + radii[agent]
    for k in range(n):
        ci = int(capsule[k])
        segments[k] = robot.capsule_segments(q[k])
        a_w, b_w = segments[k, ci]
        seed = a_w + s_axis[k] * (b_w - a_w) + offset[k]
        M = _closest_on_segments(seed, a_w, b_w)
        n_vec = M - seed
        nrm = float(np.linalg.norm(n_vec))
        if nrm < 1e-9:
            ok[k], reason[k] = False, "degenerate direction"
            continue
        e[k] = n_vec / nrm
        p_M[k] = M
        joint = robot.capsule_joint[ci]
        pij[k] = robot.data.oMi[joint].actInv(M)
        pk = robot.point_kinematics(q[k], dq[k], ddq[k], joint, pij[k])
        v_M[k], a_M[k], J[k], drift[k] = pk.v, pk.a, pk.J, pk.drift
    nan = np.full((n, nq), np.nan)
    return KinematicStates(q, dq, ddq, capsule, agent, p_M, pij, e, v_M, a_M, J, drift, v_H, radius_sum,
                           segments, nan.copy(), nan.copy(), np.full(n, np.nan), root_pick, ok, reason,
                           np.zeros(n, dtype=bool), np.zeros(n, dtype=bool), np.full(n, "", dtype=object))


def ensure_U(robot: RobotModel, kin: KinematicStates, idx, ws: Workspace) -> None:
    """Fill in U (admissible_jerk, one state at a time, exactly as the filter calls it), the gain
    G and u_ok for the states idx of kin (in place; those already known are skipped). U is
    lambda-independent but costs more than the rest of a draw, so it is computed only for the
    states that get placed (and for all of them by `sufficient_condition`)."""
    lim = robot.limits
    joint_index = joint_limit_index(lim)
    for k in np.atleast_1d(idx):
        k = int(k)
        if kin.u_known[k]:
            continue
        kin.u_known[k] = True
        if not kin.ok[k]:
            continue
        q, dq, ddq = kin.q[k], kin.dq[k], kin.ddq[k]
        lo, hi = admissible_jerk(ddq, lim, ws.tau, q, dq)
        kin.lo[k], kin.hi[k] = lo, hi
        g = kin.J[k].T @ kin.e[k]
        kin.gain[k] = float(np.sum(np.maximum(g * hi, g * lo)))
        if not all(np.all(phi <= 1e-9) for u in (lo, hi)
                   for phi in joint_indices(*step_joints(q, dq, ddq, u, ws.tau), lim, joint_index)):
            kin.u_reason[k] = "joint limits: index not held"
        elif ws.min_gain is not None and kin.gain[k] < ws.min_gain:
            kin.u_reason[k] = "gain below min_gain"
        else:
            kin.u_ok[k] = True


class KinematicPool:
    """The kinematic draws of one seed and workspace, drawn lazily batch by batch and cached,
    so several lambda pairs (a grid) are placed on the very same states."""

    def __init__(self, robot: RobotModel, rng: np.random.Generator, ws: Workspace, batch: int = BATCH):
        self.robot, self.rng, self.ws, self.batch_size = robot, rng, ws, batch
        self.batches: list[KinematicStates] = []

    def batch(self, i: int) -> KinematicStates:
        while len(self.batches) <= i:
            self.batches.append(draw_kinematic_states(self.robot, self.batch_size, self.rng, self.ws))
        return self.batches[i]

    def states(self, n_batches: int) -> KinematicStates:
        return KinematicStates.concat([self.batch(i) for i in range(n_batches)])


# ---- placement on phi = 0 --------------------------------------------------------------------------
@dataclass
class BoundaryStates:
    """Boundary states (phi = 0) and what `phi_dot_min` needs; arrays over the samples."""

    kin: KinematicStates
    p_H: np.ndarray          # (n, 3) human point (on a human capsule axis), m
    rho: np.ndarray          # (n,) centre-line distance |M - H|, m
    d: np.ndarray            # (n,) surface distance rho - r, m (from distance_derivatives)
    d_dot: np.ndarray        # m/s
    d_ddot: np.ndarray       # m/s^2
    phi: np.ndarray          # (n,) the index (6) at the state (safety_index): |phi| < PHI_TOL
    params: IndexParams
    draws: int = 0           # kinematic states drawn to get these
    rejected: dict = field(default_factory=dict)  # reason -> count

    def __len__(self) -> int:
        return len(self.d)

    @property
    def delta(self) -> np.ndarray:
        """(n, 9) relative state [M - H, v_M - v_H, a_M] (eq. 9 at time k, a_H = 0)."""
        k = self.kin
        return np.concatenate([k.p_M - self.p_H, k.v_M - k.v_H, k.a_M], axis=1)


def place_on_boundary(kin: KinematicStates, params: IndexParams, ws: Workspace, robot: RobotModel):
    """Step 2 of the module docstring for every candidate at once.
    Returns (mask, p_H (n, 3), rho (n,), reasons (n,))."""
    n = len(kin)
    l1, l2, dmin = params.lambda1, params.lambda2, params.d_min
    mask = kin.ok.copy()
    reasons = kin.reason.copy()
    r = kin.radius_sum
    dv = kin.v_M - kin.v_H
    w_dot = np.einsum("ij,ij->i", kin.e, dv)                      # d-dot, constant along the ray
    s2 = np.maximum(np.einsum("ij,ij->i", dv, dv) - w_dot * w_dot, 0.0)
    e_da = np.einsum("ij,ij->i", kin.e, kin.a_M)
    # rho^3 - 2 r rho^2 - c1 rho + l2 s2 = 0 (the cubic of the docstring times -1): companion matrix
    c1 = dmin * dmin - r * r - l1 * w_dot - l2 * e_da
    comp = np.zeros((n, 3, 3))
    comp[:, 0, 0], comp[:, 0, 1], comp[:, 0, 2] = 2.0 * r, c1, -l2 * s2
    comp[:, 1, 0] = comp[:, 2, 1] = 1.0
    roots = np.linalg.eigvals(comp)
    real = np.abs(roots.imag) <= 1e-7 * np.maximum(1.0, np.abs(roots.real))
    rho = np.where(real & (roots.real > 0), roots.real, np.nan)
    rr, ww, ss, ee = r[:, None], w_dot[:, None], s2[:, None], e_da[:, None]

    def phi_of(x):
        return dmin * dmin - (x - rr) ** 2 - l1 * ww - l2 * (ss / x + ee)

    for _ in range(4):  # Newton polish on phi itself
        dphi = -2.0 * (rho - rr) + l2 * ss / (rho * rho)
        step = np.where(np.abs(dphi) > 0, phi_of(rho) / np.where(dphi == 0, 1.0, dphi), 0.0)
        rho = rho - step
    lo_rho, hi_rho = rr + dmin, rr + ws.d_max
    good = (np.abs(phi_of(rho)) < PHI_TOL) & (rho >= lo_rho - 1e-12) & (rho <= hi_rho + 1e-12)
    rho = np.where(good, np.clip(rho, lo_rho, hi_rho), np.nan)
    # distinct roots in range, sorted; pick one with root_pick
    rho = np.sort(rho, axis=1)                                      # NaN last
    dup = np.zeros_like(good)
    dup[:, 1:] = np.abs(np.diff(rho, axis=1)) < 1e-9
    rho[dup] = np.nan
    rho = np.sort(rho, axis=1)
    count = np.sum(~np.isnan(rho), axis=1)
    none = mask & (count == 0)
    reasons[none] = "no boundary point with d in [d_min, d_max]"
    mask &= count > 0
    pick = np.minimum((kin.root_pick * np.maximum(count, 1)).astype(int), np.maximum(count - 1, 0))
    rho_sel = np.where(mask, rho[np.arange(n), pick], 1.0)
    p_H = kin.p_M - rho_sel[:, None] * kin.e
    below = mask & (p_H[:, 2] < 0.0)
    reasons[below] = "human point below the floor"
    mask &= ~below
    if ws.require_critical:
        cap_r = np.array([cap.radius for cap in robot.capsules])
        c = _closest_on_segments(p_H[:, None, :], kin.segments[:, :, 0], kin.segments[:, :, 1])
        surf = np.linalg.norm(p_H[:, None, :] - c, axis=2) - cap_r[None, :]
        own = surf[np.arange(n), kin.capsule]
        closer = mask & np.any(surf < own[:, None] - 1e-9, axis=1)
        reasons[closer] = "another robot capsule is closer"
        mask &= ~closer
    return mask, p_H, rho_sel, reasons


def sample_boundary_states(
    robot: RobotModel | None, params: IndexParams, n: int, rng: np.random.Generator, human_speed_max: float | None = None,
    *, workspace: Workspace | None = None, pool: KinematicPool | None = None, max_draws: int | None = None,
    **workspace_fields,
) -> BoundaryStates:
    """n random states on phi = 0 (module docstring, "Sampling the boundary").

    The workspace is `workspace` (default Workspace(): full joint limits, human <= 1.6 m/s,
    d <= 1.5 m) with `human_speed_max` (m/s; None keeps the workspace's, 1.6 by default) and any
    other Workspace field given as a keyword (speed_fraction=..., capsules=..., d_max=...). Kinematic
    states are drawn from `rng` in batches of BATCH until n have been placed (or `max_draws`,
    default 200 n, is reached: then fewer are returned). `pool` reuses the draws of another call
    (same seed and workspace): what `feasibility_grid` does. `rejected` counts every reason.
    """
    check_lambdas(params.lambda1, params.lambda2)
    robot = robot if robot is not None else default_robot()
    if n < 1:
        raise ValueError(f"n = {n}: ask for at least one boundary state")
    ws = workspace if workspace is not None else Workspace()
    if human_speed_max is not None:
        workspace_fields["human_speed_max"] = human_speed_max
    ws = replace(ws, **workspace_fields)
    if pool is None:
        pool = KinematicPool(robot, rng, ws)
    elif pool.ws != ws:
        raise ValueError("the pool was drawn for another workspace")
    max_draws = 200 * max(n, 1) if max_draws is None else max_draws
    parts, got, i, rejected = [], 0, 0, {}
    while got < n and i * pool.batch_size < max_draws:
        kin = pool.batch(i)
        i += 1
        mask, p_H, rho, reasons = place_on_boundary(kin, params, ws, robot)
        placed = np.flatnonzero(mask)
        ensure_U(robot, kin, placed, ws)
        bad_u = placed[~kin.u_ok[placed]]
        mask[bad_u] = False
        reasons[bad_u] = kin.u_reason[bad_u]
        for rsn in reasons[~mask]:
            rejected[rsn] = rejected.get(rsn, 0) + 1
        idx = np.flatnonzero(mask)[: n - got]
        parts.append((kin.take(idx), p_H[idx], rho[idx]))
        got += len(idx)
    kin = KinematicStates.concat([p[0] for p in parts])
    p_H = np.concatenate([p[1] for p in parts])
    rho = np.concatenate([p[2] for p in parts])
    m = len(rho)
    d, d_dot, d_ddot, phi = (np.zeros(m) for _ in range(4))
    for k in range(m):
        delta = np.r_[kin.p_M[k] - p_H[k], kin.v_M[k] - kin.v_H[k], kin.a_M[k]]
        d[k], d_dot[k], d_ddot[k] = distance_derivatives(delta, float(kin.radius_sum[k]))
        phi[k] = safety_index(d[k], d_dot[k], d_ddot[k], params)
    return BoundaryStates(kin, p_H, rho, d, d_dot, d_ddot, phi, params, i * pool.batch_size, rejected)


# ---- the inner LP of (7) ---------------------------------------------------------------------------
def phi_dot(bs: BoundaryStates, u: np.ndarray) -> np.ndarray:
    """phi-dot at each boundary state for joint jerks u (n, 6): c0 - lambda2 g'u (see (7'))."""
    c0, g = phi_dot_terms(bs)
    return c0 - bs.params.lambda2 * np.einsum("ij,ij->i", g, u)


def phi_dot_terms(bs: BoundaryStates) -> tuple[np.ndarray, np.ndarray]:
    """(c0 (n,), g (n, 6)) of phi-dot = c0 - lambda2 g'u, from the derivation in the module docstring."""
    k, p = bs.kin, bs.params
    e = (k.p_M - bs.p_H) / bs.rho[:, None]
    dv = k.v_M - k.v_H
    da = k.a_M
    d3_free = np.einsum("ij,ij->i", e, k.drift) + 3.0 * (np.einsum("ij,ij->i", dv, da) - bs.d_dot * bs.d_ddot) / bs.rho
    c0 = -2.0 * bs.d * bs.d_dot - p.lambda1 * bs.d_ddot - p.lambda2 * d3_free
    g = np.einsum("nij,ni->nj", k.J, e)
    return c0, g


def phi_dot_min(bs: BoundaryStates) -> tuple[np.ndarray, np.ndarray]:
    """min over u in U of phi-dot (7') at each boundary state, exactly (the box LP's vertex).
    Returns (value (n,), the minimising vertex u* (n, 6))."""
    c0, g = phi_dot_terms(bs)
    u_star = np.where(g > 0, bs.kin.hi, bs.kin.lo)
    return c0 - bs.params.lambda2 * np.einsum("ij,ij->i", g, u_star), u_star


# ---- where a state sits ----------------------------------------------------------------------------
def _arm_lengths(robot: RobotModel) -> float:
    """Longest shoulder (J2) to wrist-centre (J5) distance: the outer edge of the wrist-centre
    workspace (upper arm plus forearm; both lengths are constant on this arm)."""
    robot.forward(robot.home)
    o = robot.data.oMi
    return float(np.linalg.norm(o[3].translation - o[2].translation) + np.linalg.norm(o[5].translation - o[3].translation))


def locate(robot: RobotModel, bs: BoundaryStates, idx) -> list[dict]:
    """Where the given boundary states sit: configuration, singular values, gains, reach."""
    r_max = _arm_lengths(robot)
    val, _ = phi_dot_min(bs)
    c0, g = phi_dot_terms(bs)
    out = []
    z = np.zeros(robot.nq)
    for k in np.atleast_1d(idx):
        k = int(k)
        kin = bs.kin
        q = kin.q[k]
        robot.forward(q)
        o = robot.data.oMi
        wc = o[5].translation
        stretch = float(np.linalg.norm(wc - o[2].translation))
        tool = robot.point_kinematics(q, z, z, robot.model.frames[robot.tool_frame_id].parentJoint,
                                      robot.model.frames[robot.tool_frame_id].placement.translation)
        sv_tool = np.linalg.svd(tool.J, compute_uv=False)
        sv_point = np.linalg.svd(kin.J[k], compute_uv=False)
        ci = int(kin.capsule[k])
        out.append({
            "phi_dot_min": float(val[k]),
            "capsule_id": robot.capsules[ci].id,
            "capsule": robot.capsules[ci].name,
            "human_capsule": HUMAN_CAPSULE_NAMES[int(kin.agent[k])],
            "q_deg": [round(float(x), 1) for x in np.degrees(q)],
            "dq_frac": [round(float(x), 2) for x in kin.dq[k] / robot.limits.velocity],
            "d": float(bs.d[k]), "d_dot": float(bs.d_dot[k]), "d_ddot": float(bs.d_ddot[k]),
            "human_speed": float(np.linalg.norm(kin.v_H[k])),
            "robot_point_speed": float(np.linalg.norm(kin.v_M[k])),
            "drift_norm": float(np.linalg.norm(kin.drift[k])),
            "gain": float(kin.gain[k]),                         # max_{u in U} e'J u, m/s^3
            "directional_gain": float(np.linalg.norm(g[k])),    # |J'e|, m/rad
            "sigma_min_point": float(sv_point[-1]),             # 3rd singular value of J at M, m/rad
            "sigma_min_tool": float(sv_tool[-1]),               # of the tool-tip position Jacobian
            "reach_j1": float(np.hypot(wc[0], wc[1])),          # wrist centre from the J1 axis, m
            "edge_distance": float(r_max - stretch),            # wrist centre to the outer edge, m
            "sin_q5": float(abs(np.sin(q[4]))),                 # wrist singularity at 0
            "uncontrolled": float(c0[k]),
        })
    return out


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def _clusters(info: list[dict], viol: np.ndarray) -> dict:
    """Violation share in the lowest and highest decile of each indicator against the overall share."""
    out = {}
    overall = float(viol.mean()) if len(viol) else 0.0
    for key in ("sigma_min_tool", "sigma_min_point", "directional_gain", "gain", "edge_distance", "reach_j1",
                "sin_q5", "robot_point_speed", "drift_norm", "human_speed", "d"):
        x = np.array([i[key] for i in info])
        if len(x) < 20:
            continue
        lo_t, hi_t = np.quantile(x, [0.1, 0.9])
        low, high = viol[x <= lo_t], viol[x >= hi_t]
        out[key] = {"overall": overall,
                    "lowest_decile": float(low.mean()) if len(low) else float("nan"),
                    "highest_decile": float(high.mean()) if len(high) else float("nan"),
                    "median_violating": float(np.median(x[viol])) if viol.any() else float("nan"),
                    "median_all": float(np.median(x))}
    return out


def _summary(clusters: dict, share: float, n_viol: int, per_capsule: dict) -> str:
    """One line: do the violations cluster near singularities, at the workspace edge, at speed?
    A factor is named when the violation share in its worst decile is at least twice the overall
    share (the deciles hold ~10 % of the samples each, so with few violations this is noisy)."""
    if n_viol == 0:
        return "no sampled boundary state violates (7)"

    def rr(key, end):
        c = clusters.get(key)
        if not c or c["overall"] == 0 or not math.isfinite(c[end]):
            return float("nan")
        return c[end] / c["overall"]

    factors = {
        "near an arm singularity (lowest decile of sigma_min of the tool Jacobian)": rr("sigma_min_tool", "lowest_decile"),
        "where the critical point can hardly move along the normal (lowest decile of |J'e|)": rr("directional_gain", "lowest_decile"),
        "where U leaves little helpful jerk (lowest decile of G)": rr("gain", "lowest_decile"),
        "near the wrist singularity (lowest decile of |sin q5|)": rr("sin_q5", "lowest_decile"),
        "at the workspace edge (lowest decile of the wrist centre's distance to it)": rr("edge_distance", "lowest_decile"),
        "far from the J1 axis (highest decile of the wrist centre's reach)": rr("reach_j1", "highest_decile"),
        "at high joint speed (highest decile of the jerk drift)": rr("drift_norm", "highest_decile"),
        "with a fast human (highest decile of its speed)": rr("human_speed", "highest_decile"),
    }
    named = [f"{k}: {v:.1f}x" for k, v in sorted(factors.items(), key=lambda kv: -np.nan_to_num(kv[1])) if v >= 2.0]
    parts = [f"{n_viol} violations ({100 * share:.2f} %)"]
    parts.append("they cluster " + "; ".join(named) if named else
                 "no location factor reaches twice the overall share in its worst decile")
    def top(keys):
        vals = [factors[k] for k in keys if math.isfinite(factors[k])]
        return f"{max(vals):.1f}x" if vals else "n/a"

    keys = list(factors)
    parts.append(f"singularity factors up to {top(keys[:4])}, workspace-edge factors up to {top(keys[4:6])}")
    worst = max(per_capsule.items(), key=lambda kv: kv[1]["share"])
    parts.append(f"worst capsule {worst[0]} ({100 * worst[1]['share']:.1f} % of its samples)")
    return "; ".join(parts)


def _evaluate(robot: RobotModel, bs: BoundaryStates, n_worst: int) -> dict:
    val, _ = phi_dot_min(bs)
    viol = val > 0.0
    n = len(val)
    share = float(viol.mean()) if n else float("nan")
    info = locate(robot, bs, np.arange(n))
    per_capsule = {}
    for ci in sorted(set(int(c) for c in bs.kin.capsule)):
        m = bs.kin.capsule == ci
        per_capsule[robot.capsules[ci].name] = {"samples": int(m.sum()), "violations": int(viol[m].sum()),
                                                "share": float(viol[m].mean())}
    order = np.argsort(-val)
    worst = [info[k] for k in order[:n_worst] if val[k] > 0]
    clusters = _clusters(info, viol)
    return {
        "lambda1": bs.params.lambda1, "lambda2": bs.params.lambda2, "d_min": bs.params.d_min,
        "samples": n, "draws": bs.draws, "rejected": dict(bs.rejected),
        "violations": int(viol.sum()), "share": share, "share_ci95": _wilson(int(viol.sum()), n),
        "violations_approaching": int((viol & (bs.d_dot < 0)).sum()),
        "max_phi_dot_min": float(val.max()) if n else float("nan"),
        "max_abs_phi": float(np.max(np.abs(bs.phi))) if n else 0.0,
        "worst": worst, "per_capsule": per_capsule, "clusters": clusters,
        "summary": _summary(clusters, share, int(viol.sum()), per_capsule),
    }


def verify_index(robot: RobotModel | None, params: IndexParams, samples: int = 2000, seed: int = 0,
                 workspace: Workspace | None = None, n_worst: int = 10) -> dict:
    """Condition (7) by sampling: `samples` boundary states of `workspace` (default Workspace())
    drawn from numpy's default_rng(seed); the share where no admissible jerk gives phi-dot <= 0
    (with a 95 % Wilson interval), the n_worst worst states and where they sit (`locate`), the
    share per robot capsule, the violation share in the lowest / highest decile of each location
    indicator (`clusters`) and a one-line `summary`. JSON-serialisable."""
    ws = workspace if workspace is not None else Workspace()
    robot = robot if robot is not None else default_robot()
    bs = sample_boundary_states(robot, params, samples, np.random.default_rng(seed), workspace=ws)
    out = _evaluate(robot, bs, n_worst)
    out["seed"] = seed
    out["workspace"] = asdict(ws)
    return out


def feasibility_grid(robot: RobotModel | None, lambda1s, lambda2s, samples: int = 500, seed: int = 0,
                     workspace: Workspace | None = None, d_min: float = 0.05) -> np.ndarray:
    """Violation share of (7) for each pair: out[i, j] for (lambda1s[i], lambda2s[j]). Every pair
    is placed on the same kinematic draws (one seed). Pairs the theory forbids (complex roots,
    lambda2 > lambda1^2 / 4) are NaN."""
    ws = workspace if workspace is not None else Workspace()
    robot = robot if robot is not None else default_robot()
    pool = KinematicPool(robot, np.random.default_rng(seed), ws)
    out = np.full((len(lambda1s), len(lambda2s)), np.nan)
    for i, l1 in enumerate(lambda1s):
        for j, l2 in enumerate(lambda2s):
            try:
                p = IndexParams(d_min=d_min, lambda1=float(l1), lambda2=float(l2))
            except ValueError:
                continue
            bs = sample_boundary_states(robot, p, samples, pool.rng, workspace=ws, pool=pool)
            val, _ = phi_dot_min(bs)
            out[i, j] = float((val > 0).mean()) if len(val) else np.nan
    return out


# ---- the sufficient condition ------------------------------------------------------------------------
def bound_terms(kin: KinematicStates, d_min: float, d_max: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per kinematic state x: a_x, b_x, c_x with min_u phi-dot <= a_x + lambda1 b_x + lambda2 c_x at
    every placement of x on phi = 0 with d in [d_min, d_max] (module docstring, the derivation of (SC))."""
    r = kin.radius_sum
    dv = kin.v_M - kin.v_H
    w = -np.einsum("ij,ij->i", kin.e, dv)               # closing speed
    e_da = np.einsum("ij,ij->i", kin.e, kin.a_M)
    dvda = np.einsum("ij,ij->i", dv, kin.a_M)
    wp = np.maximum(w, 0.0)
    a = wp * (2.0 * d_max + 3.0 * (d_max ** 2 - d_min ** 2) / (d_max + r))
    b = -e_da
    # -3 dv'da / rho over rho in [r + d_min, r + d_max]: the larger end value
    t1 = -3.0 * dvda / (r + d_min)
    t2 = -3.0 * dvda / (r + d_max)
    c = -np.einsum("ij,ij->i", kin.e, kin.drift) + np.maximum(t1, t2) - kin.gain
    return a, b, c


def phi_dot_upper_bound(bs: BoundaryStates, d_max: float) -> np.ndarray:
    """a_x + lambda1 b_x + lambda2 c_x (`bound_terms`) at each boundary state: an upper bound of
    `phi_dot_min` that depends on the placement only through d <= d_max (tests check it)."""
    p = bs.params
    a, b, c = bound_terms(bs.kin, p.d_min, d_max)
    return a + p.lambda1 * b + p.lambda2 * c


def sufficient_condition(robot: RobotModel | None, params: IndexParams, draws: int = 4096, seed: int = 0,
                         workspace: Workspace | None = None) -> tuple[bool, float, dict]:
    """The sufficient condition (SC) of the module docstring for params' lambdas on a workspace.

    The constants W, V, A, D, g_min, r_min are the extremes over the first `draws` kinematic
    states (rounded up to whole batches) of default_rng(seed) on `workspace` that pass its
    lambda-independent checks: the same draws `verify_index(..., seed)` places, so whenever
    `holds` every boundary state it samples with at most that many draws satisfies (7).

    Returns (holds, margin, details); margin (m^2/s^2, the units of phi-dot) is
    lambda2 (g_min - D - 3 V A / rho_min) - W (2 d_max + 3 (d_max^2 - d_min^2) / (d_max + r_min)) - lambda1 A,
    >= 0 iff (SC) holds. details has the constants, `lambda2_required` for this lambda1,
    `holds_pointwise` / `margin_pointwise` (the tighter state-by-state bound) and `smallest_pair`:
    the pair on lambda2 = lambda1^2 / 4 with the smallest lambda1 that meets (SC) (None if
    g_min <= D + 3 V A / rho_min: then (SC) holds for no pair on this workspace).
    """
    ws = workspace if workspace is not None else Workspace()
    robot = robot if robot is not None else default_robot()
    pool = KinematicPool(robot, np.random.default_rng(seed), ws)
    n_batches = max(1, math.ceil(draws / pool.batch_size))
    for i in range(n_batches):
        b = pool.batch(i)
        ensure_U(robot, b, np.arange(len(b)), ws)
    kin = pool.states(n_batches)
    kin = kin.take(np.flatnonzero(kin.ok & kin.u_ok))
    l1, l2, dmin, dmax = params.lambda1, params.lambda2, params.d_min, ws.d_max
    dv = kin.v_M - kin.v_H
    W = float(np.max(np.maximum(-np.einsum("ij,ij->i", kin.e, dv), 0.0)))
    V = float(np.max(np.linalg.norm(dv, axis=1)))
    A = float(np.max(np.linalg.norm(kin.a_M, axis=1)))
    D = float(np.max(np.abs(np.einsum("ij,ij->i", kin.e, kin.drift))))
    g_min = float(np.min(kin.gain))
    r_min = float(np.min(kin.radius_sum))
    rho_min = r_min + dmin
    K = D + 3.0 * V * A / rho_min
    lhs_w = W * (2.0 * dmax + 3.0 * (dmax ** 2 - dmin ** 2) / (dmax + r_min))
    margin = l2 * (g_min - K) - lhs_w - l1 * A
    a, b, c = bound_terms(kin, dmin, dmax)
    margin_pw = -float(np.max(a + l1 * b + l2 * c))
    lambda2_required = (lhs_w + l1 * A) / (g_min - K) if g_min > K else math.inf
    smallest = None
    if g_min > K:
        # lambda1^2 (g_min - K) / 4 - A lambda1 - lhs_w = 0
        qa = (g_min - K) / 4.0
        x = (A + math.sqrt(A * A + 4.0 * qa * lhs_w)) / (2.0 * qa)
        smallest = (x, x * x / 4.0)
    details = {
        "W_closing_speed": W, "V_relative_speed": V, "A_point_acceleration": A, "D_drift": D,
        "g_min": g_min, "r_min": r_min, "rho_min": rho_min, "K_uncontrolled": K, "d_max": dmax,
        "lambda2_required": lambda2_required, "smallest_pair": smallest,
        "holds_pointwise": margin_pw >= 0.0, "margin_pointwise": margin_pw,
        "states": len(kin), "draws": len(pool.batches) * pool.batch_size, "workspace": asdict(ws),
    }
    return margin >= 0.0, float(margin), details
