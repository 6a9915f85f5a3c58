"""`jssa`: the headless command line.

    jssa run SCENARIO.toml [--algo jssa|ssa|ssm|cbf|none] [--lambda1 F] [--lambda2 F] [--dmin F]
             [--credit robot|all] [--rate closing|fixed]
             [--eta F] [--record PATH.rrd] [--json PATH] [--stream-motion HOST:PORT] [--humans FILE.mcap]
    jssa sweep SCENARIO --lambda1 6 7 8 --lambda2 6 7 8 [--json PATH] [--markdown PATH]
    jssa compare SCENARIO --algos jssa ssa none [--png DIR] [--json PATH] [--markdown PATH]
    jssa bench [--steps N] [--cases CASE ...] [--tau S] [--json PATH]
    jssa campaign --episodes N --algos jssa ssa none [--workers K] [--seed S] [--vmax V] [--constraints single|all] [--json PATH]
    jssa verify-index [--lambda1 F --lambda2 F] [--samples N] [--grid] [--json PATH]
    jssa report [--out docs]
    jssa send-humans SCENARIO --to HOST:PORT [--rate 30] [--noise M] [--drop P]

A mistake on the command line (a bad value, a missing input, an output that cannot be written)
is one line naming the option or the path and exit status 2, before any work; a command whose
standard output goes away (`jssa ... | head`) stops quietly with status 141.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from .bench import CASE_NAMES, CASES
from .dynamics import TAU
from .safety import BOUND_CREDITS, BOUND_RATES, IndexParams, InvalidParameter
from .guard import default_params
from .human_record import HumanRecordError
from .multi import CONSTRAINTS
from .scenario import ALGORITHMS, ScenarioError, fixed_parts, load_scenario

EXIT_USAGE = 2
EXIT_BROKEN_PIPE = 141
"""What a command that lost its reader (`jssa ... | head`) exits with, quietly: 128 + SIGPIPE, as
coreutils do, so `set -o pipefail` scripts see what they see for `cat`."""


class CommandError(Exception):
    """A problem with the command line found after parsing: one line naming the option or the
    path, exit status 2 (`main` prints it)."""


# ---- argparse types: one clear message per bad value ------------------------------------------
def _count(low: int):
    """argparse type: a whole number >= low."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < low:
            raise argparse.ArgumentTypeError(f"must be a whole number >= {low}, got {text!r}")
        return v
    parse.__name__ = f"whole number >= {low}"
    return parse


def _real(low: float | None = None, high: float | None = None, above: bool = False, unit: str = ""):
    """argparse type: a finite number in [low, high] ((low, high] with `above`); unit for the message."""
    lo = "" if low is None else f"{'>' if above else '>='} {low:g}"
    hi = "" if high is None else f"<= {high:g}"
    what = "a finite number" + (f" {lo}" if lo else "") + (" and" if lo and hi else "") + (f" {hi}" if hi else "")
    what += f" ({unit})" if unit else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and (low is None or (v > low if above else v >= low))
                and (high is None or v <= high)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return v
    parse.__name__ = what
    return parse


def _unwritable(path: Path, directory: bool) -> str | None:
    """Why `path` cannot be written (a file, or with `directory` a directory to write files into),
    or None. Checked before a command does its work, so a long run never ends in a bad path."""
    if path.exists():
        if directory and not path.is_dir():
            return f"{path} is not a directory"
        if not directory and path.is_dir():
            return f"{path} is a directory"
        if not os.access(path, os.W_OK | (os.X_OK if directory else 0)):
            return f"{path}: permission denied"
        return None
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f"{parent} is not a directory"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"{parent}: permission denied"
    return None


def _output_file(text: str) -> str:
    """argparse type: a file this command may write ('-' for standard output where it is allowed)."""
    why = None if text == "-" else _unwritable(Path(text), directory=False)
    if why:
        raise argparse.ArgumentTypeError(f"cannot write {text}: {why}")
    return text


def _output_dir(text: str) -> str:
    """argparse type: a directory this command may create or write into."""
    why = _unwritable(Path(text), directory=True)
    if why:
        raise argparse.ArgumentTypeError(f"cannot write into {text}: {why}")
    return text


