"""Metrics of a run: the paper's Table I entry and the safety and limit figures (`jssa run --json`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .controller import HUMAN_CAUSED, ROBOT_CAUSED

if TYPE_CHECKING:  # pragma: no cover
    from .robot import Limits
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
