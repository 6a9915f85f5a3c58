"""Where the time of one control step goes: the shipped scenarios headless under a profiler.

    .venv/bin/python benchmarks/profile_step.py [--algo jssa] [--tau 0.008] [--top 25]
                                                [--pyinstrument] [--json PATH]

Runs `Controller.step` over approach_retreat, pick_place and handover (the ticks `jssa bench`
times) once without a profiler (the reference: mean tick in us) and once under cProfile, and
prints, per step in microseconds, the functions with the most self time and the cumulative time
of the parts of a step. cProfile adds a fixed cost to every Python call, so its per-step times
are larger than the unprofiled ones; the scale factor is printed, and the shares are what
matters. With --pyinstrument (the bench extra: pip install -e ".[bench]"), a sampling
profile of the same ticks is printed as well, which does not slow calls down.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from jssa.bench import SCENARIOS  # noqa: E402
from jssa.dynamics import TAU  # noqa: E402
from jssa.robot import RobotModel  # noqa: E402
from jssa.safety import IndexParams  # noqa: E402
from jssa.scenario import load_scenario  # noqa: E402
from jssa.simulation import controller_for  # noqa: E402

# the parts of a step, by (file suffix, function name) as cProfile names them ("~": a C function,
# matched by a piece of its name). pinocchio's and coal's calls are Boost.Python objects, which
# cProfile does not see: their time is the self time of the function that calls them
# (critical_pair: updateGeometryPlacements, computeDistances; point_kinematics: the kinematic
# derivatives; forward: framesForwardKinematics; set_human: the SE3 and quaternion constructors).
PARTS = [
    ("whole step", "controller.py", "step"),
    ("human pose checks", "controller.py", "_accept"),
    ("human capsules", "human.py", "human_capsules"),
    ("human velocity estimate", "human.py", "update"),
    ("task / host planning", "tasks.py", "plan"),
    ("internal replan (JerkPlanner.stop)", "jpc.py", "stop"),
    ("buffer pop", "jpc.py", "pop"),
    ("forward kinematics", "robot.py", "forward"),
    ("critical pair (all)", "geometry.py", "critical_pair"),
    ("  set human placements", "geometry.py", "set_human"),
    ("  critical pair object", "geometry.py", "_pair"),
    ("safety filter (all)", "safety.py", "__call__"),
    ("  point kinematics (eq. 10)", "robot.py", "point_kinematics"),
    ("  constraint row (6), (11)-(13)", "safety.py", "constraint_row"),
    ("    Delta (11)", "safety.py", "predicted_relative_state"),
    ("    S, L (13)", "safety.py", "linearized_constraint"),
    ("  admissible jerk box U", "safety.py", "admissible_jerk"),
    ("  QP (14)", "safety.py", "solve"),
    ("    piqp solve + update", "~", "piqp"),
    ("dataclass constructors (Tick, CriticalPair, ...)", "<string>", "__init__"),
    ("integration", "dynamics.py", "step_joints"),
]

def make_runs(algo: str, tau: float, robot: RobotModel):
    """(controller, poses) per shipped scenario, the poses computed ahead (not profiled)."""
    runs = []
    for name in SCENARIOS:
        sc = load_scenario(name)
        ctrl = controller_for(sc, robot, algo, IndexParams(), tau)
        poses = [sc.human_pose(i * tau) for i in range(int(round(sc.duration / tau)))]
        runs.append((ctrl, poses))
    return runs


def run_ticks(runs) -> int:
    n = 0
    for ctrl, poses in runs:
        step = ctrl.step
        for p in poses:
            step(p)
        n += len(poses)
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", choices=("jssa", "ssa", "none"), default="jssa")
    ap.add_argument("--tau", type=float, default=TAU)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--pyinstrument", action="store_true")
    ap.add_argument("--json", metavar="PATH", default=None)
    args = ap.parse_args(argv)
    robot = RobotModel()

    run_ticks(make_runs(args.algo, args.tau, robot))  # warm up (imports, caches)
    runs = make_runs(args.algo, args.tau, robot)
    t0 = time.perf_counter()
    n = run_ticks(runs)
    plain_us = (time.perf_counter() - t0) / n * 1e6

    runs = make_runs(args.algo, args.tau, robot)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    n = run_ticks(runs)
    prof.disable()
    profiled_us = (time.perf_counter() - t0) / n * 1e6
    triggers = sum(c.triggers for c, _ in runs)
    st = pstats.Stats(prof)
    rows = []
    for (file, line, func), (cc, nc, tt, ct, _) in st.stats.items():
        rows.append({"file": Path(file).name if file != "~" else "~", "line": line, "function": func,
                     "calls_per_step": nc / n, "self_us": tt / n * 1e6, "cumulative_us": ct / n * 1e6})
    by_self = sorted(rows, key=lambda r: -r["self_us"])[: args.top]

    def part(file_suffix: str, func: str) -> dict | None:
        if file_suffix == "~":
            hits = [r for r in rows if r["file"] == "~" and func in r["function"]]
        else:
            hits = [r for r in rows if r["function"] == func and r["file"].endswith(file_suffix)]
        if not hits:
            return None
        return {"calls_per_step": sum(h["calls_per_step"] for h in hits),
                "cumulative_us": sum(h["cumulative_us"] for h in hits), "self_us": sum(h["self_us"] for h in hits)}

    parts = {label: part(f, fn) for label, f, fn in PARTS}
    scale = plain_us / profiled_us
    print(f"{args.algo}, tau = {args.tau * 1e3:g} ms: {n} steps of {', '.join(SCENARIOS)}, {triggers} triggers")
    print(f"mean step: {plain_us:.1f} us without a profiler, {profiled_us:.1f} us under cProfile "
          f"(x{1 / scale:.2f}); the columns 'scaled' multiply by {scale:.2f}")
    print(f"\n{'part of a step':48s} {'calls':>6s} {'cum us':>8s} {'scaled':>8s} {'share':>6s}")
    whole = parts["whole step"]["cumulative_us"] if parts["whole step"] else profiled_us
    for label, r in parts.items():
        if r is None:
            continue
        print(f"{label:48s} {r['calls_per_step']:6.2f} {r['cumulative_us']:8.1f} {r['cumulative_us'] * scale:8.1f} "
              f"{100 * r['cumulative_us'] / whole:5.1f}%")
    print(f"\n{'top self time per step':78s} {'calls':>6s} {'self us':>8s} {'cum us':>8s}")
    for r in by_self:
        name = f"{r['file']}:{r['line']} {r['function']}" if r["file"] != "~" else r["function"]
        print(f"{name[:78]:78s} {r['calls_per_step']:6.2f} {r['self_us']:8.2f} {r['cumulative_us']:8.2f}")

    if args.pyinstrument:
        from pyinstrument import Profiler

        runs = make_runs(args.algo, args.tau, robot)
        p = Profiler(interval=0.0002)
        p.start()
        run_ticks(runs)
        p.stop()
        print(p.output_text(unicode=False, color=False, show_all=False))

    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"algo": args.algo, "tau": args.tau, "steps": n, "plain_us": plain_us,
                                   "profiled_us": profiled_us, "parts": parts, "top_self": by_self}, indent=2) + "\n")
        print(f"figures: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