def _input_file(text: str) -> str:
    """argparse type: an existing, readable file."""
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{text}: not a file")
    if not os.access(p, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text}: permission denied")
    return text


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: 'jssa: error: argument --steps: ... (jssa bench --help)'."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog.split()[0]}: error: {message} (see {self.prog} --help)\n")


def _robot(args):
    """The FANUC (None), or the arm of --robot (its capsules and limits from files or
    fitted/derived; the files exist, argparse checked): `jssa.robot.load_robot`."""
    if not getattr(args, "robot", None):
        if getattr(args, "capsules", None) or getattr(args, "limits", None):
            raise CommandError("--capsules and --limits belong to --robot PATH.urdf")
        return None
    from .robot import RobotLoadError, load_robot

    try:
        return load_robot(args.robot, args.capsules, args.limits)
    except RobotLoadError as e:
        raise ScenarioError(f"--robot {e}") from None


def _run(args) -> int:
    robot = _robot(args)
    sc = load_scenario(args.scenario, None if robot is None else
                       (np.degrees(robot.limits.lower), np.degrees(robot.limits.upper)),
                       None if robot is None else fixed_parts(robot))
    algo = args.algo or sc.safety.get("algorithm", "jssa")
    paper = args.paper or sc.safety.get("paper", False)
    params = sc.index_params(default_params(algo, paper), d_min=args.dmin, lambda1=args.lambda1, lambda2=args.lambda2, eta=args.eta,
                             kappa=args.kappa, credit=args.credit, rate=args.rate)
    if args.humans and args.stream_motion:
        raise CommandError("--humans replays a recording headless; it does not go with --stream-motion")
    if args.stream_motion:  # the arm behind a Stream Motion controller, on its clock
        from .stream_client import StreamLinkError, format_link, run_scenario_stream

        try:
            result = run_scenario_stream(sc, args.stream_motion, algo, params, record=args.record,
                                         constraints=args.constraints, robot=robot, paper=paper,
                                         human_velocity_clip=args.human_velocity_clip)
        except (StreamLinkError, ValueError) as e:
            print(f"jssa: error: --stream-motion {args.stream_motion}: {e}", file=sys.stderr)
            return 1
    else:
        from .simulation import run_scenario

        humans = None
        if args.humans:  # the people of a recording (jssa.human_record), the scenario's cell, task and duration
            from .human_record import FrameReplay

            humans = FrameReplay.load(args.humans, people=sc.people)
            print(f"people: {len(humans.frames)} recorded HumanFrames of {args.humans} ({humans.duration:.2f} s)"
                  + (f"; after its end at {humans.duration:.2f} s tracking is lost and the arm stops"
                     if humans.duration + 0.2 < sc.duration else ""))
        result = run_scenario(sc, algo, params, record=args.record, constraints=args.constraints, robot=robot,
                              paper=paper, human_velocity_clip=args.human_velocity_clip, backend=args.backend,
                              humans=humans)
        if result.extra.get("backend_note"):
            print(f"jssa: note: {result.extra['backend_note']}", file=sys.stderr)
    m = result.metrics
    print(f"{sc.name}: {algo}{' (the paper)' if paper else ''} (lambda1 = {params.lambda1:g}, lambda2 = {params.lambda2:g}, "
          f"d_min = {params.d_min:g} m), {sc.duration:g} s simulated in {result.wall_time_s:.2f} s "
          f"({m['realtime_factor']:.0f}x real time)")
    from .metrics import format_table

    print(format_table(m))
    if "stream_motion" in m:
        print(format_link(m["stream_motion"]))
    if result.recording is not None:
        print(f"recording: {result.recording}  (open with: rerun {result.recording})")
    _write(args.json, json.dumps({"scenario": sc.name, "algorithm": algo, "paper": bool(args.paper),
                                  "lambda1": params.lambda1, "lambda2": params.lambda2, "d_min": params.d_min,
                                  "eta": params.eta, "kappa": params.kappa, "credit": params.credit,
                                  "rate": params.rate, **m}, indent=2) + "\n", "metrics")
    return 0


def _write(path: str | None, text: str, what: str) -> None:
    if path == "-":
        sys.stdout.write(text)
        return
    if path:
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"{what}: {out}")


