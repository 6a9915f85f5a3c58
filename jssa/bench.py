"""`jssa bench`: how long one control step takes, against the native floor.

The step is timed inside the controller (`Tick.safety_time_s`: critical pair and filter;
`Tick.step_time_s`: the whole tick) over runs of the shipped scenarios. The native floor replays
the same recorded states through the library calls one step makes, with no Python around them:
pinocchio's kinematics and kinematic derivatives, coal's distances through pinocchio's
GeometryModel, and one piqp solve on the ticks where the filter acted. step / floor says what the
Python glue costs.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from .dynamics import TAU
from .robot import RobotModel
from .guard import default_params
from .scenario import load_scenario
from .simulation import controller_for

SCENARIOS = ("approach_retreat", "pick_place", "handover")


def _stats(x_us: np.ndarray) -> dict:
    return {"median": float(np.median(x_us)), "p99": float(np.percentile(x_us, 99)),
            "max": float(np.max(x_us)), "mean": float(np.mean(x_us)), "n": int(x_us.size)}


def record_steps(algo: str, min_steps: int, tau: float = TAU, robot: RobotModel | None = None, paper: bool = False):
    """Run the shipped scenarios (repeatedly) until `min_steps` ticks: per-tick step times and the
    states the floor replays (`paper`: the paper's filter instead of the guard)."""
    robot = robot or RobotModel()
    safety, whole, states = [], [], []
    while len(safety) < min_steps:
        for name in SCENARIOS:
            sc = load_scenario(name)
            ctrl = controller_for(sc, robot, algo, default_params(algo, paper), tau, paper=paper)
            for i in range(int(round(sc.duration / tau))):
                q, dq, ddq = ctrl.q.copy(), ctrl.dq.copy(), ctrl.ddq.copy()
                tick = ctrl.step(sc.human_pose(i * tau))
                safety.append(tick.safety_time_s)
                whole.append(tick.step_time_s)
                states.append((q, dq, ddq, tick.human_segments, tick.pair.joint_id, tick.pair.point_in_joint,
                               tick.active))
    return np.array(safety) * 1e6, np.array(whole) * 1e6, states, robot, ctrl


def native_floor(states, robot: RobotModel, ctrl) -> np.ndarray:
    """Per recorded state, the time (us) of the library calls of one step alone."""
    model, data = robot.model, robot.data
    dist = ctrl.distance
    gm, gd = dist.geom_model, dist.geom_data
    placements = []
    for _, _, _, seg, _, _, _ in states:  # the human placements, built outside the timing
        placements.append([pin.SE3(pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), b - a)
                                   if np.linalg.norm(b - a) > 1e-12 else pin.Quaternion(1, 0, 0, 0), 0.5 * (a + b))
                           for a, b in seg])
    qp = ctrl.filter.qp.qp
    place = pin.SE3.Identity()
    out = np.empty(len(states))
    oMg = gd.oMg
    human = dist.human_geoms
    perf = time.perf_counter
    for k, (q, dq, ddq, _, joint, point, active) in enumerate(states):
        place.translation = point
        P = placements[k]
        t0 = perf()
        pin.framesForwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, gm, gd)
        for g, M in zip(human, P):
            oMg[g] = M
        pin.computeDistances(gm, gd)
        pin.computeForwardKinematicsDerivatives(model, data, q, dq, ddq)
        pin.getPointClassicAccelerationDerivatives(model, data, joint, place, pin.LOCAL_WORLD_ALIGNED)
        if active:
            qp.solve()
        out[k] = perf() - t0
    return out * 1e6


def bench(min_steps: int = 20000, algos=("jssa", "ssa"), tau: float = TAU) -> dict:
    """Step-time distributions for each algorithm, the native floor and their ratio; jssa also as
    the paper's filter (`jssa-paper`), side by side with the guard in the same run."""
    result: dict = {"tau_s": tau, "algorithms": {}}
    robot = RobotModel()
    runs = [(a, False) for a in algos] + ([("jssa", True)] if "jssa" in algos else [])
    for algo, paper in runs:
        safety, whole, states, robot, ctrl = record_steps(algo, min_steps, tau, robot, paper)
        algo = "jssa-paper" if paper else algo
        floor = native_floor(states, robot, ctrl)
        # headless speed: simulated time over wall time of the ticks alone
        result["algorithms"][algo] = {
            "safety_step_us": _stats(safety),
            "tick_us": _stats(whole),
            "native_floor_us": _stats(floor),
            "ratio_median": float(np.median(safety) / np.median(floor)),
            "active_share": float(np.mean([s[-1] for s in states])),
            "realtime_factor": float(tau * 1e6 / np.mean(whole)),
        }
    return result


def format_bench(result: dict) -> str:
    lines = [f"tau = {result['tau_s'] * 1e3:g} ms",
             f"{'algo':10s} {'what':16s} {'median':>8s} {'p99':>8s} {'max':>8s}   (us)"]
    for algo, r in result["algorithms"].items():
        for key, label in (("safety_step_us", "safety step"), ("tick_us", "whole tick"), ("native_floor_us", "native floor")):
            s = r[key]
            lines.append(f"{algo:10s} {label:16s} {s['median']:8.1f} {s['p99']:8.1f} {s['max']:8.1f}")
        lines.append(f"{algo:10s} step / floor (median) = {r['ratio_median']:.2f}; filter active on "
                     f"{100 * r['active_share']:.0f}% of ticks; {r['realtime_factor']:.0f}x real time "
                     f"(ticks only); budget per tick {result['tau_s'] * 1e6:.0f} us")
    return "\n".join(lines)
