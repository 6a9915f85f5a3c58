"""`jssa campaign`: a randomised safety campaign. Episodes are random but reproducible from the
seed: a person starts 2-3 m in front of the arm at a random bearing, walks at up to v_max toward a
random stop point outside a keep-out radius around the pedestal (nobody walks through the robot's
base), pauses, turns and leaves; in some episodes the right hand reaches toward the arm meanwhile.
The arm's task is `home` or the pick-and-place loop. Every episode that breaks d_min is written
as a scenario file that `jssa run` replays (and the demo can play), and judged: robot-caused
(some tick below d_min with the arm moving toward the person) or human-caused, and unavoidable
when no bounded-jerk stop from the second before it keeps d_min (`jssa.metrics.stop_counterfactual`)."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .geometry import capsule_clearance
from .dynamics import TAU
from .progress import ProgressOption, counting
from .human import HumanShape
from .metrics import STOP_WINDOW_S, person_segments, stop_counterfactual
from .robot import RobotModel
from .guard import default_params
from .safety import IndexParams
from .scenario import Scenario, dump_scenario, load_scenario

PICK_PLACE = "pick_place"


@dataclass(frozen=True)
class CampaignConfig:
    episodes: int = 50
    seed: int = 0
    v_max: float = 1.0          # m/s, the fastest walk
    keep_out: float = 0.55      # m from the pedestal axis: the closest a stop point may be
    d_min: float = IndexParams.d_min  # m
    constraints: str = "single"  # jssa: the critical pair only (the paper) | all: every pair nearby
    paper: bool = False         # the paper's filter exactly (run_scenario's `paper`)
    backend: str = "compiled"   # the safety path (run_scenario's `backend`: the same runs either way)

    def index_params(self, algorithm: str = "jssa") -> IndexParams:
        """The parameters an algorithm's episodes run with: its defaults (`default_params`),
        d_min from the campaign."""
        return dataclasses.replace(default_params(algorithm, self.paper), d_min=self.d_min)


def episode(index: int, cfg: CampaignConfig) -> Scenario:
    """Episode `index` of the campaign (a function of the seed and the index only)."""
    rng = np.random.default_rng([cfg.seed, index])
    bearing = rng.uniform(-np.pi / 3, np.pi / 3)            # start in front of the arm
    r0 = rng.uniform(2.0, 3.0)
    start = np.array([r0 * math.cos(bearing), r0 * math.sin(bearing)])
    stop_bearing = rng.uniform(-np.pi / 2.5, np.pi / 2.5)
    r1 = rng.uniform(cfg.keep_out, 1.1)
    stop = np.array([r1 * math.cos(stop_bearing), r1 * math.sin(stop_bearing)])
    speed = rng.uniform(0.4, 1.0) * cfg.v_max
    facing = math.atan2(-stop[1], -stop[0])                 # facing the robot at the stop
    walk = float(np.linalg.norm(stop - start)) / speed
    heading_in = math.atan2(*(stop - start)[::-1])
    pause = rng.uniform(1.0, 2.5)
    turn = 0.6
    leave_dir = stop_bearing + rng.uniform(-np.pi / 6, np.pi / 6)  # outward: never across the base
    away = np.array([2.8 * math.cos(leave_dir), 2.8 * math.sin(leave_dir)])
    heading_out = math.atan2(*(away - stop)[::-1])
    leave = float(np.linalg.norm(away - stop)) / speed
    t1 = walk
    t2 = t1 + 0.3
    t3 = t2 + pause
    t4 = t3 + turn
    t5 = t4 + leave
    yaws = np.unwrap([heading_in, heading_in, facing, facing, heading_out, heading_out])
    path = np.array([
        [0.0, *start, yaws[0]], [t1, *stop, yaws[1]], [t2, *stop, yaws[2]],
        [t3, *stop, yaws[3]], [t4, *stop, yaws[4]], [t5, *away, yaws[5]],
    ])
    task = "home" if rng.random() < 0.5 else "waypoints"
    sc = Scenario(name=f"campaign-s{cfg.seed}-e{index}", duration=float(t5 + 1.5), task=task, path=path)
    if task == "waypoints":
        pp = load_scenario(PICK_PLACE)
        sc.waypoints_deg, sc.segment_time, sc.start_deg = pp.waypoints_deg, pp.segment_time, pp.start_deg
    if rng.random() < 0.5:  # the right hand makes a random reach during the pause
        from .human import HumanPose, HumanShape, body_rotation, shoulder_world

        shape = HumanShape()
        rest_local = shape.segments[2, 1]

        def rest_hand(x, y, yaw):
            return body_rotation(yaw) @ rest_local + np.array([x, y, 0.0])

        # a point within reach in front of the body (toward the arm), reached at a human pace
        pose = HumanPose(stop[0], stop[1], yaws[2])
        az, el = rng.uniform(-0.8, 0.5), rng.uniform(-0.6, 0.5)       # body frame: forward, to the right
        direction = body_rotation(yaws[2]) @ np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        reach = shoulder_world(pose, shape) + rng.uniform(0.35, shape.reach) * direction
        rest_stop = rest_hand(stop[0], stop[1], yaws[2])
        hand_speed = rng.uniform(0.3, 1.0) * cfg.v_max
        t_reach = min(max(0.3, float(np.linalg.norm(reach - rest_stop)) / hand_speed), 0.45 * pause)
        rows = [[t, *rest_hand(x, y, yaw)] for t, x, y, yaw in path if t <= t2]
        rows += [[t2 + t_reach, *reach], [t3 - t_reach, *reach], [t3, *rest_stop]]
        rows += [[t, *rest_hand(x, y, yaw)] for t, x, y, yaw in path if t > t3]
        sc.right_hand = np.array(rows)
    return sc


def person_phase(sc: Scenario, t: float) -> str:
    """What the person of episode `sc` is doing at t (s): walking in, turning to face the arm,
    standing (with the right hand reaching out, held out or withdrawing), turning away, leaving."""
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


def first_violation(sc: Scenario, log, robot, humans: np.ndarray, human_radii: np.ndarray, d_min: float) -> dict:
    """Where and how the first tick below d_min happened: its time (s), the closest robot
    capsule and human part there (the paper's ids), what the person was doing, the critical
    pair's closing speed (m/s) and the filter's state in the 0.2 s before."""
    k = int(np.flatnonzero(log.d_person < d_min)[0])
    arm = robot.capsule_segments(log.q[k - 1] if k else log.q[0])         # the state at the start of tick k
    radii = np.array([c.radius for c in robot.capsules])
    r, h = np.unravel_index(np.argmin(capsule_clearance(arm, radii, humans[k], human_radii)), (len(radii), len(human_radii)))
    before = slice(max(0, k - 25), k + 1)
    return {"t": float(log.t[k]), "robot_link": robot.capsules[r].id, "robot_capsule": robot.capsules[r].name,
            "human_link": int(10 * (h // 6) + h % 6 + 1),
            "person": person_phase(sc, float(log.t[k])), "closing_speed": float(-log.d_dot[k]),
            "filter_active_share_before": float(np.mean(log.active[before])),
            "infeasible_before": int(np.sum(log.infeasible[before]))}


def _run_episode(args) -> dict:
    index, cfg, algo, out_dir = args
    from .simulation import run_scenario

    sc = episode(index, cfg)
    params = cfg.index_params(algo)
    robot = RobotModel()
    t0 = time.perf_counter()
    res = run_scenario(sc, algo, params, robot=robot, constraints=cfg.constraints, paper=cfg.paper,
                       backend=cfg.backend)
    m, log = res.metrics, res.log
    failed = m["violation_ticks"] > 0
    why = unavoidable = path = None
    if failed:
        shape = HumanShape()
        humans = person_segments(sc, len(log.t), TAU, shape)
        radii = np.tile(shape.radii, sc.people)
        why = first_violation(sc, log, robot, humans, radii, cfg.d_min)
        stop = stop_counterfactual(log, robot, humans, radii, cfg.d_min, TAU)
        unavoidable = stop.unavoidable
        why["latest_avoiding_stop_s"] = stop.latest_avoiding_stop_s
    if failed and out_dir:
        sc.safety = {"algorithm": algo, "d_min": cfg.d_min}
        if cfg.paper:
            sc.safety["paper"] = True
        if algo == "jssa" and cfg.constraints != "single":
            sc.safety["constraints"] = cfg.constraints
        path = Path(out_dir) / f"{sc.name}-{algo}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dump_scenario(sc))
    robot_ticks, human_ticks = m["robot_caused_violation_ticks"], m["human_caused_violation_ticks"]
    return {"episode": index, "algorithm": algo, "task": sc.task, "hand": sc.right_hand is not None,
            "min_distance": m["min_distance"], "min_person_distance": m["min_person_distance"],
            "violation": failed, "collision": m["collision_ticks"] > 0,
            "robot_caused_violation_ticks": robot_ticks, "human_caused_violation_ticks": human_ticks,
            "cause": "robot" if robot_ticks else "human" if human_ticks else None, "unavoidable": unavoidable,
            "active_switches": m["active_switches"],
            "ticks_at_jerk_bound": m["ticks_at_jerk_bound"], "max_jerk_ratio": m["max_jerk_ratio"],
            "max_velocity_ratio": m["max_velocity_ratio"], "max_acceleration_ratio": m["max_acceleration_ratio"],
            "min_joint_range_margin_deg": m["min_joint_range_margin_deg"], "infeasible_ticks": m["infeasible_ticks"],
            "task_progress": m["task_progress"], "waypoints_reached": m.get("waypoints_reached"),
            "handover_delivered": m.get("handover_delivered"),
            "final_joint_error_deg": m["final_joint_error_deg"], "ticks": m["ticks"],
            "compute_s": time.perf_counter() - t0, "scenario_file": str(path) if path else None, "why": why}


def as_finished(pool, fn, jobs, in_flight: int):
    """fn(job) of every job on an executor (`submit` and concurrent futures), yielded as they
    finish, with at most `in_flight` submitted and not yet yielded (the other jobs wait as
    arguments)."""
    jobs = iter(jobs)
    pending = {pool.submit(fn, j) for j in itertools.islice(jobs, in_flight)}
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for f in done:
            yield f.result()
            pending |= {pool.submit(fn, j) for j in itertools.islice(jobs, 1)}


def _dask_finished(client, jobs, in_flight: int):
    """`as_finished` of _run_episode on a Dask cluster."""
    from distributed import as_completed

    jobs = iter(jobs)
    running = as_completed(client.map(_run_episode, list(itertools.islice(jobs, in_flight)), pure=False))
    for fut in running:
        yield fut.result()
        fut.release()
        job = next(jobs, None)
        if job is not None:
            running.add(client.submit(_run_episode, job, pure=False))


def run_campaign(cfg: CampaignConfig, algos=("jssa", "ssa", "none"), workers: int | None = None,
                 out_dir: Path | str | None = "recordings/campaign", progress: ProgressOption = None,
                 dask_address: str | None = None, rows_path: Path | str | None = None) -> dict:
    """Every (episode, algorithm) run, in `workers` local processes or, with `dask_address`, on an
    existing Dask distributed cluster (the `dask` extra). Failing episodes go to `out_dir`. Only
    each run's summary row is kept, and at most a few runs per worker are queued at a time, so
    the memory does not grow with the number of episodes beyond the rows. `rows_path`: a JSON
    Lines file every finished row is appended to as it comes; a campaign started again with it
    runs only the (episode, algorithm) pairs the file does not hold yet (`resume_rows`)."""
    done = resume_rows(rows_path, cfg) if rows_path is not None else {}
    jobs = ((i, cfg, a, str(out_dir) if out_dir else None) for i in range(cfg.episodes) for a in algos
            if (i, a) not in done)
    workers = workers or (os.cpu_count() or 1)
    rows = [r for (i, a), r in done.items() if i < cfg.episodes and a in algos]
    sink = open(rows_path, "a", encoding="utf-8") if rows_path is not None else None
    if sink is not None and not done:
        sink.write(json.dumps({"config": _config_key(cfg)}) + "\n")
    with contextlib.ExitStack() as stack:
        bar = stack.enter_context(counting(progress, cfg.episodes * len(algos) - len(rows), "campaign"))
        if dask_address is not None:
            try:
                from distributed import Client
            except ImportError:
                raise RuntimeError("--dask needs the dask extra: pip install -e '.[dask]'") from None
            client = stack.enter_context(Client(dask_address))
            results = _dask_finished(client, jobs, 4 * max(1, sum(client.nthreads().values())))
        elif workers <= 1:
            results = map(_run_episode, jobs)
        else:
            pool = stack.enter_context(ProcessPoolExecutor(max_workers=workers))
            results = as_finished(pool, _run_episode, jobs, 4 * workers)
        if sink is not None:
            stack.enter_context(sink)
        for row in results:
            rows.append(row)
            if sink is not None:
                sink.write(json.dumps(row) + "\n")
                sink.flush()
            bar.update()
    rows.sort(key=lambda r: (r["algorithm"], r["episode"]))
    return {"config": cfg.__dict__, "index_params": {a: dataclasses.asdict(cfg.index_params(a)) for a in algos},
            "episodes": rows, "summary": summarise(rows, algos)}


def _config_key(cfg: CampaignConfig) -> dict:
    """What makes two campaigns' episodes the same runs (the episode count aside)."""
    key = dataclasses.asdict(cfg)
    key.pop("episodes")
    key.pop("backend")   # (both backends give the same runs)
    return key


def resume_rows(path: Path | str, cfg: CampaignConfig) -> dict:
    """The rows a `rows_path` file already holds, by (episode, algorithm); {} for a missing or empty
    file. A file written for another configuration (seed, v_max, d_min, the filter) is refused:
    ValueError naming it. A last line cut short (the run was stopped while writing) is left out."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return {}
    lines = path.read_text(encoding="utf-8").splitlines()
    head = json.loads(lines[0])
    if head.get("config") != _config_key(cfg):
        raise ValueError(f"{path}: its rows are of another campaign ({head.get('config')}), not {_config_key(cfg)}")
    rows = {}
    for line in lines[1:]:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[(row["episode"], row["algorithm"])] = row
    return rows


HUMAN_PARTS = {1: "head", 2: "core body", 3: "right arm", 4: "left arm", 5: "right leg", 6: "left leg"}


def violation_cause(row: dict) -> str:
    """The first violation of an episode's row in words: what the person was doing, which part
    met which robot capsule, and whether a stop in the second before could have avoided it."""
    w = row["why"]
    stop = (f"no stop in the {STOP_WINDOW_S:g} s before avoids it" if row["unavoidable"] else
            f"a stop {w['latest_avoiding_stop_s']:.2f} s before avoids it")
    return (f"{w['person']}: {HUMAN_PARTS.get(w['human_link'] % 10, w['human_link'])} at the "
            f"{w['robot_capsule'].replace('_', ' ')} (link {w['robot_link']}) at {w['t']:.2f} s; {stop}")


def summarise(rows: list[dict], algos) -> dict:
    out = {}
    none_progress = {r["episode"]: r["task_progress"] for r in rows if r["algorithm"] == "none"}
    for a in algos:
        rs = [r for r in rows if r["algorithm"] == a]
        if not rs:
            continue
        d = np.array([r["min_person_distance"] for r in rs])
        robot = [r for r in rs if r["cause"] == "robot"]
        human = [r for r in rs if r["cause"] == "human"]
        prog = [r["task_progress"] / none_progress[r["episode"]] for r in rs
                if r["task"] == "waypoints" and none_progress.get(r["episode"])]
        out[a] = {
            "episodes": len(rs),
            "share_below_d_min": float(np.mean([r["violation"] for r in rs])),
            "share_colliding": float(np.mean([r["collision"] for r in rs])),
            "min_distance_p1": float(np.percentile(d, 1)), "min_distance_p5": float(np.percentile(d, 5)),
            "min_distance_median": float(np.median(d)),
            "ticks_at_jerk_bound": int(sum(r["ticks_at_jerk_bound"] for r in rs)),
            "max_jerk_ratio": float(max(r["max_jerk_ratio"] for r in rs)),
            "max_velocity_ratio": float(max(r["max_velocity_ratio"] for r in rs)),
            "max_acceleration_ratio": float(max(r["max_acceleration_ratio"] for r in rs)),
            "min_joint_range_margin_deg": float(min(r["min_joint_range_margin_deg"] for r in rs)),
            "infeasible_ticks": int(sum(r["infeasible_ticks"] for r in rs)),
            "task_progress_vs_none": float(np.mean(prog)) if prog else None,
            "compute_s_per_episode": float(np.mean([r["compute_s"] for r in rs])),
            "failing_episodes": [r["episode"] for r in rs if r["violation"]],
            "robot_caused_episodes": len(robot), "human_caused_episodes": len(human),
            "unavoidable_episodes": sum(1 for r in rs if r["unavoidable"]),
            "robot_caused_episode_ids": [r["episode"] for r in robot],
            "human_caused_episode_ids": [r["episode"] for r in human],
            "human_caused_causes": {str(r["episode"]): violation_cause(r) for r in human},
            "unavoidable_episode_ids": [r["episode"] for r in rs if r["unavoidable"]],
            "failures_at_base_or_upper_arm": sum(1 for r in rs if r["why"] and r["why"]["robot_link"] <= 2),
            "failures_by_human_link": {str(h): sum(1 for r in rs if r["why"] and r["why"]["human_link"] == h)
                                       for h in sorted({r["why"]["human_link"] for r in rs if r["why"]})},
            "failing_files": [r["scenario_file"] for r in rs if r["scenario_file"]],
        }
    return out


LISTED = 20
"""Episodes listed by name per line of the Markdown summary (the JSON has them all)."""


def _listed(items: list) -> str:
    more = f" ... ({len(items) - LISTED} more)" if len(items) > LISTED else ""
    return ", ".join(map(str, items[:LISTED])) + more


def campaign_markdown(result: dict) -> str:
    s = result["summary"]
    algos = list(s)
    cfg = result["config"]
    keys = [("share_below_d_min", "episodes with d < d_min", "pct"), ("share_colliding", "episodes with d <= 0", "pct"),
            ("robot_caused_episodes", "episodes with a robot-caused tick below d_min", "i"),
            ("human_caused_episodes", "episodes below d_min by the person only", "i"),
            ("unavoidable_episodes", f"failing episodes no stop in the {STOP_WINDOW_S:g} s before avoids", "i"),
            ("min_distance_p1", "min person distance p1 (m)", "f"), ("min_distance_p5", "min person distance p5 (m)", "f"),
            ("min_distance_median", "min person distance median (m)", "f"), ("ticks_at_jerk_bound", "ticks at the jerk bound", "i"),
            ("max_jerk_ratio", "max jerk ratio", "f"), ("max_velocity_ratio", "max velocity ratio", "f"),
            ("max_acceleration_ratio", "max acceleration ratio", "f"),
            ("min_joint_range_margin_deg", "closest joint to its stop (deg)", "f"), ("infeasible_ticks", "infeasible ticks", "i"),
            ("task_progress_vs_none", "pick-and-place progress vs none", "f"),
            ("compute_s_per_episode", "compute per episode (s)", "f")]
    lines = [f"{cfg['episodes']} episodes, seed {cfg['seed']}, v_max {cfg['v_max']:g} m/s, d_min {cfg['d_min']:g} m", "",
             "| | " + " | ".join(algos) + " |", "|---|" + "---|" * len(algos)]
    for key, label, kind in keys:
        vals = []
        for a in algos:
            v = s[a][key]
            vals.append("-" if v is None else f"{100 * v:.1f}%" if kind == "pct" else f"{v:.3f}" if kind == "f" else str(v))
        lines.append(f"| {label} | " + " | ".join(vals) + " |")
    for a in algos:
        if s[a]["failing_episodes"]:
            n = len(s[a]["failing_episodes"])
            lines.append(f"\n{a}: {n} failing episodes; in {s[a]['failures_at_base_or_upper_arm']} of them the first "
                         "violation is at the base or the upper arm (links 1-2, which cannot back away from a person "
                         "beside the pedestal); human parts involved: " +
                         ", ".join(f"{HUMAN_PARTS.get(int(h) % 10, h)} {c}" for h, c in s[a]["failures_by_human_link"].items()))
            lines.append(f"\n{a}: failing episodes {_listed(s[a]['failing_episodes'])} (scenario files: "
                         f"{', '.join(s[a]['failing_files'][:5])}{' ...' if len(s[a]['failing_files']) > 5 else ''})")
            lines.append(f"\n{a}: robot-caused: {_listed(s[a]['robot_caused_episode_ids']) or 'none'}; "
                         f"unavoidable: {_listed(s[a]['unavoidable_episode_ids']) or 'none'}")
        causes = list(s[a]["human_caused_causes"].items())
        if causes:
            lines.append(f"\n{a}: below d_min by the person only:")
            lines += [f"- episode {e}: {why}" for e, why in causes[:LISTED]]
            if len(causes) > LISTED:
                lines.append(f"- ... ({len(causes) - LISTED} more)")
    return "\n".join(lines) + "\n"