def _emit(args, table: str, data, what: str) -> None:
    """Print a command's table and write it (--markdown) and its data (--json) where asked."""
    print(table)
    _write(args.json, json.dumps(data, indent=2) + "\n", what)
    _write(args.markdown, table, "table")


def _sweep(args) -> int:
    from .experiments import sweep, sweep_markdown

    load_scenario(args.scenario)  # fail early, with the file and key, on a bad scenario
    cells = sweep(args.scenario, args.lambda1, args.lambda2, d_min=args.dmin, workers=args.workers,
                  paper=args.paper or None, human_velocity_clip=args.human_velocity_clip)
    _emit(args, sweep_markdown(cells), cells, "cells")
    return 0


def _compare(args) -> int:
    from .experiments import algorithm_params, compare, compare_markdown, profile_figure

    load_scenario(args.scenario)
    given = {k: v for k, v in (("d_min", args.dmin), ("lambda1", args.lambda1), ("lambda2", args.lambda2)) if v is not None}
    runs = compare(args.scenario, args.algos, given, workers=args.workers, paper=args.paper or None,
                   human_velocity_clip=args.human_velocity_clip)
    _emit(args, compare_markdown(runs), runs, "runs")
    if args.png:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise CommandError("--png needs matplotlib (pip install -e '.[report]')") from None
        name = Path(args.scenario).stem
        for algo in args.algos:
            p = algorithm_params(algo, given, args.paper)
            print(f"figure: {profile_figure(args.scenario, algo, p, Path(args.png) / f'{name}-{algo}.png', args.paper or None)}")
    return 0


def _bench(args) -> int:
    from .bench import bench, format_bench

    result = bench(min_steps=args.steps, cases=args.cases, tau=args.tau)
    print(format_bench(result))
    _write(args.json, json.dumps(result, indent=2) + "\n", "figures")
    return 0


def _campaign(args) -> int:
    from .campaign import CampaignConfig, campaign_markdown, run_campaign

    cfg = CampaignConfig(episodes=args.episodes, seed=args.seed, v_max=args.vmax, d_min=args.dmin,
                         constraints=args.constraints, paper=args.paper, backend=args.backend)
    try:
        result = run_campaign(cfg, args.algos, workers=args.workers, out_dir=args.out, dask_address=args.dask,
                              rows_path=args.rows)
    except (RuntimeError, ValueError) as e:
        raise CommandError(str(e)) from None
    _emit(args, campaign_markdown(result), result, "episodes")
    return 0


def _verify(args) -> int:
    from .feasibility import Workspace, feasibility_grid, sufficient_condition, verify_index

    if args.d_max <= args.dmin:
        raise CommandError(f"--d-max {args.d_max:g} must be larger than --dmin {args.dmin:g} (m)")
    ws = Workspace(speed_fraction=args.speed_fraction, acc_fraction=args.acc_fraction,
                   human_speed_max=args.human_speed, d_max=args.d_max)
    params = IndexParams(d_min=args.dmin, lambda1=args.lambda1, lambda2=args.lambda2)
    res = verify_index(None, params, args.samples, args.seed, ws)
    holds, margin, _ = sufficient_condition(None, params, seed=args.seed, workspace=ws)
    print(f"condition (7), lambda1 = {params.lambda1:g}, lambda2 = {params.lambda2:g}: "
          f"{100 * res['share']:.2f}% of {res['samples']} sampled boundary states have no admissible jerk "
          f"with phi-dot <= 0 (95% interval {100 * res['share_ci95'][0]:.2f}-{100 * res['share_ci95'][1]:.2f}%)")
    print(f"  {res['summary']}")
    print(f"  sufficient condition: {'holds' if holds else 'does not hold'} (margin {margin:.3g})")
    out = {"verify": res, "sufficient_condition": {"holds": bool(holds), "margin": float(margin)}}
    if args.grid:
        l1s, l2s = args.grid_lambda1, args.grid_lambda2
        grid = feasibility_grid(None, l1s, l2s, args.samples, args.seed, ws, args.dmin)
        print("violation share, rows lambda2, columns lambda1 (- : complex roots, not allowed)")
        print("        " + " ".join(f"{v:>7g}" for v in l1s))
        for j, l2 in enumerate(l2s):
            print(f"{l2:>7g} " + " ".join("      -" if np.isnan(grid[i, j]) else f"{100 * grid[i, j]:6.1f}%"
                                         for i in range(len(l1s))))
        out["grid"] = {"lambda1": list(l1s), "lambda2": list(l2s),
                       "share": [[None if np.isnan(v) else float(v) for v in row] for row in grid]}
    _write(args.json, json.dumps(out, indent=2, default=float) + "\n", "results")
    return 0


