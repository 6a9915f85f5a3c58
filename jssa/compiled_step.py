"""The parts of `Controller.step` around the safety filter, compiled (numba), for the compiled
backend: the people's capsules and the velocity estimate of their endpoints (`jssa.human`), the
braking shield's choice (`jssa.shield.BrakingShield.__call__`), the integration (1)
(`jssa.dynamics.step_joints`) and who moved into whom (`Controller._who_moved`).

Each kernel takes its Python reference's steps in the same order, so they agree to round-off
(`tests/test_compiled_step.py`); each is one call a tick, with the arrays it needs made once.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import _brake_clearance, _placements, njit
from .human import RIGHT_ARM, HumanPose, HumanShape, VelocityEstimator
from .shield import CAPSULE_TOLERANCE



# ---- the people: capsules (jssa.human.human_capsules) and the velocity estimate --------------
@njit(cache=True, nogil=True)
def _people_capsules(pose, hands, measured, body, arm_radius, reach, out):
    """`human_capsules` of each person into out (6 p, 2, 3): pose (p, 4) = [x, y, yaw, measured],
    hands (p, 3) the right hand's target (NaN: none), measured (p, 6, 2, 3) a tracked person's
    capsules (taken as they are where pose[i, 3] is 1)."""
    m = body.shape[0]
    for i in range(pose.shape[0]):
        o = i * m
        if pose[i, 3] != 0.0:
            out[o:o + m] = measured[i]
            continue
        x, y = pose[i, 0], pose[i, 1]
        c, s = math.cos(pose[i, 2]), math.sin(pose[i, 2])
        for h in range(m):      # x_world = R(yaw) x_body + (x, y, 0)
            for e in range(2):
                bx, by, bz = body[h, e, 0], body[h, e, 1], body[h, e, 2]
                out[o + h, e, 0] = c * bx - s * by + x
                out[o + h, e, 1] = s * bx + c * by + y
                out[o + h, e, 2] = bz
        if not math.isnan(hands[i, 0]):   # `clamp_hand`: within reach of the shoulder, above the floor
            sh = out[o + RIGHT_ARM, 0]
            r0, r1, r2 = hands[i, 0] - sh[0], hands[i, 1] - sh[1], hands[i, 2] - sh[2]
            n = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            hx, hy, hz = hands[i, 0], hands[i, 1], hands[i, 2]
            if n > reach:
                k = reach / n
                hx, hy, hz = sh[0] + r0 * k, sh[1] + r1 * k, sh[2] + r2 * k
            out[o + RIGHT_ARM, 1, 0] = hx
            out[o + RIGHT_ARM, 1, 1] = hy
            out[o + RIGHT_ARM, 1, 2] = max(hz, arm_radius)


@njit(cache=True, nogil=True)
def _velocity_update(points, prev, vel, first, dt, time_constant, max_speed):
    """`VelocityEstimator.update` in place on (prev, vel): the first sample gives zero, a teleport
    (a point faster than 10 max_speed) restarts at zero, else v += alpha (clip(raw) - v)."""
    flat_p, flat_q, flat_v = points.reshape(-1), prev.reshape(-1), vel.reshape(-1)
    if first:
        flat_q[:] = flat_p
        flat_v[:] = 0.0
        return
    worst = 0.0
    for i in range(flat_p.shape[0]):
        worst = max(worst, abs((flat_p[i] - flat_q[i]) / dt))
    if worst > 10.0 * max_speed:
        flat_q[:] = flat_p
        flat_v[:] = 0.0
        return
    alpha = dt / (dt + time_constant)
    for i in range(flat_p.shape[0]):
        raw = min(max((flat_p[i] - flat_q[i]) / dt, -max_speed), max_speed)
        flat_v[i] += alpha * (raw - flat_v[i])
        flat_q[i] = flat_p[i]


@njit(cache=True, nogil=True)
def _people_step(pose, hands, measured, body, arm_radius, reach, prev, vel, first, dt, time_constant, max_speed,
                 clip):
    """The capsules of every person (a new (6 p, 2, 3) array) and the velocity of their
    endpoints: the estimator's state `vel`, or (clip > 0) a copy clipped to +-clip per axis."""
    segs = np.empty((pose.shape[0] * body.shape[0], 2, 3))
    _people_capsules(pose, hands, measured, body, arm_radius, reach, segs)
    _velocity_update(segs, prev, vel, first, dt, time_constant, max_speed)
    if clip <= 0.0:
        return segs, vel
    out = np.empty_like(vel)
    fo, fv = out.reshape(-1), vel.reshape(-1)
    for i in range(fv.shape[0]):
        fo[i] = min(max(fv[i], -clip), clip)
    return segs, out


