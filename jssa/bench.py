"""`jssa bench`: how long one control step takes, case by case (filter, constraint mode, one or
two people, with or without the table), the compiled step against its Python reference
(`--backend reference`) and against its native floor, all in the same run.

The step is timed inside the controller (`Tick.safety_time_s`: the critical pair, the filter and,
for the guard, the shield; `Tick.step_time_s`: the whole tick) over runs of the shipped scenarios,
the compiled and the reference controller alternating scenario by scenario. A planning tick is
one on which the host's plan was computed (loaded or refused by the plan check) or the internal
replan's stop: its whole tick, and the planning alone in it (the task's plan with the handover's
IK, the plan check, the stop), are reported apart.

The native floor is the time a safety step spends in native code, measured in that step
(`NativeClock`): every call it makes to a numba kernel (`jssa.compiled`, `jssa.compiled_plan`,
`jssa.compiled_qp`, `jssa.compiled_step`), to
pinocchio's algorithms (coal's distances run inside them) and to piqp is timed where it is made,
with the same calls between ticks: nothing replayed, and no call the step does not make.
step / floor is what the Python around that code costs (the clock's own two reads a call count as
Python: the ratio errs high).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import piqp
import pinocchio as pin

from .dynamics import TAU
from .guard import default_params
from .progress import ProgressOption, counting
from .robot import RobotModel
from .scenario import Scenario, load_scenario

SCENARIOS = ("approach_retreat", "pick_place", "handover")


@dataclass(frozen=True)
class Case:
    """One configuration the step is timed in."""

    name: str
    algo: str = "jssa"
    paper: bool = False          # jssa: the paper's filter (else the guard)
    constraints: str = "single"  # the paper's jssa: its critical pair (single) or a row per pair (all)
    people: int = 1              # 2: a second person walks the first one's path mirrored, 0.5 m further out
    fixtures: bool = True        # the scenarios' table (pick_place's) kept; False: removed

    @property
    def what(self) -> str:
        filt = ("the paper's jssa" + (", every pair" if self.constraints == "all" else ", its single pair")
                if self.paper else "the guard" if self.algo == "jssa" else self.algo)
        people = "1 person" if self.people == 1 else f"{self.people} people"
        return f"{filt}, {people}, {'with' if self.fixtures else 'without'} the table"


CASES = (
    Case("guard"),
    Case("guard-2p", people=2),
    Case("guard-no-table", fixtures=False),
    Case("paper", paper=True),
    Case("paper-all", paper=True, constraints="all"),
    Case("paper-all-2p", paper=True, constraints="all", people=2),
    Case("ssa", "ssa"),
    Case("cbf", "cbf"),
    Case("ssm", "ssm"),
)
CASE_NAMES = tuple(c.name for c in CASES)
BACKENDS = ("compiled", "reference")


def case_scenario(name: str, case: Case) -> Scenario:
    """A shipped scenario as the case runs it: a second person added, the table removed."""
    sc = load_scenario(name)
    if case.people == 2:
        path = sc.path.copy()
        path[:, 1] += 0.5          # 0.5 m further from the arm (x) ...
        path[:, 2] *= -1.0         # ... walking the other way (y mirrored, heading too)
        path[:, 3] *= -1.0
        hand = None if sc.right_hand is None else sc.right_hand * np.array([1.0, 1.0, -1.0, 1.0]) + [0, 0.5, 0, 0]
        sc.others = [(path, hand)]
    if not case.fixtures:
        sc.obstacles = []
    return sc


class NativeClock:
    """While installed (`with NativeClock() as clock:`), `clock.total` accumulates the seconds
    spent in native calls made from Python: each numba kernel of jssa.compiled,
    jssa.compiled_plan, jssa.compiled_qp and jssa.compiled_step, pinocchio's kinematics, derivatives and distance algorithms, and piqp's
    setup, update and solve. Install it after `jssa.compiled.warm_up()`: a kernel compiled while
    it is installed would see the timing wrappers as its callees."""

    PINOCCHIO = ("framesForwardKinematics", "forwardKinematics", "updateGeometryPlacements", "computeDistances",
                 "computeDistance", "computeForwardKinematicsDerivatives", "getPointClassicAccelerationDerivatives",
                 "getVelocity", "getAcceleration", "computeFrameJacobian", "computeJointJacobians",
                 "getJointJacobian")
    PIQP = ("setup", "update", "solve")

    def __init__(self):
        self._seconds = [0.0]     # (the accumulator `_timed` adds to)
        self._saved: list = []

    @property
    def total(self) -> float:
        """Seconds spent in the timed native calls since the clock was made."""
        return self._seconds[0]

    def __enter__(self) -> "NativeClock":
        from numba.core.registry import CPUDispatcher

        from . import compiled, compiled_plan, compiled_qp, compiled_step

        targets = [(m, n) for m in (compiled, compiled_plan, compiled_qp, compiled_step) for n, v in vars(m).items()
                   if isinstance(v, CPUDispatcher) and v.py_func.__module__ == m.__name__]  # (each once, where defined)
        targets += [(pin, n) for n in self.PINOCCHIO] + [(piqp.DenseSolver, n) for n in self.PIQP]
        for owner, name in targets:
            f = getattr(owner, name)
            self._saved.append((owner, name, f))
            setattr(owner, name, _timed(self._seconds, f))
        return self

    def __exit__(self, *exc) -> None:
        for owner, name, f in reversed(self._saved):
            setattr(owner, name, f)
        self._saved.clear()


class _MarkingTime:
    """Stands for the `time` module in jssa.controller while a run is timed: each perf_counter()
    of `Controller.step` (its start, the safety step's start and end, its end) also notes the
    native clock's total, so that the native time inside the safety step is known."""

    def __init__(self, clock: NativeClock):
        self.clock, self.marks = clock, []

    def perf_counter(self) -> float:
        self.marks.append(self.clock.total)
        return time.perf_counter()


def _stats(x_us: np.ndarray) -> dict:
    return {"median": float(np.median(x_us)), "p99": float(np.percentile(x_us, 99)),
            "max": float(np.max(x_us)), "mean": float(np.mean(x_us)), "n": int(x_us.size)}


def _timed(log: list, f):
    """f, adding the seconds of each call to the last entry of `log` (bench's instrumentation)."""
    perf = time.perf_counter

    def timed(*args, **kwargs):
        t0 = perf()
        try:
            return f(*args, **kwargs)
        finally:
            log[-1] += perf() - t0
    return timed


def rounds_of_scenarios(min_steps: int, tau: float = TAU) -> tuple[int, int]:
    """(rounds, ticks per round): the whole rounds of the scenarios a case runs per backend for
    at least `min_steps` ticks."""
    per_round = sum(int(round(load_scenario(name).duration / tau)) for name in SCENARIOS)
    return max(1, math.ceil(min_steps / max(per_round, 1))), per_round


class _Run:
    """One backend's figures over a case's ticks (us)."""

    def __init__(self):
        self.safety, self.whole, self.floor, self.planning, self.plan_time = [], [], [], [], []
        self.active = 0

    def add_scenario(self, sc: Scenario, case: Case, robot: RobotModel, tau: float, backend: str, bar) -> None:
        from . import controller as controller_module   # (here: the command line lists the cases without them)
        from .simulation import controller_for

        ctrl = controller_for(sc, robot, case.algo, default_params(case.algo, case.paper), tau,
                              constraints=case.constraints, paper=case.paper, backend=backend)
        plan_time = self.plan_time
        ctrl.task.plan = _timed(plan_time, ctrl.task.plan)
        ctrl.planner.stop = _timed(plan_time, ctrl.planner.stop)
        ctrl._plan_is_clear = _timed(plan_time, ctrl._plan_is_clear)
        poses = sc.pose_track(np.arange(int(round(sc.duration / tau))) * tau)
        with NativeClock() as clock:
            marking = _MarkingTime(clock)
            controller_module.time = marking
            try:
                def plans() -> int:  # the plans computed so far (held ones and stops included)
                    return ctrl.host_replans + ctrl.plans_held + ctrl.internal_replans

                for pose in poses:
                    before = plans()
                    plan_time.append(0.0)
                    n = len(marking.marks)
                    tick = ctrl.step(pose)
                    m = marking.marks[n:]
                    assert len(m) == 4, "Controller.step reads the clock four times"
                    self.floor.append(m[2] - m[1])
                    self.safety.append(tick.safety_time_s)
                    self.whole.append(tick.step_time_s)
                    self.planning.append(plans() > before)
                    self.active += bool(tick.active)
                    bar.update()
            finally:
                controller_module.time = time

    def figures(self, tau: float) -> dict:
        safety, whole, floor = (np.array(x) * 1e6 for x in (self.safety, self.whole, self.floor))
        planning, plan_time = np.array(self.planning, dtype=bool), np.array(self.plan_time) * 1e6
        return {
            "safety_step_us": _stats(safety), "tick_us": _stats(whole), "native_floor_us": _stats(floor),
            "safety_step_median_us": float(np.median(safety)),
            "safety_step_p99_us": float(np.percentile(safety, 99)),
            "whole_tick_p99_us": float(np.percentile(whole, 99)),
            "native_floor_median_us": float(np.median(floor)),
            "step_over_floor": float(np.median(safety) / max(np.median(floor), 1e-9)),
            "active_share": self.active / max(len(self.safety), 1),
            "realtime_factor": float(tau * 1e6 / np.mean(whole)),
            **_planning_stats(whole, planning, plan_time),
        }


def bench(min_steps: int = 20000, cases=CASE_NAMES, tau: float = TAU, progress: ProgressOption = None) -> dict:
    """Per case (`CASES`, by name): the compiled step's figures, the reference's in the same run
    under "reference", and their ratios. `progress`: one bar of every run's ticks on standard
    error (`jssa.progress`)."""
    from .compiled import warm_up

    unknown = [c for c in cases if c not in CASE_NAMES]
    if unknown:
        raise ValueError(f"unknown bench case {unknown[0]!r}: choose from {', '.join(CASE_NAMES)}")
    warm_up()  # the kernels loaded from their disk cache before anything is timed (and before NativeClock)
    robot = RobotModel()
    chosen = [c for c in CASES if c.name in cases]
    rounds, per_round = rounds_of_scenarios(min_steps, tau)
    result: dict = {"tau_s": tau, "cases": {}}
    with counting(progress, len(chosen) * len(BACKENDS) * rounds * per_round, "bench", "tick") as bar:
        for case in chosen:
            bar.set_postfix_str(case.name, refresh=False)
            runs = {b: _Run() for b in BACKENDS}
            for _ in range(rounds):
                for name in SCENARIOS:
                    sc = case_scenario(name, case)
                    for backend in BACKENDS:     # side by side: the same scenario, one after the other
                        runs[backend].add_scenario(sc, case, robot, tau, backend, bar)
            fast, slow = runs["compiled"].figures(tau), runs["reference"].figures(tau)
            fast.update({"what": case.what, "reference_safety_step_median_us": slow["safety_step_median_us"],
                         "speedup_vs_reference": slow["safety_step_median_us"] / fast["safety_step_median_us"],
                         "reference_whole_tick_p99_us": slow["whole_tick_p99_us"],
                         "reference_realtime_factor": slow["realtime_factor"], "reference": slow})
            if fast["planning_ticks"] and slow["planning_ticks"]:
                fast["reference_planning_tick_p99_us"] = slow["planning_tick_p99_us"]
                fast["planning_speedup_vs_reference"] = slow["planning_median_us"] / max(fast["planning_median_us"],
                                                                                          1e-9)
            result["cases"][case.name] = fast
    return result


def _planning_stats(whole: np.ndarray, planning: np.ndarray, plan_time: np.ndarray) -> dict:
    """The planning ticks' whole tick and the planning in them (us), the other ticks' for
    comparison."""
    out = {"planning_ticks": int(planning.sum()), "planning_share": float(planning.mean())}
    if planning.any():
        out.update({
            "planning_tick_us": _stats(whole[planning]),
            "planning_us": _stats(plan_time[planning]),
            "planning_tick_median_us": float(np.median(whole[planning])),
            "planning_tick_p99_us": float(np.percentile(whole[planning], 99)),
            "planning_median_us": float(np.median(plan_time[planning])),
            "planning_p99_us": float(np.percentile(plan_time[planning], 99)),
        })
    if (~planning).any():
        out["other_tick_us"] = _stats(whole[~planning])
    return out


def format_bench(result: dict) -> str:
    tau_us = result["tau_s"] * 1e6
    lines = [f"tau = {result['tau_s'] * 1e3:g} ms; every figure in us; compiled, and the Python reference "
             f"(--backend reference) of the same ticks in the same run",
             f"{'case':15s} {'what':17s} {'median':>8s} {'p99':>8s} {'max':>8s}"]
    for name, r in result["cases"].items():
        lines.append(f"{name}: {r['what']}")
        rows = [("safety step", r["safety_step_us"]), ("native floor", r["native_floor_us"]),
                ("whole tick", r["tick_us"])]
        rows += [(label, r[key]) for key, label in (("planning_tick_us", "planning tick"),
                                                    ("planning_us", "- its planning")) if key in r]
        ref = r["reference"]
        rows += [("ref safety step", ref["safety_step_us"]), ("ref whole tick", ref["tick_us"])]
        if "planning_tick_us" in ref:
            rows.append(("ref planning tick", ref["planning_tick_us"]))
        for label, s in rows:
            lines.append(f"{'':15s} {label:17s} {s['median']:8.1f} {s['p99']:8.1f} {s['max']:8.1f}")
        lines.append(f"{'':15s} speedup: compiled {r['speedup_vs_reference']:.1f}x faster than the reference (safety "
                     f"step median); step / native floor {r['step_over_floor']:.1f}; {r['realtime_factor']:.0f}x real "
                     f"time (reference {r['reference_realtime_factor']:.0f}x); whole tick p99 "
                     f"{r['whole_tick_p99_us']:.0f} (reference {r['reference_whole_tick_p99_us']:.0f}) against a "
                     f"quarter of tau, {tau_us / 4:.0f}; filter active on {100 * r['active_share']:.0f}% of ticks, "
                     f"{r['planning_ticks']} planning ticks")
    return "\n".join(lines)
