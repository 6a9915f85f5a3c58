"""The time-optimal bounded-jerk brake of a joint, and the capsule distances along it.

Each joint with velocity v and acceleration a is brought to rest (v = a = 0) as fast as
|j| <= J and |a| <= A allow: jerk toward the braking acceleration, hold it at -A if it gets there,
then jerk back to zero acceleration exactly as the velocity reaches zero (the classic three-phase
profile, the failsafe of the SaRA shield). Written for v_z > 0, where

    v_z = v + a |a| / (2 J)

is the velocity left after ramping a to zero at full jerk (the sign of v_z says which way the
brake must accelerate; v_z = 0 needs only that ramp). With phase jerks -J, 0, +J:

    triangle (the peak a_p > -A):  a_p = -sqrt(J v + a^2 / 2)
    trapezoid (a_p = -A):          t2 = (v + a^2 / (2 J) - A^2 / J) / A

and t1 = (a - a_p) / J, t3 = -a_p / J. Everything is vectorised over the joints (and over
states), so a brake and its positions at a few sample times cost a few numpy calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np



@dataclass
class BrakeProfile:
    """Per joint (arrays of shape (n,) or (m, n)): the start state, the sign of the braking
    acceleration and the three phase times (s) of the time-optimal brake."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    sign: np.ndarray      # +1: the brake accelerates negatively in the normalised frame
    t1: np.ndarray        # jerk -J (normalised)
    t2: np.ndarray        # acceleration held at -A
    t3: np.ndarray        # jerk +J back to zero acceleration
    jerk: np.ndarray      # J (rad/s^3)

    @property
    def duration(self) -> np.ndarray:
        """Time (s) until the joint is at rest."""
        return self.t1 + self.t2 + self.t3

    def state_at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) of every joint at times t (s) after the start:
        t of shape (k,) gives arrays (k, *shape). Held at rest after the brake ends."""
        t = np.asarray(t, dtype=float)
        tt = t.reshape(t.shape + (1,) * self.p.ndim)
        s, J = self.sign, self.jerk
        v0, a0 = s * self.v, s * self.a        # normalised: the brake accelerates toward -
        # phase 1: jerk -J for t1
        x1 = np.minimum(tt, self.t1)
        p1 = v0 * x1 + 0.5 * a0 * x1 * x1 - J * x1 ** 3 / 6.0
        v1 = v0 + a0 * x1 - 0.5 * J * x1 * x1
        a1 = a0 - J * x1
        # phase 2: constant acceleration a1 (= -A when reached) for t2
        x2 = np.clip(tt - self.t1, 0.0, self.t2)
        p2 = p1 + v1 * x2 + 0.5 * a1 * x2 * x2
        v2 = v1 + a1 * x2
        # phase 3: jerk +J for t3
        x3 = np.clip(tt - self.t1 - self.t2, 0.0, self.t3)
        p3 = p2 + v2 * x3 + 0.5 * a1 * x3 * x3 + J * x3 ** 3 / 6.0
        v3 = v2 + a1 * x3 + 0.5 * J * x3 * x3
        a3 = a1 + J * x3
        return self.p + s * p3, s * v3, s * a3


def brake_profile(p: np.ndarray, v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> BrakeProfile:
    """The time-optimal brake from positions p, velocities v and accelerations a (rad, rad/s,
    rad/s^2; any shape, the limits broadcast) within |a| <= amax and |j| <= jmax."""
    p, v, a = (np.asarray(x, dtype=float) for x in (p, v, a))
    A = np.broadcast_to(amax, v.shape)
    J = np.broadcast_to(jmax, v.shape)
    vz = v + a * np.abs(a) / (2.0 * J)
    sign = np.where(vz >= 0.0, 1.0, -1.0)
    vn, an = sign * v, np.minimum(sign * a, A)           # normalised (v_z >= 0), a within its bound
    an = np.maximum(an, -A)
    ap = -np.sqrt(np.maximum(J * vn + 0.5 * an * an, 0.0))
    ramp_only = np.abs(vz) < 1e-12                        # only a ramp of a to zero is needed
    trapezoid = ap < -A
    ap = np.where(trapezoid, -A, ap)
    t2 = np.where(trapezoid, np.maximum((vn + an * an / (2.0 * J) - A * A / J) / A, 0.0), 0.0)
    t1 = np.maximum((an - ap) / J, 0.0)
    t3 = -ap / J
    # v_z = 0: the acceleration ramps to zero (jerk -sign(a) J); in the normalised frame a >= 0
    # ramps down with jerk -J over a / J, and nothing follows
    t1 = np.where(ramp_only, np.abs(an) / J, t1)
    sign = np.where(ramp_only & (an < 0.0), -sign, sign)
    an = np.where(ramp_only, np.abs(an), an)              # (the ramp's a in the flipped frame)
    t2 = np.where(ramp_only, 0.0, t2)
    t3 = np.where(ramp_only, 0.0, t3)
    return BrakeProfile(p, v, sign * an, sign, t1, t2, t3, np.array(J, dtype=float))


def stopping_distance(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> np.ndarray:
    """An upper bound of how far (rad) a joint moving at v >= 0 with acceleration a still travels
    when it brakes as hard as the limits allow: jerk -jmax until the acceleration is -amax, then
    -amax, then the jerk back to zero acceleration (that last phase bounded by v amax / 2 jmax).
    While the acceleration ramps down the speed can still rise, to at most v + a^2 / 2 jmax."""
    t1 = np.maximum(a + amax, 0.0) / jmax          # time to ramp the acceleration down to -amax
    v1 = np.maximum(v + a * t1 - 0.5 * jmax * t1 * t1, 0.0)  # speed left after the ramp
    v_peak = v + np.maximum(a, 0.0) ** 2 / (2.0 * jmax)
    return v_peak * t1 + v1 * v1 / (2.0 * amax) + v1 * amax / (2.0 * jmax)


def brake_jerk(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray, tau: float,
               out: np.ndarray | None = None) -> np.ndarray:
    """Per joint, the jerk of this tick of the time-optimal bounded-jerk brake to rest
    (|u| <= jmax, |a| <= amax), from velocity v and acceleration a.

    In the direction the joint would still move after the fastest return of its acceleration to
    zero: jerk toward -amax, hold -amax, and on the switching curve v = a^2 / 2 jmax the jerk that
    keeps the joint on it (jmax, exact with constant-jerk steps). The last two ticks are the exact
    two-tick stop u1 = -(v + 1.5 tau a) / tau^2, u2 = -a / tau - u1, used as soon as both lie
    within the bounds, so the joint ends exactly at rest."""
    out = np.empty(len(v)) if out is None else out
    t2 = tau * tau
    for i, (vi, ai, A, J) in enumerate(zip(v.tolist(), a.tolist(), amax.tolist(), jmax.tolist())):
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
        # the hard brake would cross the switching curve: land on it instead
        b = 2.0 * an / tau - J
        c = -(2.0 * J / t2) * (vn + tau * an - an * an / (2.0 * J))
        u = 0.5 * (-b - math.sqrt(max(b * b - 4.0 * c, 0.0)))
        out[i] = sg * min(max(u, -J), J)
    return out


def brake_time(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> np.ndarray:
    """Per joint, the duration (s) of the continuous time-optimal bounded-jerk brake to rest."""
    return brake_profile(np.zeros_like(v), v, a, amax, jmax).duration


def joint_stop_reach(v: np.ndarray, a: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> np.ndarray:
    """Per joint, an upper bound (rad) of how far the joint gets from where it is during the
    bounded-jerk brake, in either direction (`stopping_distance` forward and, for a joint whose
    acceleration already points back, backward)."""
    fwd = stopping_distance(np.maximum(v, 0.0), a, amax, jmax)
    back = stopping_distance(np.maximum(-v, 0.0), -a, amax, jmax)
    return np.maximum(fwd, back)
