"""The integrated controller of Fig. 4: host task -> JPC buffer -> safety filter -> integrator,
with the replan mechanism of Sec. III-C. One `step` is one tick of tau; it does no I/O."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .dynamics import TAU, step_joints
from .geometry import CriticalPair, DistanceModel, Obstacle, human_index
from .compiled import BACKENDS, SerialChain, available as compiled_available
from .filters import controller_filter
from .guard import GuardParams, default_params, receiving_hand_id
from .human import HumanPose, HumanShape, PeopleEstimate
from .jpc import JerkBuffer, JerkPlanner, Plan, PlanningError
from .robot import RobotModel
from .safety import FilterInput, IndexParams, InvalidParameter
from .tasks import Task, at_rest, make_task


@dataclass
class ControllerConfig:
    """algorithm: jssa | ssa | cbf | ssm | none; tau (s); host_delay (s): the host's (unknown to
    the controller) time to answer a replan request; and how human poses are trusted.

    `paper`: the paper's integration exactly (the filter of `constraints` on the critical pair of
    every robot x agent pair, host plans held while the filter acts, the replans on the first
    inactive tick, no shield). Otherwise jssa is the default guard (`jssa.guard`: a row for every
    pair that means something, fixtures and the receiving hand by their own rows) behind the
    braking shield (`jssa.shield`): while the rows act, the host plans again from the arm's state
    every `guard.replan_time` seconds, and once more `guard.quiet_time` after they let go (no
    stop first); every new plan is checked against the people as they stand (a refused one brings
    the arm to rest).
    `human_velocity_clip` (m/s): clip each axis of the people's estimated velocity, as the
    original code did (0.1); None: the estimate as it is."""

    algorithm: str = "jssa"
    params: IndexParams | None = None  # None: `default_params(algorithm, paper)`, as `jssa run` takes
    tau: float = TAU
    host_delay: float = 0.1
    paper: bool = False
    constraints: str = "single"      # with paper: single: the critical pair | all: every pair nearby
    activation: float = 0.5          # m: with paper and constraints = all, pairs closer than this get a row
    guard: GuardParams = field(default_factory=GuardParams)
    human_velocity_clip: float | None = None
    backend: str = "compiled"        # the safety path: compiled (jssa.compiled) | reference (Python)
    tracking_timeout: float = 0.25   # s without a new human pose: tracking lost, the arm stops
    max_jump: float = 0.5            # m: a body that moves further in one sample is refused
    reacquire_ticks: int = 25        # consecutive consistent samples that re-acquire a jumped pose

    def __post_init__(self) -> None:
        if self.params is None:
            self.params = default_params(self.algorithm, self.paper)


ROBOT_SPEED_TOWARD = 0.05
"""m/s: a tick below d_min is the robot's fault when the robot's point of a pair below d_min
moves toward that person faster than this, whatever the person did."""
NO_VIOLATION, HUMAN_CAUSED, ROBOT_CAUSED = 0, 1, 2


@dataclass
class Tick:
    """What one tick did (telemetry; the controller keeps no history)."""

    k: int
    t: float                 # time at the start of the tick (s)
    q: np.ndarray            # joint state after the tick (rad, rad/s, rad/s^2)
    dq: np.ndarray
    ddq: np.ndarray
    u_nominal: np.ndarray    # rad/s^3
    u: np.ndarray            # the command that was integrated (rad/s^3)
    pair: CriticalPair
    d: float
    d_dot: float
    d_ddot: float
    phi: float
    active: bool
    infeasible: bool
    rel_velocity: float
    rel_acceleration: float
    internal_replan: bool
    host_replan: bool
    tracking_lost: bool
    safety_time_s: float     # critical pair + filter
    step_time_s: float       # the whole tick
    human_segments: np.ndarray
    braked: bool = False         # the shield replaced the filter's command by the brake
    d_person: float = math.inf   # the closest robot x person pair at x_k (m), whatever the filter guards
    violation: int = NO_VIOLATION  # below d_min at x_k: ROBOT_CAUSED or HUMAN_CAUSED (who moved into whom)


class Controller:
    """JPC + safety filter for one robot among humans and static obstacles."""

    def __init__(self, robot: RobotModel, task: Task | str = "home", config: ControllerConfig | None = None,
                 obstacles: list[Obstacle] = (), human_shape: HumanShape | None = None,
                 start: np.ndarray | None = None, waypoints=None, segment_time: float = 1.0, people: int = 1):
        self.robot = robot
        self.config = config or ControllerConfig()
        self.human_shape = human_shape or HumanShape()
        if people < 1:
            raise ValueError(f"people = {people}: at least one person")
        self.people = people
        cfg = self.config
        clip = cfg.human_velocity_clip
        if clip is not None and not (math.isfinite(clip) and clip > 0):
            raise InvalidParameter(f"human velocity clip {clip!r} must be a finite speed > 0 (m/s)")
        if cfg.backend not in BACKENDS:
            raise InvalidParameter(f"backend = {cfg.backend!r}: choose one of {', '.join(BACKENDS)}")
        self.chain = None
        self.backend_note: str | None = None  # why the compiled backend was asked for and not used
        if cfg.backend == "compiled":
            self.chain = SerialChain.from_robot(robot) if compiled_available() else None
            if self.chain is None:
                self.backend_note = ("the compiled guard needs numba and an arm of revolute joints: "
                                     "the reference step runs")
        self.obstacles = list(obstacles)
        self._build_distance()
        self.planner = JerkPlanner(robot.limits, self.config.tau, robot.plan_speed_scale, robot.min_segment_time,
                                   backend=cfg.backend)
        self.task = task if isinstance(task, Task) else make_task(task, robot, self.planner, waypoints, segment_time,
                                                                  self.config.paper)
        self._use_filter(*self._make_filter(self.config.algorithm, self.config.params, self.config.constraints))
        self.buffer = JerkBuffer(robot.nq)
        if self.chain is not None:   # the people's capsules and velocity, and the integration (1), compiled
            from . import compiled_step
            self.humans = compiled_step.CompiledPeople(self.human_shape, people, clip)
            self._integrate = compiled_step.step_joints   # ((3, n): its rows unpack as q, dq, ddq)
        else:
            self.humans = PeopleEstimate(self.human_shape, clip)
            self._integrate = step_joints
        self.start = robot.home.copy() if start is None else np.asarray(start, dtype=float)
        self.reset()

    # ---- configuration ------------------------------------------------------------------------
    def set_algorithm(self, name: str, params: IndexParams | None = None, constraints: str | None = None,
                      paper: bool | None = None) -> None:
        """Swap the safety filter, and with `constraints` (single | all) what the paper's jssa
        guards, with `paper` whether jssa is the paper's filter or the guard (a bad name or
        parameter raises and changes nothing)."""
        cfg = self.config
        params = params or cfg.params
        constraints = constraints or cfg.constraints
        paper = cfg.paper if paper is None else paper
        if paper != cfg.paper:  # the guard leaves the pairs of the fixed base with a fixture out
            old = (self.distance, self._person_pairs, self._not_hand_pair, self._moves_toward, cfg.paper)
            cfg.paper = paper
            self._build_distance()
            try:
                new = self._make_filter(name, params, constraints)
            except Exception:
                self.distance, self._person_pairs, self._not_hand_pair, self._moves_toward, cfg.paper = old
                raise
        else:
            new = self._make_filter(name, params, constraints)
        self._use_filter(*new)
        cfg.algorithm = name
        cfg.params = params
        cfg.constraints = constraints

    def _build_distance(self) -> None:
        self.distance = DistanceModel(self.robot, self.human_shape.radii, self.obstacles, self.people,
                                      static_fixture_pairs=self.config.paper, chain=self.chain)
        self._person_pairs = self.distance.person_pair & self.distance.movable_pair
        self._not_hand_pair = self.distance.pair_human_row != human_index(receiving_hand_id())
        self._moves_toward = None   # who moved, compiled: on the pair rows of a compiled critical pair
        if self.chain is not None:
            from .compiled_step import CompiledWhoMoved
            self._moves_toward = CompiledWhoMoved(self.chain, self.distance.pair_robot)

    def _make_filter(self, name: str, params: IndexParams, constraints: str):
        """(filter, shield) by the rule of `jssa.filters.controller_filter` (the shield None
        unless the default guard runs); nothing is assigned here."""
        cfg = self.config
        return controller_filter(name, self.robot, params, cfg.tau, paper=cfg.paper, constraints=constraints,
                                 activation=cfg.activation, guard=cfg.guard, distance=self.distance,
                                 chain=self.chain, task=self.task.name)

    def _use_filter(self, safety_filter, shield) -> None:
        """The filter and shield the ticks run, and the filter's whole step in one compiled call
        when it has one (`SafetyFilter.compiled_tick`: the guard's, and the single pair's of the
        paper's jssa and of cbf)."""
        self.filter, self.shield = safety_filter, shield
        self._compiled_tick = safety_filter.compiled_tick(self.distance)

    @property
    def guarded(self) -> bool:
        """Whether the default guard runs (jssa behind the shield, not --paper)."""
        return self.shield is not None

    def set_params(self, params: IndexParams) -> None:
        self.set_algorithm(self.config.algorithm, params)

    def set_task(self, task: Task | str, waypoints=None, segment_time: float = 1.0) -> None:
        """Give the host a new task (home | waypoints | handover); it plans at once."""
        self.task = task if isinstance(task, Task) else make_task(task, self.robot, self.planner, waypoints, segment_time,
                                                                  self.config.paper)
        self.filter.set_task(self.task.name)
        self.host_due = self.k * self.config.tau

    def reset(self, q: np.ndarray | None = None) -> None:
        """Arm at rest at q (default: the start posture), empty buffer, a host plan requested."""
        n = self.robot.nq
        self.q = (self.start if q is None else np.asarray(q, dtype=float)).copy()
        self.dq = np.zeros(n)
        self.ddq = np.zeros(n)
        self.k = 0
        self.buffer.clear()
        self.filter.reset()
        self.humans.reset()
        self.was_active = False
        self.host_due: float | None = 0.0
        self.triggers = 0
        self.infeasible_count = 0
        self.internal_replans = 0
        self.host_replans = 0
        self._plan_disturbed = False
        self.quiet = 0               # ticks since the last safety action
        self._replan_pending = False  # a safety action since the last replan
        self._stop_if_refused = False
        self._last_host_plan = 0
        self.plans_held = 0          # host plans not loaded: their path came too close to a person
        self.reanchors = 0           # times the state was set to the arm's (a missed command held its velocity)
        self.last_error: str | None = None
        self._poses: list[HumanPose | None] = [None] * self.people
        self._since_pose = 0.0
        self._jumped: list[tuple[HumanPose, int] | None] = [None] * self.people
        self.tracking_lost = False
        self.refused_poses = 0

    @property
    def state(self) -> np.ndarray:
        """[q; dq; ddq] as a 3 x n array."""
        return np.array((self.q, self.dq, self.ddq))  # (np.vstack costs 4x more)

    def stop(self) -> None:
        """Bring the arm to rest with bounded jerk (the internal replan), dropping the plan."""
        self._load_stop()
        self.host_due = None

    def reanchor(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> None:
        """Go on from the state (q rad, dq rad/s, ddq rad/s^2) the arm is really in, not the one
        integrated: the arm's controller held its last velocity over a missed command (FANUC's
        rule), so the next jerk must start from there. The plan in the buffer was for the old
        state: the host plans again from this one at once (a bounded-jerk stop when it cannot);
        a stop that was running (or an arm at rest with nothing to do) stops again from here."""
        b = self.buffer
        stopping = (b.remaining > 0 and not b.plan.goals) or (b.remaining == 0 and self.host_due is None)
        self.q, self.dq, self.ddq = (np.array(x, dtype=float) for x in (q, dq, ddq))
        self.buffer.clear()
        self.reanchors += 1
        if stopping:
            self._load_stop()
            return
        self._plan_disturbed = True
        self.host_due = self.k * self.config.tau

    def _load_stop(self) -> None:
        """The internal replan: a bounded-jerk stop where the arm is (kept as is if none exists)."""
        try:
            self.buffer.load(Plan(self.planner.stop(self.state)))
        except PlanningError as e:
            self.last_error = str(e)

    # ---- one tick -----------------------------------------------------------------------------
    def _accept_one(self, p: int, pose: HumanPose | None) -> bool:
        """Person p's new sample, if it can be trusted: finite, and no jump of more than
        `max_jump` unless the next `reacquire_ticks` samples confirm it (then it is the person's
        new place). Returns whether the sample was taken; a refused one is counted."""
        cfg = self.config
        hand = () if pose.right_hand is None else np.ravel(pose.right_hand).tolist()
        if (len(hand) not in (0, 3) or not (math.isfinite(pose.x) and math.isfinite(pose.y) and math.isfinite(pose.yaw))
                or not all(map(math.isfinite, hand))):
            self.refused_poses += 1
            return False
        last = self._poses[p]
        if last is not None and math.hypot(pose.x - last.x, pose.y - last.y) > cfg.max_jump:
            c = self._jumped[p]
            count = c[1] + 1 if c is not None and math.hypot(pose.x - c[0].x, pose.y - c[0].y) < 0.05 else 1
            self._jumped[p] = (pose if count == 1 else c[0], count)
            if count < cfg.reacquire_ticks:
                self.refused_poses += 1
                return False
            self.humans.reset()
        self._jumped[p] = None
        self._poses[p] = pose
        return True

    def _accept(self, poses) -> list[HumanPose | None]:
        """The poses to use this tick (the last good one of each person is held)."""
        if poses is None:
            self._since_pose += self.config.tau
            return self._poses
        poses = [poses] if isinstance(poses, HumanPose) else list(poses)
        if len(poses) != self.people:
            raise ValueError(f"{len(poses)} human poses for a controller of {self.people} people")
        fresh = [self._accept_one(p, pose) for p, pose in enumerate(poses)]
        self._since_pose = 0.0 if any(fresh) else self._since_pose + self.config.tau
        return self._poses

    def step(self, pose: HumanPose | list[HumanPose] | None) -> Tick:
        """One tick: human estimate, host, buffer, critical pair, safety filter, integration,
        replan logic. `pose`: the person's (or each person's) new pose; None means no new sample
        this tick (the last good ones are held)."""
        t0 = time.perf_counter()
        tau = self.config.tau
        t = self.k * tau
        poses = [p if p is not None else HumanPose(1e3 + 10.0 * i, 0.0, 0.0)  # not tracked yet: far away
                 for i, p in enumerate(self._accept(pose))]
        lost = self._since_pose > self.config.tracking_timeout
        if lost and not self.tracking_lost:
            self._load_stop()       # tracking lost: a bounded-jerk stop, and no host plans
            self.host_due = None
        elif self.tracking_lost and not lost:
            self.host_due = t + self.config.host_delay  # poses are back: plan the task again
        self.tracking_lost = lost
        pose = poses[0]  # the handover goes to the first person's right hand
        hand = None if pose.right_hand is None else np.asarray(pose.right_hand, dtype=float)

        # human: capsules and the velocity of their endpoints (for the prediction (4); clipped per
        # axis to the original's +-0.1 m/s with `human_velocity_clip`)
        segments, vel = self.humans(poses, tau)

        # host: the next plan when a task plan ran through and reached its goal (a plan the
        # filter changed is planned again toward the same goal), or a plan when asked for (a
        # replan request is answered after the host's delay)
        host_replan = internal_replan = False
        guarded = self.shield is not None
        if self.buffer.remaining == 0 and self.buffer.plan.goals and self.host_due is None:
            reached = np.max(np.abs(self.q - self.buffer.plan.goals[-1])) < np.radians(0.5) and at_rest(self.state, 1e-3)
            if reached or not self._plan_disturbed:
                self.task.finished_plan(self.buffer.plan)
            self.buffer.clear()
            self.host_due = t
        if self.task.follows_hand:
            v_hand = vel[2, 1].tolist()
            hand_speed = math.sqrt(v_hand[0] ** 2 + v_hand[1] ** 2 + v_hand[2] ** 2)  # |v| (m/s)
            if self.task.wants_replan(self.state, hand, hand_speed) and self.host_due is None:
                self.host_due = t + self.config.host_delay
        if self.host_due is not None and t >= self.host_due - 1e-12 and not lost and (guarded or not self.was_active):
            # (--paper: a plan that arrives while the filter is acting waits until it lets go;
            # the guard loads it at once, and its filter and shield guard it)
            self.host_due = None
            try:
                plan = self.task.plan(self.state, hand)
            except PlanningError as e:
                self.last_error = str(e)
                self.host_due = t + self.config.host_delay  # ask again
                plan = None
            if plan is not None and guarded and (self._someone_inside() or not self._plan_is_clear(plan, segments)):
                plan = None                                 # it would drive into a person: ask again
                self.plans_held += 1
                self.host_due = t + self.config.host_delay
                if self._stop_if_refused:
                    self._load_stop()
                    self._stop_if_refused = False
            if plan is not None:
                self.buffer.load(plan)
                self._stop_if_refused = False
                self._last_host_plan = self.k
                self._plan_disturbed = False
                host_replan = True
                self.host_replans += 1
        if self.buffer.remaining == 0 and not at_rest(self.state):
            # no plan left but the arm still moves (the filter changed its course): the internal
            # replan brings it to rest; zero jerk would keep its acceleration forever
            self._load_stop()
            internal_replan = True
            self.internal_replans += 1

        u_nom = self.buffer.pop()

        # safety: the critical pair at x_k, then the filter
        t1 = time.perf_counter()
        self._x_k = (self.q, self.dq, self.ddq)
        if self._compiled_tick is not None:  # the filter's step compiled: one call
            pair, out, bounds = self._compiled_tick(self.q, self.dq, self.ddq, u_nom, segments, vel)
        else:
            if self.chain is None or self.filter.reads_placements:  # (the compiled pairs need no pinocchio kinematics)
                self.robot.prepare(self.q, self.dq, self.ddq)  # placements and derivatives, once per tick
            # (the guard's critical pair is the closest person pair an arm motion can change)
            pair = self.distance.critical_pair(segments, vel, self._person_pairs if guarded else None,
                                               q=self.q if self.chain is not None else None)
            # U, for the filters that use it and the shield (the filter's own, compiled or the reference)
            bounds = self.filter.jerk_box(self.q, self.dq, self.ddq) if self.filter.needs_bounds else None
            out = self.filter.apply(FilterInput(self.q, self.dq, self.ddq, u_nom, pair, self.distance, segments, vel,
                                                bounds, self.config.activation))
        u, braked = out.u, False
        if guarded:  # the braking shield: keep u only if the arm can still stop clear of everyone
            u, braked = self.shield(self._x_k, out.u, *bounds, segments, vel, pair.distance)
        action = out.active or braked
        t2 = time.perf_counter()
        d_person = self.distance.closest_person_distance()   # of every robot x person pair at x_k (m)

        self.q, self.dq, self.ddq = self._integrate(self.q, self.dq, self.ddq, u, tau)

        if action:
            self._plan_disturbed = True
        if action and not self.was_active:
            self.triggers += 1
        if guarded:
            # the replan after `quiet_time` without a safety action (the original waits 6 safe
            # ticks of 8 ms)
            g = self.config.guard
            self.quiet = 0 if action else self.quiet + 1
            self._replan_pending |= action
            replan = self._replan_pending and self.quiet >= g.ticks(g.quiet_time, tau)
            if replan:
                self._replan_pending = False
            # (someone within d_min already: no plan from a moving arm, it comes to rest first)
            inside = self._someone_inside(None, d_person)
            rolling = action and not inside and self.k - self._last_host_plan >= g.ticks(g.replan_time, tau)
            if (replan or rolling) and self.host_due is None and not lost and not inside:
                # go on toward the goal from where the arm is: the host plans again from this
                # state at once, while the rows act every `replan_time` and once after they let
                # go; a plan the plan check refuses brings the arm to rest (no stop first). With a
                # person within d_min the replan is the stop and then the host's plan (below).
                self.host_due = t + tau
                self._stop_if_refused = True
                self._last_host_plan = self.k
                replan = False
        else:
            replan = self.was_active and not action  # --paper: on the first inactive tick
        if replan:
            self._load_stop()
            if not internal_replan:
                self.internal_replans += 1
            internal_replan = True
            self.host_due = t + tau + self.config.host_delay
        self.was_active = action
        if out.infeasible:
            self.infeasible_count += 1
        violation = self._who_moved(None, d_person, segments, vel)
        self.k += 1
        return Tick(
            k=self.k - 1, t=t, q=self.q, dq=self.dq, ddq=self.ddq, u_nominal=u_nom, u=u, pair=pair,
            d=out.d, d_dot=out.d_dot, d_ddot=out.d_ddot, phi=out.phi, active=action,
            infeasible=out.infeasible, rel_velocity=out.rel_velocity, rel_acceleration=out.rel_acceleration,
            internal_replan=internal_replan, host_replan=host_replan, tracking_lost=lost, safety_time_s=t2 - t1,
            step_time_s=time.perf_counter() - t0, human_segments=segments, d_person=d_person,
            violation=violation, braked=braked,
        )

    def _someone_inside(self, d: np.ndarray | None = None, d_person: float | None = None) -> bool:
        """Whether some person (the receiving hand of a handover aside) was within d_min of the arm
        at the last critical pair (`d`: its person distances, m, and `d_person` their least, when
        the caller has them): then no new plan moves the arm (it rests until they are out; the
        rows still act), where a plan from a moving arm or one that keeps only the closest pair's
        distance can push the arm into another part of a person it is inside of."""
        d_min = self.config.params.d_min
        handover = self.task.name == "handover"   # (the receiving hand is the goal, not a person in the way)
        if d_person is not None and not handover:
            return d_person < d_min
        if d is None:
            if self.distance._distances is None:
                return False
            d = self.distance.person_distances()
        if handover:
            return float(d[self._not_hand_pair].min()) < d_min
        return float(d.min()) < d_min

    def _plan_is_clear(self, plan: Plan, segments: np.ndarray) -> bool:
        """Whether a plan may be loaded: its path never brings the arm closer to a person (as
        they stand) than d_min + plan_margin, or than the arm is now if it is closer already."""
        need = self.config.params.d_min + self.config.guard.plan_margin
        now = float(self.distance.person_distances()[self.distance.movable_pair].min())
        goal_row = human_index(receiving_hand_id()) if self.task.name == "handover" else None
        enough = min(need, now - 1e-3)
        return self.shield.plan_clearance(self.state, plan.jerks, segments, goal_row=goal_row, enough=enough) >= enough

    def _who_moved(self, d: np.ndarray, d_person: float, segments: np.ndarray, vel: np.ndarray) -> int:
        """Below d_min, who moved into whom: ROBOT_CAUSED when the robot's point of some pair below
        d_min moves toward that person faster than ROBOT_SPEED_TOWARD (the state of the same x_k),
        else HUMAN_CAUSED. `d`: every robot x person pair's distance at x_k (m; None: the last
        critical pair's), `d_person` the least of them."""
        d_min = self.config.params.d_min
        if not d_person < d_min:
            return NO_VIOLATION
        if d is None:
            d = self.distance.person_distances()
        rows = self.distance.compiled_rows
        if self._moves_toward is not None and rows is not None:
            moved = self._moves_toward(rows, d, d_min, self._x_k[0], self._x_k[1], ROBOT_SPEED_TOWARD)
        else:
            moved = self._robot_moves_toward(d, segments, vel)
        return ROBOT_CAUSED if moved else HUMAN_CAUSED

    def _robot_moves_toward(self, d: np.ndarray, segments: np.ndarray, vel: np.ndarray) -> bool:
        """`_who_moved`'s test, the reference: whether the robot's point of some pair below d_min
        moves toward that person faster than ROBOT_SPEED_TOWARD at x_k."""
        d_min = self.config.params.d_min
        q, dq, ddq = self._x_k
        for k in np.flatnonzero(d < d_min).tolist():
            pair = self.distance.pair(k, segments, vel)
            toward = pair.agent_point - pair.robot_point
            norm = math.sqrt(float(toward @ toward))
            if norm < 1e-9:
                continue
            pk = self.robot.point_kinematics(q, dq, ddq, pair.joint_id, pair.point_in_joint)
            if float(pk.v @ toward) / norm > ROBOT_SPEED_TOWARD:
                return True
        return False
