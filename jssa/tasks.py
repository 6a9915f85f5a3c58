"""Tasks of the host: what the JPC is asked to do (paper Sec. III-C). A task turns the current
robot state into a plan; the controller asks for one when the buffer has run out or after a
replan request."""

from __future__ import annotations

import math

import numpy as np

from .jpc import JerkPlanner, Plan
from .robot import RobotModel


def at_rest(x: np.ndarray, tol: float = 1e-6) -> bool:
    """Every joint's velocity and acceleration (rows 1 and 2 of the state x, 3 x n) below tol."""
    return bool((np.abs(x[1:]) < tol).all())


class Task:
    name = "task"
    done = False
    follows_hand = False  # whether wants_replan needs to be asked every tick

    def __init__(self, robot: RobotModel, planner: JerkPlanner):
        self.robot = robot
        self.planner = planner

    def plan(self, x: np.ndarray, hand: np.ndarray | None) -> Plan | None:
        """A plan from state x (3 x n) or None when there is nothing to do."""
        raise NotImplementedError

    def finished_plan(self, plan: Plan) -> None:
        """The buffer ran through `plan` without a replan."""

    def wants_replan(self, x: np.ndarray, hand: np.ndarray | None, hand_speed: float) -> bool:
        """The host should plan again (a moved goal, say)."""
        return False

    @property
    def progress(self) -> float:
        return 0.0


class HoldTask(Task):
    """Stay wherever the arm comes to rest: never plans (after a fault, at shutdown)."""

    name = "hold"

    def plan(self, x, hand):
        return None


class HomeTask(Task):
    """Stay at home [0, 0, 0, 0, -90, 0] deg (or the given posture)."""

    name = "home"

    def __init__(self, robot, planner, home: np.ndarray | None = None, tol: float = np.radians(0.01)):
        super().__init__(robot, planner)
        self.home = robot.home.copy() if home is None else np.asarray(home, dtype=float)
        self.tol = tol

    def plan(self, x, hand):
        if np.max(np.abs(x[0] - self.home)) < self.tol and at_rest(x):
            return None
        return self.planner.plan(x, [self.home])


class WaypointTask(Task):
    """A pick-and-place loop through joint waypoints (rad), `segment_time` (s) between them."""

    name = "waypoints"

    def __init__(self, robot, planner, waypoints: list[np.ndarray], segment_time: float = 1.0):
        super().__init__(robot, planner)
        if len(waypoints) < 1:
            raise ValueError("a waypoint task needs at least one waypoint")
        self.waypoints = [np.asarray(w, dtype=float) for w in waypoints]
        self.segment_time = segment_time
        self.index = 0
        self.reached = 0

    def plan(self, x, hand):
        return self.planner.plan(x, [self.waypoints[self.index]], self.segment_time)

    def finished_plan(self, plan):
        self.reached += 1
        self.index = (self.index + 1) % len(self.waypoints)

    @property
    def progress(self) -> float:
        return float(self.reached)


class HandoverTask(Task):
    """Deliver the tool to the human's right hand: the goal is the hand moved `beside` (m)
    horizontally toward the robot's base axis and `above` (m) up (the tool offered on the robot's
    side of the hand, clear of the person's body), or hand + `standoff` (m, world) when given;
    reached by position IK; planned again when the hand moves more than `replan_distance` (m) from
    where it was at the last plan; done when the tool is within `done_tolerance` of the goal while
    the hand is still (speed below `still_speed`, m/s)."""

    name = "handover"
    follows_hand = True

    def __init__(self, robot, planner, standoff=None, beside: float = 0.15, above: float = 0.15,
                 replan_distance: float = 0.04, done_tolerance: float = 0.02, still_speed: float = 0.05,
                 segment_time: float = 2.0):
        super().__init__(robot, planner)
        self.standoff = None if standoff is None else np.asarray(standoff, dtype=float)
        self.beside, self.above = beside, above
        self.replan_distance = replan_distance
        self.done_tolerance = done_tolerance
        self.still_speed = still_speed
        self.segment_time = segment_time
        self.planned_hand: np.ndarray | None = None
        self.goal: np.ndarray | None = None
        self.ik_residual = np.inf
        self.tool_error = np.inf

    def plan(self, x, hand):
        if hand is None:
            return None
        self.planned_hand = np.array(hand, dtype=float)
        self.goal = self.planned_hand + self.offset(self.planned_hand)
        q_goal, self.ik_residual = self.inverse_kinematics(self.goal, x[0])
        if np.max(np.abs(q_goal - x[0])) < 1e-4 and at_rest(x):
            return None
        return self.planner.plan(x, [q_goal], self.segment_time)

    def inverse_kinematics(self, goal: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, float]:
        """`RobotModel.inverse_kinematics_position`, compiled (`jssa.compiled.tool_ik`) when the
        planner is (its backend) and the arm has a compiled chain."""
        ik = self._compiled_tool()
        return self.robot.inverse_kinematics_position(goal, q0) if ik is None else ik(goal, q0)

    def tool_position(self, q: np.ndarray) -> np.ndarray:
        """`RobotModel.tool_position`, compiled like `inverse_kinematics`."""
        ik = self._compiled_tool()
        return self.robot.tool_position(q) if ik is None else ik.position(q)

    def _compiled_tool(self):
        """The arm's compiled tool kinematics (`jssa.compiled.tool_ik`) when the planner is
        compiled and the arm has a compiled chain, else None."""
        if self.planner.backend != "compiled":
            return None
        from .compiled import tool_ik

        return tool_ik(self.robot)

    def offset(self, hand: np.ndarray) -> np.ndarray:
        """Where the tool goes relative to the hand (m, world)."""
        if self.standoff is not None:
            return self.standoff
        toward = -hand[:2] / max(math.hypot(hand[0], hand[1]), 1e-9)   # horizontally, toward the base axis
        return np.array([self.beside * toward[0], self.beside * toward[1], self.above])

    def wants_replan(self, x, hand, hand_speed):
        if hand is None:
            return False
        if self.goal is not None:
            e = self.tool_position(x[0]) - self.goal
            self.tool_error = math.sqrt(float(e @ e))
            self.done = self.tool_error < self.done_tolerance and hand_speed < self.still_speed
        if self.planned_hand is None:
            return True
        r = np.asarray(hand) - self.planned_hand
        return math.sqrt(float(r @ r)) > self.replan_distance

    @property
    def progress(self) -> float:
        return 1.0 if self.done else 0.0


PAPER_HANDOVER_STANDOFF = (0.0, 0.0, 0.3)
"""m: the handover goal of `--paper`, 0.3 m above the hand (the default guard's goal is beside
the hand, `HandoverTask`)."""


def make_task(name: str, robot: RobotModel, planner: JerkPlanner, waypoints=None, segment_time: float = 1.0,
              paper: bool = False) -> Task:
    if name == "home":
        return HomeTask(robot, planner)
    if name == "waypoints":
        return WaypointTask(robot, planner, waypoints or [], segment_time)
    if name == "handover":
        return HandoverTask(robot, planner, PAPER_HANDOVER_STANDOFF if paper else None)
    raise ValueError(f"unknown task {name!r}: choose home, waypoints or handover")
