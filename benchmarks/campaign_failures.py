"""Why the failing episodes of a safety campaign fail: each one replayed headless and its last
half second before the first d < d_min laid out.

    .venv/bin/python benchmarks/campaign_failures.py docs/campaign-1.0.json [--algo jssa]
                                                     [--kappa K] [--json PATH]

The episodes are rebuilt from the campaign's config (`jssa.campaign.episode`, a function of the
seed and the index) and run with the campaign's parameters (the defaults, d_min from the config),
so the replay is the campaign's run. Per failing episode: when, which robot link and human part,
the distance, closing speed and safety index phi at the first violation, what the human was doing
(walking in, turning, standing, reaching, leaving), and in the 0.5 s before: the ticks the filter
acted, the ticks phi was positive while the filter let the nominal through, the largest
|u| / jerk bound, the switches of the critical pair. `--kappa K` replays with the relative fall
rate kappa = K instead (a diagnostic of the index bound, not the campaign's setting).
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

from jssa.campaign import CampaignConfig, episode  # noqa: E402
from jssa.dynamics import TAU  # noqa: E402
from jssa.robot import RobotModel  # noqa: E402
from jssa.safety import IndexParams  # noqa: E402
from jssa.simulation import run_scenario  # noqa: E402

HUMAN = {1: "head", 2: "core body", 3: "right arm", 4: "left arm", 5: "right leg", 6: "left leg"}
WINDOW_S = 0.5


def phase(sc, t: float) -> str:
    """What the human was doing at t (the campaign's path: walk, settle, pause, turn, leave)."""
    t1, t2, t3, t4 = sc.path[1, 0], sc.path[2, 0], sc.path[3, 0], sc.path[4, 0]
    if t < t1:
        return "walking in"
    if t < t2:
        return "turning to face the arm"
    if t < t3:
        if sc.right_hand is None:
            return "standing"
        inner = sc.right_hand[(sc.right_hand[:, 0] > t2) & (sc.right_hand[:, 0] < t3), 0]
        out_at, back_from = (inner[0], inner[1]) if inner.size >= 2 else (t2, t3)
        if t < out_at:
            return "standing, right hand reaching out"
        if t < back_from:
            return "standing, right hand held out"
        return "standing, right hand withdrawing"
    if t < t4:
        return "turning away"
    return "leaving"


def analyse(index: int, cfg: CampaignConfig, algo: str, params: IndexParams, robot: RobotModel) -> dict:
    sc = episode(index, cfg)
    res = run_scenario(sc, algo, params, robot=robot)
    log, lim = res.log, robot.limits
    below = np.flatnonzero(log.d < cfg.d_min)
    if below.size == 0:
        return {"episode": index, "task": sc.task, "fails": False, "min_distance": float(log.d.min())}
    k = int(below[0])
    w = slice(max(0, k - int(round(WINDOW_S / TAU))), k + 1)
    pair = log.robot_link[w] * 100 + log.agent_id[w]
    jerk = np.max(np.abs(log.u[w]) / lim.jerk, axis=1)
    phi_pos_idle = int(np.sum((log.phi[w] > 0) & ~log.active[w]))
    active = int(np.sum(log.active[w]))
    n = int(log.active[w].size)
    if active == 0 and np.all(log.phi[w] <= 0):
        why = "phi <= 0 throughout: the index saw no danger"
    elif phi_pos_idle >= 0.5 * n:
        why = "phi > 0 but falling by itself: the filter let the nominal through"
    elif active >= 0.5 * n:
        why = "filter acting, the arm could not get away in time"
    else:
        why = "mixed"
    return {
        "episode": index, "task": sc.task, "hand": sc.right_hand is not None, "fails": True,
        "t": float(log.t[k]), "robot_link": int(log.robot_link[k]), "human": HUMAN.get(int(log.agent_id[k]), "obstacle"),
        "human_doing": phase(sc, float(log.t[k])),
        "d": float(log.d[k]), "closing_speed": float(-log.d_dot[k]), "phi": float(log.phi[k]),
        "min_distance": float(log.d.min()), "ticks_below_d_min": int(below.size),
        "ticks_in_window": n, "active_ticks": active, "phi_positive_idle_ticks": phi_pos_idle,
        "max_jerk_ratio": float(jerk.max()), "pair_switches": int(np.sum(np.diff(pair) != 0)),
        "max_speed_ratio": float(np.max(np.abs(log.dq[w]) / lim.velocity)),
        "infeasible_ticks": int(np.sum(log.infeasible[w])), "why": why,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("campaign_json")
    ap.add_argument("--algo", default="jssa")
    ap.add_argument("--kappa", type=float, default=None, help="replay with this kappa (1/s), a diagnostic")
    ap.add_argument("--json", metavar="PATH", default=None)
    args = ap.parse_args(argv)
    data = json.loads(Path(args.campaign_json).read_text())
    cfg = CampaignConfig(**data["config"])
    failing = data["summary"][args.algo]["failing_episodes"]
    params = IndexParams(d_min=cfg.d_min)
    if args.kappa is not None:
        params = dataclasses.replace(params, kappa=args.kappa)
    robot = RobotModel()
    rows = [analyse(i, cfg, args.algo, params, robot) for i in failing]
    print(f"{args.algo}, v_max {cfg.v_max:g} m/s, seed {cfg.seed}: {len(failing)} failing episodes in the campaign"
          + (f"; replayed with kappa = {args.kappa:g} 1/s" if args.kappa is not None else ""))
    print("| episode | task | t (s) | link - human part | human | d (m) | closing (m/s) | min d (m) | "
          "filter acted / phi>0 idle (of ticks in 0.5 s) | max jerk ratio | pair switches | why |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if not r["fails"]:
            print(f"| {r['episode']} | {r['task']} | - | - | - | - | - | {r['min_distance']:.3f} | no violation | | | |")
            continue
        print(f"| {r['episode']} | {r['task']}{' + hand' if r['hand'] else ''} | {r['t']:.2f} | {r['robot_link']} - "
              f"{r['human']} | {r['human_doing']} | {r['d']:.3f} | {r['closing_speed']:.2f} | {r['min_distance']:.3f} | "
              f"{r['active_ticks']} / {r['phi_positive_idle_ticks']} (of {r['ticks_in_window']}) | "
              f"{r['max_jerk_ratio']:.2f} | {r['pair_switches']} | {r['why']} |")
    still = [r for r in rows if r["fails"]]
    kinds: dict[str, int] = {}
    for r in still:
        kinds[r["why"]] = kinds.get(r["why"], 0) + 1
    print(f"\n{len(still)} of {len(rows)} replayed episodes break d_min; " + "; ".join(f"{v}: {k}" for k, v in kinds.items()))
    if args.json:
        Path(args.json).write_text(json.dumps({"config": data["config"], "algo": args.algo, "kappa": args.kappa,
                                               "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
