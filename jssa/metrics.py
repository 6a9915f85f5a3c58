"""Metrics of a run: the paper's Table I entry and the safety and limit figures (`jssa run --json`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .controller import HUMAN_CAUSED, ROBOT_CAUSED

if TYPE_CHECKING:  # pragma: no cover
    from .human import HumanShape
    from .robot import Limits, RobotModel
    from .scenario import Scenario
    from .simulation import RunLog

TABLE_I_KEYS = ("min_distance", "first_trigger_s", "last_trigger_s", "active_duration_s",
                "mean_critical_velocity", "mean_critical_acceleration")


def _opt(x) -> float | None:
    return None if x is None else float(x)


def run_metrics(log: "RunLog", limits: "Limits", d_min: float, tau: float, goal_q: np.ndarray) -> dict:
    """Every figure of one run. Trigger times are the start times of the first and last ticks
    whose command differed from the nominal; the mean critical velocity and acceleration are the
    norms of the critical pair's relative velocity and acceleration, averaged over active ticks
    (None when the filter never acted). `min_distance` is the critical pair's (Table I, fixtures
    included); the safety counts are of the closest robot x person pair (`log.d_person`), a tick
    below d_min split by who moved into whom (`log.violation`)."""
    active = log.active.astype(bool)
    act_idx = np.flatnonzero(active)
    step_us = log.safety_time_s * 1e6
    u_ratio = np.abs(log.u) / limits.jerk
    switches = np.sum(np.diff(np.r_[0, active.astype(int)]) == 1)  # idle -> active edges
    return {
        "min_distance": float(np.min(log.d)),
        "first_trigger_s": _opt(log.t[act_idx[0]] if act_idx.size else None),
        "last_trigger_s": _opt(log.t[act_idx[-1]] if act_idx.size else None),
        "active_duration_s": float(act_idx.size * tau),
        "mean_critical_velocity": _opt(np.mean(log.rel_velocity[active]) if act_idx.size else None),
        "mean_critical_acceleration": _opt(np.mean(log.rel_acceleration[active]) if act_idx.size else None),
        "min_person_distance": float(np.min(log.d_person)),
        "violation_ticks": int(np.sum(log.d_person < d_min)),
        "robot_caused_violation_ticks": int(np.sum(log.violation == ROBOT_CAUSED)),
        "human_caused_violation_ticks": int(np.sum(log.violation == HUMAN_CAUSED)),
        "collision_ticks": int(np.sum(log.d_person <= 0.0)),
        "infeasible_ticks": int(np.sum(log.infeasible)),
        "max_jerk_ratio": float(np.max(u_ratio)),
        "ticks_at_jerk_bound": int(np.sum(np.any(u_ratio >= 1.0 - 1e-6, axis=1))),
        "max_velocity_ratio": float(np.max(np.abs(log.dq) / limits.velocity)),
        "max_acceleration_ratio": float(np.max(np.abs(log.ddq) / limits.acceleration)),
        "min_joint_range_margin_deg": float(np.degrees(np.min(np.minimum(limits.upper - log.q, log.q - limits.lower)))),
        "final_joint_error_deg": float(np.degrees(np.max(np.abs(log.q[-1] - goal_q)))),
        "triggers": int(switches),
        "active_switches": int(switches),
        "internal_replans": int(np.sum(log.internal_replan)),
        "host_replans": int(np.sum(log.host_replan)),
        "ticks": int(len(log.t)),
        "step_time_us": {
            "median": float(np.median(step_us)),
            "p99": float(np.percentile(step_us, 99)),
            "max": float(np.max(step_us)),
        },
    }


def format_table(metrics: dict) -> str:
    """A short human-readable table of the main figures."""
    def f(v, unit=""):
        if v is None:
            return "-"
        return f"{v:.3f}{unit}" if isinstance(v, float) else f"{v}{unit}"

    rows = [
        ("min distance", f(metrics["min_distance"], " m")),
        ("first / last trigger", f"{f(metrics['first_trigger_s'], ' s')} / {f(metrics['last_trigger_s'], ' s')}"),
        ("active duration", f(metrics["active_duration_s"], " s")),
        ("mean critical velocity", f(metrics["mean_critical_velocity"], " m/s")),
        ("mean critical acceleration", f(metrics["mean_critical_acceleration"], " m/s^2")),
        ("min person distance", f(metrics["min_person_distance"], " m")),
        ("ticks below d_min / colliding", f"{metrics['violation_ticks']} / {metrics['collision_ticks']}"),
        ("ticks below d_min: robot- / human-caused",
         f"{metrics['robot_caused_violation_ticks']} / {metrics['human_caused_violation_ticks']}"),
        ("infeasible ticks", f(metrics["infeasible_ticks"])),
        ("max |u| / u_max", f(metrics["max_jerk_ratio"])),
        ("max |v| / v_max, |a| / a_max", f"{f(metrics['max_velocity_ratio'])}, {f(metrics['max_acceleration_ratio'])}"),
        ("closest joint to its stop", f(metrics["min_joint_range_margin_deg"], " deg")),
        ("final joint error", f(metrics["final_joint_error_deg"], " deg")),
        ("safety step median / p99", f"{metrics['step_time_us']['median']:.0f} / {metrics['step_time_us']['p99']:.0f} us"),
        ("ticks", f(metrics["ticks"])),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


# ---- could a stop have avoided it? -----------------------------------------------------------
STOP_WINDOW_S = 1.0
"""s before the first tick below d_min in which the counterfactual stops start."""
CHECK_TICKS = 32
"""Ticks of a stop checked at once (a stop that fails is dropped at the first batch below d_min)."""


@dataclass
class StopCounterfactual:
    """What a time-optimal bounded-jerk stop could have done about a run's first violation."""

    first_violation_s: float                # start time of the first tick below d_min (s)
    stops: int                              # the start ticks in the window (one stop each)
    latest_avoiding_stop_s: float | None    # how long before the first violation the latest stop
                                            # that keeps d >= d_min starts (s); None: no stop does

    @property
    def unavoidable(self) -> bool:
        """No stop from any state in the window keeps every robot x person distance >= d_min."""
        return self.latest_avoiding_stop_s is None