def _report(args) -> int:
    from .report import make_report

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise CommandError("the report needs matplotlib (pip install -e '.[report]')") from None
    make_report(args.out, feasibility_samples=args.samples, workers=args.workers)
    print(f"report: {Path(args.out) / 'results.md'}")
    return 0


_speed = _real(0.0, above=True, unit="m/s")
# The index's lambdas, d_min, eta and kappa of `run`, `sweep`, `compare` and `verify-index` are
# checked by the library before any run (IndexParams, check_lambdas: one line with the theory's
# reason, exit 2); only values the library never sees are checked here.
_dmin = _real(0.0, unit="m")
_workers = _count(1)
_seed = _count(0)


def _add_mode(parser: argparse.ArgumentParser) -> None:
    """--paper and --human-velocity-clip, the same in every command that runs the controller."""
    parser.add_argument("--paper", action="store_true",
                        help="the paper's filter exactly: the critical pair of every robot x agent pair, host plans "
                             "held while it acts, replans on the first inactive tick, no braking shield "
                             "(default: the guard: every meaningful pair, the shield)")
    parser.add_argument("--human-velocity-clip", type=_speed, default=None, metavar="V",
                        help="clip each axis of the people's estimated velocity to +-V m/s, as the original code did "
                             "(0.1); default: the estimate as it is")


