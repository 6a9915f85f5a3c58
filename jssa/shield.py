"""The braking shield: after the QP, a jerk is kept only if the arm can still stop from where it
takes the arm.

Every tick, for the command u the filter chose, the shield follows the time-optimal bounded-jerk
brake (`jssa.braking`) from x_{k+1} = f(x_k, u) and measures, at a few times along it, the
distance from every movable robot capsule to every person, with the people held where they are
and moving on at their estimated velocity (two predictions). u is kept when that brake path stays
d_min + margin clear of everyone, or when it keeps more clearance than braking now would (the
filter's evasion, kept); otherwise the arm brakes now. The brake from x_{k+1} was itself checked
on the tick before, so braking is always an option that was verified against the people as they
were then: the failsafe of the SaRA shield (`../shared/reference/facts.md`, section 5), with the
evasion of JSSA kept wherever it is safe.

Far from everyone the check is skipped: when the closest person is further than d_min + margin
plus how far the arm's points and the people can travel during the brake, no sample can fail.
The same clearance, along a new plan's path with the people as they stand, tells whether a plan
may be loaded (`plan_clearance`): a replan never drives the arm back into a person.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from . import compiled
from .braking import brake_jerk, brake_profile, joint_stop_reach
from .geometry import capsule_clearance
from .dynamics import step_joints
from .jpc import rollout
from .robot import RobotModel


CAPSULE_TOLERANCE = 1e-4
"""m: how much closer than the brake's path a command's brake path may bring a person capsule
within d_min + margin (the solver's and the samples' noise, not a motion)."""


class BrakingShield:
    """The shield of one robot among people (module docstring). `d_min` and `margin` in m;
    `samples`: times along a brake path at which the distances are measured."""

    def __init__(self, robot: RobotModel, movable: np.ndarray, human_radii: np.ndarray, d_min: float,
                 margin: float, tau: float, samples: int = 6, chain: "compiled.SerialChain | None" = None):
        """`chain`: the robot's compiled chain (`jssa.compiled`): the brake paths and their
        clearance run compiled, and `__call__`'s whole choice is one kernel
        (`jssa.compiled_step`); None: the Python reference."""
        self.robot = robot
        self.kernels = None if chain is None else compiled.CompiledShieldKernels(chain, np.flatnonzero(movable))
        self.data = robot.model.createData()   # its own: the tick's kinematics stay in robot.data
        self.movable = np.flatnonzero(movable)
        self.robot_radii = np.array([robot.capsules[i].radius for i in self.movable])
        self.human_radii = np.asarray(human_radii, dtype=float)
        # the per-person-capsule clearances of a command's and of the brake's path (`__call__`),
        # allocated once: the step fills them
        self._kept_h, self._brake_h = np.empty(len(self.human_radii)), np.empty(len(self.human_radii))
        self.d_min = d_min
        self.margin = margin
        self.tau = tau
        self.fractions = np.linspace(0.0, 1.0, samples)
        self.reach = robot.reach
        lim = robot.limits
        self.amax, self.jmax = lim.acceleration, lim.jerk
        self.reach_list, self.amax_list, self.jmax_list = self.reach.tolist(), self.amax.tolist(), self.jmax.tolist()
        self.brakes = 0    # ticks on which the shield replaced the filter's command
        self._choice = None
        if self.kernels is not None:   # the whole choice of `__call__` in one kernel a tick
            from .compiled_step import CompiledShieldChoice
            self._choice = CompiledShieldChoice(self)

    def segments(self, qs: np.ndarray) -> np.ndarray:
        """World endpoints of the movable capsules at each posture of qs (m x n): (m, c, 2, 3)."""
        if self.kernels is not None:
            return self.kernels.segments(qs)
        model, data = self.robot.model, self.data
        out = np.empty((len(qs), len(self.movable), 2, 3))
        joints = self.robot.capsule_joint
        ends = self.robot.capsule_in_joint
        for s, q in enumerate(qs):
            pin.forwardKinematics(model, data, q)
            for c, i in enumerate(self.movable.tolist()):
                M = data.oMi[joints[i]]
                a, b = ends[i]
                out[s, c, 0] = M.act(a)
                out[s, c, 1] = M.act(b)
        return out

    def clearance(self, qs: np.ndarray, times: np.ndarray, human_segments: np.ndarray,
                  human_velocity: np.ndarray | None, human_radii: np.ndarray | None = None,
                  per_h: np.ndarray | None = None) -> float:
        """The smallest robot x person surface distance (m) over the postures qs at the times
        (s), the people held still and, with `human_velocity`, also moved on at it; `per_h`
        (n_h,), if given, receives the smallest per person capsule."""
        if self.kernels is not None and per_h is None:
            return self.kernels.clearance(qs, times, human_segments, human_velocity,
                                          self.human_radii if human_radii is None else human_radii)
        robot = self.segments(qs)
        radii = self.human_radii if human_radii is None else human_radii
        d = capsule_clearance(robot, self.robot_radii, np.broadcast_to(human_segments, (len(qs),) + human_segments.shape),
                              radii)
        if human_velocity is not None:
            moved = human_segments[None] + times[:, None, None, None] * human_velocity[None]
            d = np.minimum(d, capsule_clearance(robot, self.robot_radii, moved, radii))
        if per_h is not None:
            per_h[:] = d.min(axis=(0, 1))
        return float(d.min())

    def reach_bound(self, dq: np.ndarray, ddq: np.ndarray, u: np.ndarray, v_human: float) -> float:
        """How far (m) the arm's points and the people (`v_human`, m/s) can close in together
        during the tick with jerk u and the brake after it, in plain floats: per joint, the speed
        never exceeds v_peak = |v| + a^2 / (2 jmax) and the brake lasts at most
        (|a| + 2 amax) / jmax + v_peak / amax (v, a after the tick)."""
        tau = self.tau
        t2 = 0.5 * tau * tau
        travel = T = 0.0
        for r, v0, a0, uj, A, J in zip(self.reach_list, dq.tolist(), ddq.tolist(), u.tolist(), self.amax_list,
                                       self.jmax_list):
            v = abs(v0 + tau * a0 + t2 * uj)
            a = abs(a0 + tau * uj)
            v_peak = v + a * a / (2.0 * J)
            Tj = (a + 2.0 * A) / J + v_peak / A
            travel += r * (v_peak * (Tj + tau))
            T = max(T, Tj)
        return travel + v_human * (T + tau)

    def brake_clearance(self, q, dq, ddq, human_segments, human_velocity, d_person: float, v_human: float,
                        per_h: np.ndarray | None = None) -> float:
        """The clearance along the brake from (q, dq, ddq); inf when it cannot come near
        d_min + margin: when `d_person` (the closest movable robot x person distance, m) exceeds
        it by more than the arm's points can travel during the brake (reach times each joint's
        stopping reach) plus the people's (`v_human`, their largest point speed, m/s, for the
        brake's duration). `per_h` (n_h,), if given, receives it per person capsule."""
        if self.kernels is not None:
            return self.kernels.brake_clearance(self.reach, self.amax, self.jmax, self.fractions, q, dq, ddq,
                                                human_segments, human_velocity, self.human_radii, d_person, v_human,
                                                self.d_min + self.margin, per_h)
        profile = brake_profile(q, dq, ddq, self.amax, self.jmax)
        T = float(profile.duration.max())
        travel = float(self.reach @ joint_stop_reach(dq, ddq, self.amax, self.jmax))
        if d_person - travel - v_human * T > self.d_min + self.margin:
            if per_h is not None:
                per_h[:] = math.inf
            return math.inf
        times = T * self.fractions
        qs, _, _ = profile.state_at(times)
        return self.clearance(qs, times, human_segments, human_velocity, per_h=per_h)

    def __call__(self, x_k: tuple[np.ndarray, np.ndarray, np.ndarray], u: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, human_segments: np.ndarray, human_velocity: np.ndarray,
                 d_person: float) -> tuple[np.ndarray, bool]:
        """The command to integrate at x_k (q, dq, ddq): u when its brake path is clear, or
        clearer than braking now; else the brake's jerk (clipped to U = [lo, hi]). Returns
        (command, braked). `d_person`: the closest movable robot x person distance at x_k (m).

        "Clearer than braking now" is person capsule by person capsule: u's brake path must keep
        the closest one further than the brake's does, and bring no capsule closer than the brake
        does unless it stays d_min + margin away. Compared on the closest pair alone, a person
        standing inside the arm let it back out of their body into their arm (campaign episode
        893 at 1.6 m/s)."""
        q, dq, ddq = x_k
        if self._choice is not None:
            u, braked = self._choice(q, dq, ddq, u, lo, hi, human_segments, human_velocity, d_person)
            self.brakes += braked
            return u, braked
        tau = self.tau
        need = self.d_min + self.margin
        v_human = math.sqrt(float(np.vecdot(human_velocity, human_velocity).max()))
        if d_person - self.reach_bound(dq, ddq, u, v_human) > need:
            return u, False
        kept_h, brake_h = self._kept_h, self._brake_h
        kept = self.brake_clearance(*step_joints(q, dq, ddq, u, tau), human_segments, human_velocity, d_person, v_human,
                                    kept_h)
        if kept >= need:
            return u, False
        brake = np.minimum(np.maximum(brake_jerk(dq, ddq, self.amax, self.jmax, tau), lo), hi)
        braking = self.brake_clearance(*step_joints(q, dq, ddq, brake, tau), human_segments, human_velocity, d_person,
                                       v_human, brake_h)
        if kept > braking and bool(np.all(kept_h >= np.minimum(brake_h, need) - CAPSULE_TOLERANCE)):
            return u, False
        self.brakes += 1
        return brake, True

    def plan_clearance(self, x0: np.ndarray, jerks: np.ndarray, human_segments: np.ndarray, every: int = 8,
                       goal_row: int | None = None, enough: float | None = None) -> float:
        """The smallest robot x person distance (m) along a plan of jerks from state x0 (3 x n),
        every `every` ticks and at its end, with the people as they stand; `goal_row`: a human
        capsule the plan is meant to approach (the receiving hand), left out. `enough` (m): the
        caller asks only whether the distance reaches it; the compiled check then stops at the
        first distance below it and may return any value >= enough for a larger one (the
        answer, value >= enough, is the same)."""
        if len(jerks) == 0:
            return math.inf
        rows = np.arange(len(human_segments)) != (-1 if goal_row is None else goal_row)
        if self.kernels is not None:
            return self.kernels.plan_clearance(x0, jerks, self.tau, every, human_segments[rows], self.human_radii[rows],
                                               enough)
        states = rollout(x0, jerks, self.tau)
        idx = np.unique(np.r_[np.arange(0, len(jerks), every), len(jerks) - 1])
        return self.clearance(states[idx, 0], idx * self.tau, human_segments[rows], None, self.human_radii[rows])
