"""The demo's world: which scenario the cell comes from (obstacles, robot start, the human's
start or path), the tasks the GUI offers, and the controller built for it. Everything here is a
thin use of the `jssa` library; no control happens in this module."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from jssa.controller import Controller
from jssa.human import HumanPose
from jssa.robot import RobotModel
from jssa.safety import IndexParams
from jssa.scenario import ALGORITHMS, SCENARIOS, Scenario, load_scenario  # noqa: F401  (ALGORITHMS: re-exported)
from jssa.simulation import controller_for


# GUI label -> the library's task name
TASKS = {"home": "home", "pick-and-place": "waypoints", "handover": "handover"}
TASK_LABEL = {v: k for k, v in TASKS.items()}

D_MIN_LIMIT = 1.0
"""Largest d_min the demo accepts (m): larger margins leave no room to move in the cell."""

DEFAULT_START = HumanPose(2.0, 0.0, math.pi)
"""Where the human stands when no scenario is given: 2 m in front of the robot, facing it."""


def shipped_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def default_scenario() -> Scenario:
    """The empty cell: no obstacles, the arm at home, the human standing in front of it."""
    p = DEFAULT_START
    return Scenario(name="demo", duration=1.0, task="home", start_deg=np.array([0.0, 0.0, 0.0, 0.0, -90.0, 0.0]),
                    path=np.array([[0.0, p.x, p.y, p.yaw]]), source="<demo default>")


@dataclass
class PickPlace:
    """The pick-and-place loop of the shipped pick_place scenario (joint waypoints, rad)."""

    waypoints: list[np.ndarray]
    segment_time: float

    @classmethod
    def load(cls) -> "PickPlace":
        sc = load_scenario("pick_place")
        return cls([np.radians(w) for w in sc.waypoints_deg], sc.segment_time)


def safety_params(scenario: Scenario, fallback: IndexParams) -> tuple[str | None, IndexParams]:
    """The scenario's [safety] table over `fallback`: every key that is a field of IndexParams
    (raises InvalidParameter for bad values)."""
    names = {f.name for f in dataclasses.fields(IndexParams)}
    params = dataclasses.replace(fallback, **{k: float(v) for k, v in scenario.safety.items() if k in names})
    return scenario.safety.get("algorithm"), params


@dataclass
class World:
    """One build of the cell. `generation` grows with every rebuild (the scene and the rerun
    stream redraw the static parts when it changes)."""

    scenario: Scenario
    generation: int
    task: str = "home"                 # the library's task name currently given to the controller
    obstacles: list = field(default_factory=list)

    @property
    def start_pose(self) -> HumanPose:
        return self.scenario.human_pose(0.0)

    @property
    def start_deg(self) -> np.ndarray:
        sd = self.scenario.start_deg
        return np.array([0.0, 0.0, 0.0, 0.0, -90.0, 0.0]) if sd is None else np.asarray(sd, dtype=float)


def build_controller(scenario: Scenario, algorithm: str, params: IndexParams, robot: RobotModel | None = None) -> Controller:
    """A controller for the scenario's cell. Each controller gets its own RobotModel (its own
    pinocchio Data), so a build in a GUI thread never touches the running controller's model."""
    return controller_for(scenario, robot or RobotModel(), algorithm, params,
                          host_delay=scenario.safety.get("host_delay", 0.1))


def give_task(controller: Controller, task: str, pick_place: PickPlace) -> None:
    """Give the controller one of the demo's tasks (library names: home, waypoints, handover)."""
    if task == "waypoints":
        controller.set_task("waypoints", pick_place.waypoints, pick_place.segment_time)
    elif task in ("home", "handover"):
        controller.set_task(task)
    else:
        raise ValueError(f"unknown task {task!r}: choose one of {', '.join(TASKS)}")
