"""Headless runs: a scenario file through the controller, faster than real time, into a log, the
metrics and (optionally) a rerun recording."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .controller import Controller, ControllerConfig, Tick
from .dynamics import TAU
from .guard import GuardParams, default_params
from .metrics import run_metrics
from .robot import RobotModel
from .safety import IndexParams
from .scenario import Scenario


class RunLog:
    """Per-tick arrays of a run, preallocated (the control loop only writes into them)."""

    def __init__(self, ticks: int, n: int = 6, scene: bool = False, people: int = 1):
        z = lambda *s: np.zeros((ticks, *s))  # noqa: E731
        self.k = np.arange(ticks)
        self.t = np.zeros(ticks)
        self.q, self.dq, self.ddq, self.u, self.u_nominal = z(n), z(n), z(n), z(n), z(n)
        self.d, self.d_dot, self.d_ddot, self.phi = z(), z(), z(), z()
        self.d_person = z()                            # closest robot x person pair (m)
        self.violation = np.zeros(ticks, np.int8)      # 0, HUMAN_CAUSED (1), ROBOT_CAUSED (2)
        self.rel_velocity, self.rel_acceleration = z(), z()
        self.active = np.zeros(ticks, bool)
        self.braked = np.zeros(ticks, bool)
        self.infeasible = np.zeros(ticks, bool)
        self.internal_replan = np.zeros(ticks, bool)
        self.host_replan = np.zeros(ticks, bool)
        self.robot_link = np.zeros(ticks, int)
        self.agent_id = np.zeros(ticks, int)
        self.robot_point, self.agent_point = z(3), z(3)
        self.robot_surface, self.agent_surface = z(3), z(3)
        self.safety_time_s, self.step_time_s = z(), z()
        self.scene = scene
        self.human_segments = z(6 * people, 2, 3) if scene else None  # (the arm is drawn from q)

    def store(self, i: int, tick: Tick) -> None:
        self.t[i] = tick.t
        self.q[i], self.dq[i], self.ddq[i] = tick.q, tick.dq, tick.ddq
        self.u[i], self.u_nominal[i] = tick.u, tick.u_nominal
        self.d[i], self.d_dot[i], self.d_ddot[i], self.phi[i] = tick.d, tick.d_dot, tick.d_ddot, tick.phi
        self.rel_velocity[i], self.rel_acceleration[i] = tick.rel_velocity, tick.rel_acceleration
        self.active[i], self.infeasible[i] = tick.active, tick.infeasible
        self.d_person[i], self.violation[i] = tick.d_person, tick.violation
        self.braked[i] = tick.braked
        self.internal_replan[i], self.host_replan[i] = tick.internal_replan, tick.host_replan
        p = tick.pair
        self.robot_link[i], self.agent_id[i] = p.robot_link, p.agent_id
        self.robot_point[i], self.agent_point[i] = p.robot_point, p.agent_point
        self.robot_surface[i], self.agent_surface[i] = p.robot_surface, p.agent_surface
        self.safety_time_s[i], self.step_time_s[i] = tick.safety_time_s, tick.step_time_s
        if self.scene:
            self.human_segments[i] = tick.human_segments


@dataclass
class RunResult:
    scenario: Scenario
    algorithm: str
    params: IndexParams
    log: RunLog
    metrics: dict
    wall_time_s: float
    recording: Path | None = None
    extra: dict = field(default_factory=dict)


def controller_for(scenario: Scenario, robot: RobotModel, algorithm: str, params: IndexParams,
                   tau: float = TAU, host_delay: float = ControllerConfig.host_delay, constraints: str = "single", paper: bool = False,
                   human_velocity_clip: float | None = None, guard: GuardParams | None = None,
                   backend: str = "compiled") -> Controller:
    start = None if scenario.start_deg is None else np.radians(scenario.start_deg)
    waypoints = [np.radians(w) for w in scenario.waypoints_deg]
    config = ControllerConfig(algorithm=algorithm, params=params, tau=tau, host_delay=host_delay,
                              constraints=constraints, paper=paper, human_velocity_clip=human_velocity_clip,
                              guard=guard or GuardParams(), backend=backend)
    return Controller(robot, scenario.task, config, scenario.obstacles, start=start,
                      waypoints=waypoints, segment_time=scenario.segment_time, people=scenario.people)


def run_settings(scenario: Scenario, algorithm: str, params: IndexParams | None, host_delay: float | None,
                 constraints: str | None, paper: bool | None, human_velocity_clip: float | None):
    """A run's (params, host_delay, constraints, paper, human_velocity_clip): each as given, or
    (None) from the scenario's [safety] table, else the default."""
    s = scenario.safety
    paper = s.get("paper", False) if paper is None else paper
    if params is None:
        params = scenario.index_params(default_params(algorithm, paper))
    host_delay = s.get("host_delay", ControllerConfig.host_delay) if host_delay is None else host_delay
    constraints = constraints or s.get("constraints", "single")
    if human_velocity_clip is None:
        human_velocity_clip = s.get("human_velocity_clip")
    return params, host_delay, constraints, paper, human_velocity_clip