def _add_backend(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", choices=("compiled", "reference"), default="compiled",
                        help="the safety path of every filter: compiled (numba kernels, default) or the Python reference "
                             "(the same commands)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="jssa", description="Jerk-based safe set algorithm on a FANUC LR Mate 200iD/7L, headless.")
    paper, guard = IndexParams(), default_params("jssa")  # the defaults the help texts name
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario file faster than real time and print its metrics")
    run.add_argument("scenario", help="a scenario .toml file, or the name of a shipped one (approach_retreat, pick_place, handover)")
    run.add_argument("--algo", choices=ALGORITHMS, default=None, help="safety filter (default: the scenario's, else jssa)")
    run.add_argument("--lambda1", type=float, default=None, help=f"lambda1 of the index (6) (default: jssa {guard.lambda1:g}, --paper and the other filters {paper.lambda1:g})")
    run.add_argument("--lambda2", type=float, default=None, help=f"lambda2 of the index (6) (default: jssa {guard.lambda2:g}, --paper and the other filters {paper.lambda2:g})")
    run.add_argument("--dmin", type=float, default=None, help=f"safety margin d_min in m (default {paper.d_min:g})")
    run.add_argument("--eta", type=float, default=None, help=f"required fall rate of phi while phi > 0 (default {paper.eta:g} /s)")
    run.add_argument("--kappa", type=float, default=None, help=f"relative fall rate of phi while phi > 0 (default {paper.kappa:g} /s)")
    run.add_argument("--credit", choices=BOUND_CREDITS, default=None,
                     help="while phi > 0, what may count toward its fall: robot (the arm's own share, default) "
                          "or all (the person's motion too, the rule read from the paper)")
    run.add_argument("--rate", choices=BOUND_RATES, default=None,
                     help="while phi > 0, how fast it must fall: closing (by the time d would reach d_min, "
                          "default) or fixed (eta and kappa only)")
    run.add_argument("--constraints", choices=CONSTRAINTS, default=None,
                     help="with --paper: single: the critical pair only (the paper); all: a QP row for every pair "
                          "within 0.5 m (default: the scenario's [safety] constraints, else single)")
    _add_mode(run)
    _add_backend(run)
    run.add_argument("--robot", metavar="PATH.urdf", type=_input_file, default=None, help="another serial arm (default: the FANUC)")
    run.add_argument("--capsules", metavar="FILE", type=_input_file, default=None, help="its collision capsules (TOML [[capsules]]); default: fitted")
    run.add_argument("--limits", metavar="FILE", type=_input_file, default=None, help="its acceleration and jerk limits (TOML, deg)")
    run.add_argument("--record", metavar="PATH.rrd", type=_output_file, default=None, help="write a rerun recording")
    run.add_argument("--json", metavar="PATH", type=_output_file, default=None, help="write the metrics as JSON")
    run.add_argument("--stream-motion", metavar="HOST:PORT", default=None,
                     help="drive the arm of a FANUC Stream Motion controller (or jssa-fanuc-sim) at HOST:PORT "
                          "in real time, on its clock, instead of simulating it")
    run.add_argument("--humans", metavar="FILE.mcap", type=_input_file, default=None,
                     help="the people from HumanFrames recorded by jssa-demo --human-udp --record (MCAP) instead of "
                          "the scenario's paths; the scenario gives the cell, the task and the duration")
    run.set_defaults(func=_run)

    sw = sub.add_parser("sweep", help="the paper's Table I: one run per (lambda1, lambda2), in parallel")
    sw.add_argument("scenario")
    sw.add_argument("--lambda1", type=float, nargs="+", default=[6.0, 7.0, 8.0])
    sw.add_argument("--lambda2", type=float, nargs="+", default=[6.0, 7.0, 8.0])
    sw.add_argument("--dmin", type=_dmin, default=paper.d_min)
    sw.add_argument("--workers", type=_workers, default=None, help="processes (default: one per core)")
    sw.add_argument("--json", metavar="PATH", type=_output_file, default=None)
    sw.add_argument("--markdown", metavar="PATH", type=_output_file, default=None)
    _add_mode(sw)
    sw.set_defaults(func=_sweep)

    cp = sub.add_parser("compare", help="JSSA vs SSA vs no filter on one scenario (Fig. 6 / Fig. 8)")
    cp.add_argument("scenario")
    cp.add_argument("--algos", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS))
    cp.add_argument("--lambda1", type=float, default=None, help=f"default: the algorithm's (jssa {guard.lambda1:g}, the paper and the others {paper.lambda1:g})")
    cp.add_argument("--lambda2", type=float, default=None, help=f"default: the algorithm's (jssa {guard.lambda2:g}, the paper {paper.lambda2:g}; ssa 0)")
    cp.add_argument("--dmin", type=float, default=None, help=f"safety margin in m (default {paper.d_min:g})")
    cp.add_argument("--workers", type=_workers, default=None)
    cp.add_argument("--png", metavar="DIR", type=_output_dir, default=None, help="write each algorithm's profile as a PNG")
    cp.add_argument("--json", metavar="PATH", type=_output_file, default=None)
    cp.add_argument("--markdown", metavar="PATH", type=_output_file, default=None)
    _add_mode(cp)
    cp.set_defaults(func=_compare)

    bn = sub.add_parser("bench", help="step latency (median, p99, max) against the native library floor")
    bn.add_argument("--steps", type=_count(1), default=20000,
                    help="at least this many steps per case and backend (whole rounds of the shipped scenarios)")
    bn.add_argument("--cases", nargs="+", choices=CASE_NAMES, default=list(CASE_NAMES), metavar="CASE",
                    help="which cases (default: all): " + "; ".join(f"{c.name}: {c.what}" for c in CASES))
    bn.add_argument("--tau", type=_real(0.0, 0.1, above=True, unit="s"), default=TAU, help=f"sample time in s (default {TAU:g}; 0.001: the 1 kHz interface)")
    bn.add_argument("--json", metavar="PATH", type=_output_file, default=None)
    bn.set_defaults(func=_bench)

    ca = sub.add_parser("campaign", help="random approach/reach episodes, reproducible from the seed")
    ca.add_argument("--episodes", type=_count(1), default=50)
    ca.add_argument("--algos", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS))
    ca.add_argument("--workers", type=_workers, default=None, help="processes (default: one per core)")
    ca.add_argument("--seed", type=_seed, default=0)
    ca.add_argument("--vmax", type=_speed, default=1.0, help="fastest walk in m/s (ISO 13855: 1.6)")
    ca.add_argument("--dmin", type=_dmin, default=paper.d_min)
    ca.add_argument("--constraints", choices=CONSTRAINTS, default="single",
                    help="with --paper, jssa: the critical pair only (the paper) or a QP row for every pair nearby")
    ca.add_argument("--paper", action="store_true",
                    help="jssa is the paper's filter exactly (default: the guard: every meaningful pair, the shield)")
    ca.add_argument("--out", type=_output_dir, default="recordings/campaign", help="where failing episodes are written as scenarios")
    ca.add_argument("--dask", metavar="ADDRESS", default=None, help="run on an existing Dask cluster (tcp://host:8786)")
    ca.add_argument("--json", metavar="PATH", type=_output_file, default=None)
    ca.add_argument("--markdown", metavar="PATH", type=_output_file, default=None)
    _add_backend(ca)
    ca.add_argument("--rows", metavar="PATH.jsonl", type=_output_file, default=None,
                    help="append every finished run to this file; run again with it to go on where it stopped")
    ca.set_defaults(func=_campaign)

    vi = sub.add_parser("verify-index", help="check the feasibility condition (7) by sampling boundary states")
    vi.add_argument("--lambda1", type=float, default=paper.lambda1)
    vi.add_argument("--lambda2", type=float, default=paper.lambda2)
    vi.add_argument("--dmin", type=_dmin, default=paper.d_min)
    vi.add_argument("--samples", type=_count(1), default=2000)
    vi.add_argument("--seed", type=_seed, default=0)
    vi.add_argument("--speed-fraction", type=_real(0.0, 1.0), default=1.0, help="joint speeds sampled up to this share of the limits")
    vi.add_argument("--acc-fraction", type=_real(0.0, 1.0), default=1.0, help="joint accelerations up to this share of the limits")
    vi.add_argument("--human-speed", type=_real(0.0, unit="m/s"), default=1.6, help="largest human point speed (m/s)")
    vi.add_argument("--d-max", type=_real(0.0, above=True, unit="m"), default=1.5, help="largest distance of a boundary state (m)")
    vi.add_argument("--grid", action="store_true", help="also the map of which (lambda1, lambda2) pass")
    vi.add_argument("--grid-lambda1", type=_real(), nargs="+", default=[1.0, 2.0, 3.0, 4.0, 6.0, 8.0])
    vi.add_argument("--grid-lambda2", type=_real(), nargs="+", default=[0.1, 0.5, 1.0, 2.0, 4.0, 8.0])
    vi.add_argument("--json", metavar="PATH", type=_output_file, default=None)
    vi.set_defaults(func=_verify)

    rp = sub.add_parser("report", help="regenerate docs/results.md and its figures (make report)")
    rp.add_argument("--out", type=_output_dir, default="docs")
    rp.add_argument("--samples", type=_count(1), default=2000, help="boundary samples per feasibility cell")
    rp.add_argument("--workers", type=_workers, default=None)
    rp.set_defaults(func=_report)
    from .send_humans import add_parser as add_send_humans  # jssa send-humans (jssa/send_humans.py)
    add_send_humans(sub)
    from .invariance import add_parser as add_invariance  # jssa invariance (jssa/invariance.py)
    add_invariance(sub)
    return p


def _error(message) -> int:
    print(f"jssa: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def _lost_stdout() -> int:
    """The reader of standard output went away (`jssa ... | head`): stop quietly. Standard output
    is pointed at /dev/null so that the interpreter's last flush does not complain either."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # not a real file (a test's capture)
        pass
    return EXIT_BROKEN_PIPE


def main(argv: list[str] | None = None) -> int:
    """Every way a command line fails ends here in one line and exit status 2 (argparse's own
    errors too, through `_Parser.error`); a closed standard output ends it quietly."""
    try:
        args = build_parser().parse_args(argv)
        code = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return code
    except (ScenarioError, InvalidParameter, CommandError, HumanRecordError) as e:
        return _error(e)
    except BrokenPipeError:
        return _lost_stdout()
    except OSError as e:  # a path that went bad while the command ran (a full disk, a removed directory)
        return _error(f"{e.filename}: {e.strerror}" if e.filename else e)
    except KeyboardInterrupt:
        print("jssa: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