class CompiledPeople:
    """`jssa.human.PeopleEstimate` in one kernel a tick (`_people_step`): the same interface and
    the same figures."""

    def __init__(self, shape: HumanShape, people: int, clip: float | None = None):
        est = VelocityEstimator()   # (its time constant and speed limit)
        self.time_constant, self.max_speed = float(est.time_constant), float(est.max_speed)
        self.clip = 0.0 if clip is None else float(clip)
        m = len(shape.segments)
        self._body = np.ascontiguousarray(shape.segments, dtype=float)
        self._arm_radius, self._reach = float(shape.radii[RIGHT_ARM]), float(shape.reach)
        self._pose = np.zeros((people, 4))
        self._hands = np.full((people, 3), np.nan)
        self._measured = np.zeros((people, m, 2, 3))
        self._prev = np.zeros((people * m, 2, 3))
        self._vel = np.zeros((people * m, 2, 3))
        self._first = True

    def reset(self) -> None:
        """Forget the last sample: the next one gives zero velocity."""
        self._first = True
        self._vel[...] = 0.0

    @property
    def velocity(self) -> np.ndarray:
        """The estimate after the last sample (6 p, 2, 3), before the clip (m/s)."""
        return self._vel

    def __call__(self, poses: list[HumanPose], dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(capsules (6 p, 2, 3), their endpoints' velocity (m/s)) for this tick's poses."""
        P, H, M = self._pose, self._hands, self._measured
        for i, pose in enumerate(poses):
            measured = pose.segments is not None
            P[i] = (pose.x, pose.y, pose.yaw, 1.0 if measured else 0.0)
            if measured:
                M[i] = pose.segments
            elif pose.right_hand is None:
                H[i, 0] = math.nan
            else:
                H[i] = pose.right_hand
        segs, vel = _people_step(P, H, M, self._body, self._arm_radius, self._reach, self._prev, self._vel,
                                 self._first, float(dt), self.time_constant, self.max_speed, self.clip)
        self._first = False
        return segs, vel


# ---- the braking shield (jssa.shield.BrakingShield.__call__, jssa.braking.brake_jerk) --------
@njit(cache=True, nogil=True)
def _brake_jerk(v, a, amax, jmax, tau, out):
    """`jssa.braking.brake_jerk`: this tick's jerk of the time-optimal bounded-jerk brake."""
    t2 = tau * tau
    for i in range(v.shape[0]):
        vi, ai, A, J = v[i], a[i], amax[i], jmax[i]
        u1 = -(vi + 1.5 * tau * ai) / t2
        if abs(u1) <= J and abs(-ai / tau - u1) <= J and abs(ai + tau * u1) <= A:
            out[i] = u1
            continue
        s = vi + ai * abs(ai) / (2.0 * J)
        sg = 1.0 if (s > 0.0 or (s == 0.0 and ai < 0.0)) else -1.0
        vn, an = sg * vi, sg * ai
        uh = min(max((-A - an) / tau, -J), J)
        a1 = an + tau * uh
        v1 = vn + tau * an + 0.5 * t2 * uh
        if a1 >= 0.0 or v1 >= a1 * a1 / (2.0 * J):
            out[i] = sg * uh
            continue
        b = 2.0 * an / tau - J
        c = -(2.0 * J / t2) * (vn + tau * an - an * an / (2.0 * J))
        u = 0.5 * (-b - math.sqrt(max(b * b - 4.0 * c, 0.0)))
        out[i] = sg * min(max(u, -J), J)


@njit(cache=True, nogil=True)
def _integrate(q, dq, ddq, u, tau, out):
    """(1): one exact constant-jerk step of every joint into out (3, n) = [q; dq; ddq]."""
    t2 = 0.5 * tau * tau
    t3 = tau * tau * tau / 6.0
    for i in range(q.shape[0]):
        out[0, i] = q[i] + tau * dq[i] + t2 * ddq[i] + t3 * u[i]
        out[1, i] = dq[i] + tau * ddq[i] + t2 * u[i]
        out[2, i] = ddq[i] + tau * u[i]


@njit(cache=True, nogil=True)
def step_joints(q, dq, ddq, u, tau):
    """`jssa.dynamics.step_joints` (1) as a kernel: the next [q; dq; ddq] (3, n), a new array."""
    out = np.empty((3, q.shape[0]))
    _integrate(q, dq, ddq, u, tau, out)
    return out


@njit(cache=True, nogil=True)
def _shield_choice(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, reach, amax, jmax,
                   fractions, need, tau, q, dq, ddq, u, lo, hi, segs, vels, h_radii, d_person):
    """`BrakingShield.__call__`: (the command, braked): u when the brake after it is clear (or
    clearer, capsule by capsule, than braking now), else the brake's jerk clipped to [lo, hi].
    The clearances are capped at `need` (`_clearance`): every comparison below gives what the
    exact ones give (a clearance at or above need passes each of them the same way)."""
    n = q.shape[0]
    v2 = 0.0
    for h in range(vels.shape[0]):
        for e in range(2):
            v2 = max(v2, vels[h, e, 0] * vels[h, e, 0] + vels[h, e, 1] * vels[h, e, 1] + vels[h, e, 2] * vels[h, e, 2])
    v_human = math.sqrt(v2)
    # `reach_bound`: how far the arm's points and the people can close in during the tick and the brake
    t2 = 0.5 * tau * tau
    travel, T = 0.0, 0.0
    for j in range(n):
        v = abs(dq[j] + tau * ddq[j] + t2 * u[j])
        a = abs(ddq[j] + tau * u[j])
        v_peak = v + a * a / (2.0 * jmax[j])
        Tj = (a + 2.0 * amax[j]) / jmax[j] + v_peak / amax[j]
        travel += reach[j] * (v_peak * (Tj + tau))
        T = max(T, Tj)
    if d_person - (travel + v_human * (T + tau)) > need:
        return u.copy(), False
    nh = segs.shape[0]
    kept_h, brake_h = np.empty(nh), np.empty(nh)
    x = np.empty((3, n))
    _integrate(q, dq, ddq, u, tau, x)
    kept = _brake_clearance(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, reach, amax,
                            jmax, fractions, x[0], x[1], x[2], segs, vels, h_radii, d_person, v_human, need, kept_h,
                            need)
    if kept >= need:
        return u.copy(), False
    brake = np.empty(n)
    _brake_jerk(dq, ddq, amax, jmax, tau, brake)
    for j in range(n):
        brake[j] = min(max(brake[j], lo[j]), hi[j])
    _integrate(q, dq, ddq, brake, tau, x)
    braking = _brake_clearance(parent, Rp, pp, axis, v_index, cap_joint, cap_ends, movable, robot_radii, reach, amax,
                               jmax, fractions, x[0], x[1], x[2], segs, vels, h_radii, d_person, v_human, need,
                               brake_h, need)
    if kept > braking:
        clearer = True
        for h in range(nh):
            clearer = clearer and kept_h[h] >= min(brake_h[h], need) - CAPSULE_TOLERANCE
        if clearer:
            return u.copy(), False
    return brake, True


class CompiledShieldChoice:
    """`BrakingShield.__call__` in one kernel a tick (`_shield_choice`), for a shield whose brake
    paths run compiled (`BrakingShield.kernels`)."""

    def __init__(self, shield):
        k = shield.kernels
        self._args = (*k._chain_args, k.robot_radii, np.ascontiguousarray(shield.reach, dtype=float),
                      np.ascontiguousarray(shield.amax, dtype=float), np.ascontiguousarray(shield.jmax, dtype=float),
                      np.ascontiguousarray(shield.fractions, dtype=float), float(shield.d_min + shield.margin),
                      float(shield.tau))
        self._radii = np.ascontiguousarray(shield.human_radii, dtype=float)

    def __call__(self, q, dq, ddq, u, lo, hi, human_segments, human_velocity, d_person: float):
        return _shield_choice(*self._args, q, dq, ddq, u, lo, hi, human_segments, human_velocity, self._radii,
                              float(d_person))



# ---- who moved into whom (jssa.controller.Controller._who_moved) ------------------------------
@njit(cache=True, nogil=True)
def _robot_moves_toward(parent, Rp, pp, axis, v_index, support, cap_joint, pair_robot, rows, d, d_min, q, dq, speed):
    """Whether the robot's point M of some pair below d_min (d, m) moves toward the pair's agent
    point H faster than `speed` (m/s) at (q, dq): v_M . (H - M) / |H - M| > speed, with
    v_M = sum_j (z_j x (M - o_j)) dq_j over the joints j that move M's body; rows: the pair
    table's [d, M, H, ...] of every pair."""
    nj = parent.shape[0]
    R = np.empty((nj, 3, 3))
    O = np.empty((nj, 3))
    rot = np.empty((2, 3, 3))
    placed = False
    for k in range(d.shape[0]):
        if not d[k] < d_min:
            continue
        m0, m1, m2 = rows[k, 1], rows[k, 2], rows[k, 3]
        t0, t1, t2 = rows[k, 4] - m0, rows[k, 5] - m1, rows[k, 6] - m2
        norm = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if norm < 1e-9:
            continue
        if not placed:
            _placements(parent, Rp, pp, axis, v_index, q, R, O, rot)
            placed = True
        body = cap_joint[pair_robot[k]]
        v0 = v1 = v2 = 0.0
        for j in range(1, nj):
            if not support[j, body]:
                continue
            z0 = R[j, 0, 0] * axis[j, 0] + R[j, 0, 1] * axis[j, 1] + R[j, 0, 2] * axis[j, 2]
            z1 = R[j, 1, 0] * axis[j, 0] + R[j, 1, 1] * axis[j, 1] + R[j, 1, 2] * axis[j, 2]
            z2 = R[j, 2, 0] * axis[j, 0] + R[j, 2, 1] * axis[j, 1] + R[j, 2, 2] * axis[j, 2]
            r0, r1, r2 = m0 - O[j, 0], m1 - O[j, 1], m2 - O[j, 2]
            w = dq[v_index[j]]
            v0 += (z1 * r2 - z2 * r1) * w
            v1 += (z2 * r0 - z0 * r2) * w
            v2 += (z0 * r1 - z1 * r0) * w
        if (v0 * t0 + v1 * t1 + v2 * t2) / norm > speed:
            return True
    return False


class CompiledWhoMoved:
    """`Controller._who_moved`'s test in one kernel (`_robot_moves_toward`) on the pair table's
    rows of the tick's compiled critical pair: `(rows, d, d_min, q, dq, speed) -> bool`."""

    def __init__(self, chain, pair_robot: np.ndarray):
        c = chain
        self._args = (c.parent, c.R_placement, c.p_placement, c.axis, c.v_index, c.support, c.capsule_joint,
                      np.ascontiguousarray(pair_robot, dtype=np.int64))

    def __call__(self, rows, d, d_min: float, q, dq, speed: float) -> bool:
        return _robot_moves_toward(*self._args, rows, d, float(d_min), q, dq, float(speed))