def run_scenario(scenario: Scenario, algorithm: str = "jssa", params: IndexParams | None = None,
                 record: Path | str | None = None, robot: RobotModel | None = None,
                 tau: float = TAU, host_delay: float | None = None, constraints: str | None = None,
                 paper: bool | None = None, human_velocity_clip: float | None = None,
                 guard: GuardParams | None = None, backend: str = "compiled", humans=None) -> RunResult:
    """Run a scenario headless. `humans`: a `jssa.human_record.FrameReplay` whose recorded frames
    place the people instead of the scenario's paths (`at(t)` each tick). Parameters not given (None) come from the scenario's [safety]
    table, then from the defaults (`params`: `default_params`; `paper`: False, the default guard; `constraints`, which only
    the paper's filter reads: single, the critical pair; `human_velocity_clip`: none). `backend`:
    the safety path (every filter's), compiled (`jssa.compiled`) or the Python reference."""
    robot = robot or RobotModel()
    params, host_delay, constraints, paper, human_velocity_clip = run_settings(
        scenario, algorithm, params, host_delay, constraints, paper, human_velocity_clip)
    ctrl = controller_for(scenario, robot, algorithm, params, tau, host_delay, constraints, paper, human_velocity_clip,
                          guard, backend)
    ticks = int(round(scenario.duration / tau))
    log = RunLog(ticks, robot.nq, scene=record is not None, people=scenario.people)
    poses = scenario.pose_track(np.arange(ticks) * tau) if humans is None else None
    goal = ctrl.start.copy()
    handover_time = None
    wall0 = time.perf_counter()
    for i in range(ticks):
        tick = ctrl.step(poses[i] if humans is None else humans.at(i * tau))
        log.store(i, tick)
        if ctrl.buffer.plan.goals:
            goal = ctrl.buffer.plan.goals[-1]
        if handover_time is None and ctrl.task.done:
            handover_time = tick.t
    wall = time.perf_counter() - wall0
    metrics = run_metrics(log, robot.limits, params.d_min, tau, goal)
    metrics["task_progress"] = ctrl.task.progress
    if scenario.task == "waypoints":  # a loop has no final goal: the error says nothing there
        metrics["final_joint_error_deg"] = None
    metrics["waypoints_reached"] = int(ctrl.task.progress) if scenario.task == "waypoints" else 0
    metrics["handover_delivered"] = (handover_time is not None) if scenario.task == "handover" else None
    metrics["handover_time_s"] = None if handover_time is None else float(handover_time)
    metrics["shield_brake_ticks"] = int(np.sum(log.braked))
    metrics["plans_held"] = ctrl.plans_held
    if scenario.task == "handover":
        metrics["tool_goal_error_m"] = float(ctrl.task.tool_error)
    metrics["realtime_factor"] = float(scenario.duration / wall) if wall > 0 else None
    result = RunResult(scenario, algorithm, params, log, metrics, wall)
    if ctrl.backend_note:
        result.extra["backend_note"] = ctrl.backend_note
    if record is not None:
        from .recording import write_run

        result.recording = write_run(record, log, robot, ctrl.distance.human_radii, scenario.obstacles, params.d_min,
                                     application_id=f"jssa-{scenario.name}")
    return result