def person_segments(scenario: "Scenario", ticks: int, tau: float, shape: "HumanShape | None" = None) -> np.ndarray:
    """The capsules of every person at the start of each tick, shape (ticks, 6 x people, 2, 3)
    (m): what the controller was given, rebuilt from the scenario's paths."""
    from .human import HumanShape, human_capsules

    shape = shape or HumanShape()
    track = scenario.pose_track(np.arange(ticks) * tau)
    if scenario.people == 1:
        track = [[p] for p in track]
    return np.array([np.concatenate([human_capsules(p, shape) for p in poses]) for poses in track])


def closest_approach(robot_segments: np.ndarray, robot_radii: np.ndarray, human_segments: np.ndarray,
                     human_radii: np.ndarray) -> float:
    """The smallest surface distance of any robot x human capsule pair at any sample (m; inf for
    no samples): the minimum of `jssa.geometry.capsule_clearance` (leading shapes broadcast), the
    exact distance computed only for the pairs that could be the closest. A pair's distance lies
    between g - h_r - h_h and g, with g the distance of the axis midpoints less the radii and h
    the half-lengths, so only a pair whose lower end is at most the smallest g can hold it."""
    from .geometry import segment_distances

    R, H = robot_segments[..., :, None, :, :], human_segments[..., None, :, :, :]
    shape = np.broadcast_shapes(R.shape, H.shape)
    if 0 in shape:
        return np.inf
    radii = robot_radii[:, None] + human_radii[None, :]
    mid = lambda s: 0.5 * (s[..., 0, :] + s[..., 1, :])  # noqa: E731
    half = lambda s: 0.5 * np.linalg.norm(s[..., 1, :] - s[..., 0, :], axis=-1)  # noqa: E731
    g = np.linalg.norm(mid(R) - mid(H), axis=-1) - radii
    near = np.broadcast_to(g - half(R) - half(H) <= g.min(), shape[:-2])
    R, H = np.broadcast_to(R, shape)[near], np.broadcast_to(H, shape)[near]
    d = segment_distances(R[:, 0], R[:, 1], H[:, 0], H[:, 1]) - np.broadcast_to(radii, near.shape)[near]
    return float(d.min())


def stop_counterfactual(log: "RunLog", robot: "RobotModel", human_segments: np.ndarray, human_radii: np.ndarray,
                        d_min: float, tau: float, window_s: float = STOP_WINDOW_S) -> StopCounterfactual | None:
    """Could the arm have stopped in time? For each tick j in the `window_s` before the first
    tick below d_min (every tick), the arm brakes from its state at the start of j, time-optimally
    within the robot's acceleration and jerk limits (`jssa.braking.brake_profile`), and stays at
    rest to the end of the run, while the people move as recorded (`human_segments`, (ticks, n_h,
    2, 3) m at the start of each tick, `human_radii` (n_h,) m). A stop avoids the violation when
    every robot x person distance stays >= d_min at every tick from j on. The latest start is
    tried first and the first stop that avoids it ends the search. None when the run never goes
    below d_min."""
    from .braking import brake_profile

    below = np.flatnonzero(log.d_person < d_min)
    if below.size == 0:
        return None
    first = int(below[0])
    ticks = len(log.t)
    # the state at the start of tick j is the logged state after tick j - 1
    starts = np.arange(max(1, first - int(round(window_s / tau))), first)
    result = StopCounterfactual(float(log.t[first]), int(starts.size), None)
    if starts.size == 0:  # below d_min from the first tick: no state to stop from
        return result
    robot_radii = np.array([c.radius for c in robot.capsules])
    lim = robot.limits
    brake = brake_profile(log.q[starts - 1], log.dq[starts - 1], log.ddq[starts - 1], lim.acceleration, lim.jerk)
    braking_ticks = np.ceil(brake.duration.max(axis=1) / tau).astype(int)       # per start
    q_brake = brake.state_at(np.arange(braking_ticks.max() + 1) * tau)[0]       # (ticks, starts, n), then at rest

    def clear(s: int, j: int, c: int) -> bool:
        """Stop s (started at tick j) keeps d >= d_min over ticks c .. c + CHECK_TICKS - 1."""
        end = min(c + CHECK_TICKS, ticks)
        split = min(max(j + int(braking_ticks[s]), c), end)                  # braking before, at rest after
        moving = np.array([robot.capsule_segments(q) for q in q_brake[c - j:split - j, s]])
        at_rest = robot.capsule_segments(q_brake[-1, s])[None]
        return min(closest_approach(moving.reshape(-1, *at_rest.shape[1:]), robot_radii, human_segments[c:split],
                                    human_radii),
                   closest_approach(at_rest, robot_radii, human_segments[split:end], human_radii)) >= d_min

    failed_at = first   # where the last stop tried failed: the next (earlier) one is tried there first
    for s in range(starts.size - 1, -1, -1):
        j = int(starts[s])
        if not clear(s, j, failed_at):
            continue
        failed_at = next((c for c in range(j, ticks, CHECK_TICKS) if not clear(s, j, c)), None)
        if failed_at is None:
            result.latest_avoiding_stop_s = float((first - j) * tau)
            break
    return result
