"""Why the failing episodes of a safety campaign fail: each one replayed headless and its last
half second before the first d < d_min laid out.

    .venv/bin/python benchmarks/campaign_failures.py docs/campaign-1.0.json [--algo jssa]
        [--paper] [--credit robot|all] [--rate closing|fixed] [--kappa K] [--constraints single|all]
        [--episodes 0,2,5] [--json PATH]

The episodes are rebuilt from the campaign's config (`jssa.campaign.episode`, a function of the
seed and the index) and run with the campaign's parameters (the defaults, d_min from the config),
so the replay is the campaign's run. Per failing episode: when, which robot link and human part,
the distance, closing speed and safety index phi at the first violation, what the human was doing
(walking in, turning, standing, reaching, leaving), and in the 0.5 s before: the ticks the filter
acted, the ticks phi was positive while the filter let the nominal through, the ticks phi was <= 0
("safe" by the index) while the distance fell, how much larger the index's d-ddot was there than
the measured one, the largest |u| / jerk bound, the switches of the critical pair. Who moved
into whom: the ticks below d_min the arm caused (it moved toward the person) and the person caused.
And whether a stop could have helped, judged as the campaign judges it
(`jssa.metrics.stop_counterfactual`): from the state at every tick of the 1 s before the first
violation, a time-optimal bounded-jerk stop, then rest, against the person's recorded motion to
the end of the episode; unavoidable when none keeps d >= d_min, else how late the latest such
stop starts.

`--paper` replays with the paper's switching rule (credit all, rate fixed); `--credit`, `--rate`,
`--kappa` set one part of it, `--constraints all` guards every nearby pair (jssa.multi): all of
them diagnostics, not the campaign's setting. `--episodes` replays the given episodes instead of
the campaign's failing ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from jssa.campaign import HUMAN_PARTS, CampaignConfig, episode, first_violation  # noqa: E402
from jssa.controller import HUMAN_CAUSED, ROBOT_CAUSED  # noqa: E402
from jssa.dynamics import TAU  # noqa: E402
from jssa.human import HumanShape  # noqa: E402
from jssa.metrics import person_segments, stop_counterfactual  # noqa: E402
from jssa.multi import CONSTRAINTS  # noqa: E402
from jssa.robot import RobotModel  # noqa: E402
from jssa.safety import BOUND_CREDITS, BOUND_RATES, IndexParams  # noqa: E402
from jssa.simulation import run_scenario  # noqa: E402

WINDOW_S = 0.5


def analyse(index: int, cfg: CampaignConfig, algo: str, params: IndexParams, robot: RobotModel,
            constraints: str = "single") -> dict:
    sc = episode(index, cfg)
    paper = {"paper": True} if cfg.paper else {}     # a campaign of the paper's filter
    res = run_scenario(sc, algo, params, robot=robot, constraints=constraints, **paper)
    log, lim = res.log, robot.limits
    below = np.flatnonzero(log.d_person < cfg.d_min)
    if below.size == 0:
        return {"episode": index, "task": sc.task, "fails": False, "min_distance": float(log.d_person.min())}
    shape = HumanShape()
    humans = person_segments(sc, len(log.t), TAU, shape)
    radii = np.tile(shape.radii, sc.people)
    first = first_violation(sc, log, robot, humans, radii, cfg.d_min)
    stop = stop_counterfactual(log, robot, humans, radii, cfg.d_min, TAU)
    k = int(below[0])
    w = slice(max(0, k - int(round(WINDOW_S / TAU))), k + 1)
    pair = log.robot_link[w] * 100 + log.agent_id[w]
    jerk = np.max(np.abs(log.u[w]) / lim.jerk, axis=1)
    phi_pos_idle = int(np.sum((log.phi[w] > 0) & ~log.active[w]))
    active = int(np.sum(log.active[w]))
    n = int(log.active[w].size)
    # "safe" by the index while the distance falls; the index's d-ddot against the measured one
    # (the derivative of d-dot along the run, on ticks where the critical pair stays the same)
    same = np.r_[False, np.diff(pair) == 0] & np.r_[np.diff(pair) == 0, False]
    measured = np.gradient(log.d_dot[w], TAU)
    fooled = (log.phi[w] <= 0) & (log.d_dot[w] < 0) & ~log.active[w]
    excess = (log.d_ddot[w] - measured)[fooled & same]
    if stop.unavoidable:
        why = "unavoidable: no stop keeps d_min"
    elif phi_pos_idle >= 0.5 * n:
        why = "phi > 0, filter idle"
    elif int(fooled.sum()) >= 0.5 * n:
        why = "phi <= 0 while d falls"
    elif active >= 0.5 * n:
        why = "filter acting, not enough"
    else:
        why = "mixed"
    return {
        "episode": index, "task": sc.task, "hand": sc.right_hand is not None, "fails": True,
        "t": first["t"], "robot_link": first["robot_link"], "human": HUMAN_PARTS[first["human_link"] % 10],
        "human_doing": first["person"],
        "d": float(log.d_person[k]), "closing_speed": float(-log.d_dot[k]), "phi": float(log.phi[k]),
        "min_distance": float(log.d_person.min()), "ticks_below_d_min": int(below.size),
        "robot_caused_ticks": int(np.sum(log.violation == ROBOT_CAUSED)),
        "human_caused_ticks": int(np.sum(log.violation == HUMAN_CAUSED)),
        "ticks_in_window": n, "active_ticks": active, "phi_positive_idle_ticks": phi_pos_idle,
        "max_jerk_ratio": float(jerk.max()), "pair_switches": int(np.sum(np.diff(pair) != 0)),
        "max_speed_ratio": float(np.max(np.abs(log.dq[w]) / lim.velocity)),
        "infeasible_ticks": int(np.sum(log.infeasible[w])),
        "phi_nonpositive_closing_ticks": int(fooled.sum()),
        "index_d_ddot_excess": float(np.median(excess)) if excess.size else None,
        "unavoidable": stop.unavoidable, "latest_avoiding_stop_s": stop.latest_avoiding_stop_s, "why": why,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("campaign_json")
    ap.add_argument("--algo", default="jssa")
    ap.add_argument("--paper", action="store_true", help="replay with the paper's switching rule (credit all, rate fixed)")
    ap.add_argument("--credit", choices=BOUND_CREDITS, default=None, help="replay with this credit rule")
    ap.add_argument("--rate", choices=BOUND_RATES, default=None, help="replay with this rate rule")
    ap.add_argument("--kappa", type=float, default=None, help="replay with this kappa (1/s), a diagnostic")
    ap.add_argument("--constraints", choices=CONSTRAINTS, default=None,
                    help="replay guarding the critical pair only or every nearby pair (default: the campaign's)")
    ap.add_argument("--episodes", default=None, help="comma-separated episodes to replay (default: the failing ones)")
    ap.add_argument("--json", metavar="PATH", default=None)
    args = ap.parse_args(argv)
    data = json.loads(Path(args.campaign_json).read_text())
    cfg = CampaignConfig(**data["config"])
    failing = data["summary"][args.algo]["failing_episodes"]
    if args.episodes:
        failing = [int(e) for e in args.episodes.split(",")]
    params = cfg.index_params(args.algo)
    changes = {}
    if args.paper:
        changes.update(credit="all", rate="fixed")
    for key in ("credit", "rate", "kappa"):
        if getattr(args, key) is not None:
            changes[key] = getattr(args, key)
    params = dataclasses.replace(params, **changes)
    constraints = args.constraints or cfg.constraints
    robot = RobotModel()
    rows = [analyse(i, cfg, args.algo, params, robot, constraints) for i in failing]
    replay = ", ".join(f"{k} = {v}" for k, v in changes.items())
    print(f"{args.algo}, v_max {cfg.v_max:g} m/s, seed {cfg.seed}: {len(failing)} episodes replayed "
          f"(credit {params.credit}, rate {params.rate}, eta {params.eta:g}, kappa {params.kappa:g}, constraints "
          f"{constraints})" + (f"; changed from the campaign's: {replay}" if replay else ""))
    print("| episode | task | t (s) | link - human part | human | d (m) | closing (m/s) | min d (m) | "
          "filter acted / phi>0 idle / phi<=0 closing (of ticks in 0.5 s) | index d-ddot excess (m/s^2) | "
          "max jerk ratio | pair switches | ticks < d_min robot- / human-caused | latest stop that avoids it (s before) | why |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if not r["fails"]:
            print(f"| {r['episode']} | {r['task']} | - | - | - | - | - | {r['min_distance']:.3f} | no violation | | | | | | |")
            continue
        excess = "-" if r["index_d_ddot_excess"] is None else f"{r['index_d_ddot_excess']:+.2f}"
        print(f"| {r['episode']} | {r['task']}{' + hand' if r['hand'] else ''} | {r['t']:.2f} | {r['robot_link']} - "
              f"{r['human']} | {r['human_doing']} | {r['d']:.3f} | {r['closing_speed']:.2f} | {r['min_distance']:.3f} | "
              f"{r['active_ticks']} / {r['phi_positive_idle_ticks']} / {r['phi_nonpositive_closing_ticks']} "
              f"(of {r['ticks_in_window']}) | {excess} | {r['max_jerk_ratio']:.2f} | {r['pair_switches']} | "
              f"{r['robot_caused_ticks']} / {r['human_caused_ticks']} | "
              f"{'none' if r['unavoidable'] else format(r['latest_avoiding_stop_s'], '.3f')} | {r['why']} |")
    still = [r for r in rows if r["fails"]]
    kinds: dict[str, int] = {}
    for r in still:
        kinds[r["why"]] = kinds.get(r["why"], 0) + 1
    print(f"\n{len(still)} of {len(rows)} replayed episodes break d_min; " + "; ".join(f"{v}: {k}" for k, v in kinds.items()))
    if args.json:
        Path(args.json).write_text(json.dumps({"config": data["config"], "algo": args.algo,
                                               "params": dataclasses.asdict(params), "constraints": constraints,
                                               "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
