"""The several-row QP (14) side by side: piqp, the exact active set in Python, and its kernel.

    .venv/bin/python benchmarks/qp_solvers.py [--cases guard guard-2p paper-all-2p] [--tau 0.008]
                                              [--rounds 2] [--json PATH]

Runs the compiled ticks of `jssa bench`'s three shipped scenarios for each case and keeps every
QP they pose (the arguments of `MultiRowQP.solve`), then solves each QP with three solvers one
after the other, `--rounds` times: piqp (the interior point the library used until 2026-12-22,
the same scaling, row screening and relaxation, `PiqpMultiRowQP` below), `jssa.multi.MultiRowQP`
(the dual active-set method in Python, the reference) and `jssa.compiled_qp.CompiledMultiRowQP`
(its kernel). Prints per solver the time per solve (median, p99, mean, us) and, of the relaxed
QPs (the rows cannot all be met), on how many piqp's command costs more than the exact minimiser,
and on how many of those it sits at a bound in four or more joints (the fallback's answer when
piqp does not report the QP solved). A benchmark: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import piqp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from jssa import compiled_qp  # noqa: E402
from jssa.bench import CASES, SCENARIOS, case_scenario  # noqa: E402
from jssa.compiled import warm_up  # noqa: E402
from jssa.guard import default_params  # noqa: E402
from jssa.multi import MultiRowQP  # noqa: E402
from jssa.robot import RobotModel  # noqa: E402
from jssa.simulation import controller_for  # noqa: E402


class PiqpMultiRowQP(MultiRowQP):
    """MultiRowQP with piqp (default settings) solving the QP and its relaxation, as before."""

    @staticmethod
    def _piqp(h, c, G, S, xl, xu):
        s = piqp.DenseSolver()
        s.settings.verbose = False
        s.setup(np.asfortranarray(np.diag(h)), c, None, None, np.asfortranarray(G), S, np.full(len(S), np.inf), xl, xu)
        return s.result.x if s.solve() == piqp.PIQP_SOLVED else None

    _qp = _piqp

    @staticmethod
    def _relaxed_qp(h, c, G, S, xl, xu, w):
        m, n = G.shape
        x = PiqpMultiRowQP._piqp(np.r_[h, 2.0 * w], np.r_[c, np.zeros(m)], np.hstack([G, np.eye(m)]), S,
                                 np.r_[xl, np.zeros(m)], np.r_[xu, np.full(m, np.inf)])
        return None if x is None else x[:n]


def posed_qps(case_name: str, tau: float, robot: RobotModel) -> list[list[np.ndarray]]:
    """Every QP the compiled ticks of the case pose over the three scenarios."""
    case = next(c for c in CASES if c.name == case_name)
    problems: list[list[np.ndarray]] = []
    solve = compiled_qp.CompiledMultiRowQP.solve

    def keep(self, *args):
        problems.append([np.array(a, dtype=float, copy=True) for a in args])
        return solve(self, *args)

    compiled_qp.CompiledMultiRowQP.solve = keep
    try:
        for name in SCENARIOS:
            sc = case_scenario(name, case)
            ctrl = controller_for(sc, robot, case.algo, default_params(case.algo, case.paper), tau,
                                  constraints=case.constraints, paper=case.paper, backend="compiled")
            for pose in sc.pose_track(np.arange(int(round(sc.duration / tau))) * tau):
                ctrl.step(pose)
    finally:
        compiled_qp.CompiledMultiRowQP.solve = solve
    return problems


def compare(problems, robot: RobotModel, rounds: int) -> dict:
    jmax = robot.limits.jerk
    exact = MultiRowQP(robot.nq, jmax)
    solvers = {"piqp": PiqpMultiRowQP(robot.nq, jmax), "active set, Python": exact,
               "active set, compiled": compiled_qp.CompiledMultiRowQP(exact)}
    times = {k: [] for k in solvers}
    answers = {}
    for _ in range(rounds):
        for i, p in enumerate(problems):
            for k, s in solvers.items():
                t = time.perf_counter()
                answers[k, i] = s.solve(*p)
                times[k].append(time.perf_counter() - t)
    out = {"qps": len(problems), "rows_median": float(np.median([len(p[2]) for p in problems])),
           "rows_max": int(max(len(p[2]) for p in problems)), "us_per_solve": {}}
    for k, v in times.items():
        v = np.array(v) * 1e6
        out["us_per_solve"][k] = {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
                                  "mean": float(v.mean())}
    relaxed = worse = corner = flags_differ = 0
    for i, (u_nom, L, S, ds, lo, hi) in enumerate(problems):
        (a, fa), (b, fb) = answers["piqp", i], answers["active set, compiled", i]
        flags_differ += fa != fb
        if not fb:
            continue
        relaxed += 1
        w = np.mean(jmax ** 2) * exact.slack_weight * (exact.d_ref / (exact.d_ref + np.maximum(ds, 0.0))) ** 2
        cost = lambda v: float(np.sum((v - u_nom) ** 2) + w @ np.maximum(0.0, S - L @ v) ** 2)  # noqa: E731
        if cost(a) > cost(b) * (1 + 1e-6):
            worse += 1
            corner += int(np.sum((np.abs(a - lo) < 1e-9) | (np.abs(a - hi) < 1e-9)) >= 4)
    out.update({"flags_differ": flags_differ, "relaxed_qps": relaxed, "piqp_worse_than_exact": worse,
                "of_those_at_a_bound_in_4_or_more_joints": corner})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="+", default=["guard", "guard-2p", "paper-all-2p"])
    ap.add_argument("--tau", type=float, default=0.008)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    warm_up()
    robot = RobotModel()
    result = {"tau_s": args.tau, "cases": {}}
    for name in args.cases:
        r = result["cases"][name] = compare(posed_qps(name, args.tau, robot), robot, args.rounds)
        print(f"{name}: {r['qps']} QPs, rows median {r['rows_median']:g}, max {r['rows_max']}")
        for k, t in r["us_per_solve"].items():
            print(f"  {k:22s} median {t['median']:7.1f} us, p99 {t['p99']:7.1f}, mean {t['mean']:7.1f}")
        print(f"  flags differ on {r['flags_differ']}; of {r['relaxed_qps']} relaxed QPs piqp's command costs more "
              f"than the exact one on {r['piqp_worse_than_exact']} ({r['of_those_at_a_bound_in_4_or_more_joints']} "
              f"of them at a bound in 4 or more joints)")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
        print(f"figures: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
