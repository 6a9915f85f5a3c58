"""The control thread: one `Controller.step` every tau = 8 ms on absolute deadlines.

Each tick reads the latest pose of every person (the lock-protected snapshots in `People`),
steps the controller, measures its own timing, and hands a `TickRecord` on: a reference swap for the scene
thread (`latest`) and a non-blocking `sink` (the rerun publisher's queue). No I/O happens here:
no viser, no rerun, no printing, no files.

Deadlines are k * tau from the start (no drift). When the thread wakes more than a tick late
(a stalled machine), the missed deadlines are counted and skipped instead of run in a burst.

An exception inside a tick brings the arm to a jerk-bounded stop (`Controller.stop`, then a task
that never plans) and keeps the loop alive; the error is kept for the GUI and passed to the sink.
`reset` clears it, and the safety counts every TickRecord carries (`SafetyCounts`). Commands from
the GUI (`submit`: plain data, `SetSafety`, `SetTask`, `SetPaused`, `Reset`, so they can go to a
loop in another process, app.loop_process) run on this thread between two ticks, so the
controller is only ever touched by this thread, and `applied` (the settings the running
controller applies, in every TickRecord) is the only copy of the settings the other threads
read. `swap_at_rest` changes the controller while the arm moves (another number of people): the
running one brings the arm to a bounded-jerk stop, still filtering, and the new one takes over
from rest at that posture with the same task.
"""

from __future__ import annotations

import math
import queue
import threading
import time
import traceback
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from jssa.controller import HUMAN_CAUSED, ROBOT_CAUSED, Controller, Tick
from jssa.dynamics import TAU
from jssa.human import HumanPose
from jssa.safety import IndexParams
from jssa.scenario import Scenario
from jssa.tasks import HoldTask, WaypointTask, at_rest

from .inputs import HumanInput, People
from .world import PickPlace, RobotSpec, build_for_mode, give_task, mode_of, mode_settings

STOP_TIME_LIMIT = 0.5
"""At shutdown, the longest the loop keeps ticking to bring the arm to rest (s)."""

FAULT_FREEZE_AFTER = 3
"""Consecutive failing ticks after which the loop stops stepping the controller (the arm is then
frozen where it is until reset)."""

WINDOW = 250
"""Ticks in the timing window shown in the GUI (2 s)."""

SWAP_LIMIT_TICKS = 375
"""`swap_at_rest` gives up when the arm is not at rest after this many ticks (3 s)."""


@dataclass(frozen=True)
class SafetyCounts:
    """What the safety filter let happen since the session's start or its last reset: the closest
    any robot x person pair came (m, the minimum of tick.d_person), the ticks below d_min by who
    moved into whom (tick.violation), and the idle -> active switches of the filter."""

    min_distance: float = math.inf
    robot_caused: int = 0
    human_caused: int = 0
    switches: int = 0
    active: bool = False  # whether the last tick's filter changed the command

    def after(self, tick: Tick) -> "SafetyCounts":
        """The counts with one more tick."""
        return SafetyCounts(min(self.min_distance, tick.d_person),
                            self.robot_caused + int(tick.violation == ROBOT_CAUSED),
                            self.human_caused + int(tick.violation == HUMAN_CAUSED),
                            self.switches + int(tick.active and not self.active), bool(tick.active))


@dataclass(frozen=True)
class Applied:
    """The settings the session runs with, read from the running controller (its
    ControllerConfig and its task) by the control thread: the only copy of them. The GUI, the
    status panel and the recordings show this, never a copy of their own; a GUI change is a
    command to the controller, and what it applied comes back here."""

    algorithm: str
    params: IndexParams
    mode: str                  # what jssa guards: guard | single | all (app.world.GUARD_LABEL)
    task: str                  # the library's task the loop gives the controller (home | waypoints | handover)
    world: int                 # the cell's generation (app.world.World)
    waypoints_deg: tuple = ()  # the waypoint task's joint waypoints (deg), while the task is waypoints
    segment_time: float = 1.0  # s between two of them

    @classmethod
    def of(cls, controller: Controller, task: str, world: int, before: "Applied | None" = None) -> "Applied":
        """What `controller` applies, with the loop's `task` and `world`. The waypoints are its
        WaypointTask's; while another task runs in its place (a stop before a swap, a fault) the
        ones `before` had are kept."""
        cfg = controller.config
        waypoints, segment_time = (), 1.0
        t = controller.task
        if isinstance(t, WaypointTask):
            waypoints, segment_time = tuple(np.degrees(w) for w in t.waypoints), float(t.segment_time)
        elif task == "waypoints" and before is not None:
            waypoints, segment_time = before.waypoints_deg, before.segment_time
        return cls(cfg.algorithm, cfg.params, mode_of(cfg.paper, cfg.constraints), task, world,
                   waypoints if task == "waypoints" else (), segment_time)


@dataclass
class TickRecord:
    """One tick as the other threads see it. `seq` counts ticks over the whole session (the
    controller's own `tick.k` restarts at a reset); timing in seconds. `applied`: the settings
    the tick ran with."""

    seq: int
    tick: Tick
    pose: HumanPose      # the first person's
    wake: float          # time.perf_counter() when the thread woke for this tick (s)
    period: float
    lateness: float
    step: float
    overruns: int
    missed: int
    applied: Applied
    counts: SafetyCounts
    infeasible: int
    planner_error: str | None = None  # the controller's last planning problem (it keeps going)
    poses: list[HumanPose] = field(default_factory=list)  # every person's, person 1 first


@dataclass
class FaultEvent:
    """An exception inside a tick (for the publisher to log and print)."""

    seq: int
    message: str
    traceback: str


@dataclass
class LoopStats:
    """Timing over the last `WINDOW` ticks (ms) and counters since the start."""

    ticks: int
    period_mean_ms: float
    period_max_ms: float
    lateness_max_ms: float
    lateness_p99_ms: float
    step_mean_ms: float
    step_max_ms: float
    overruns: int
    missed: int
    state: str
    error: str | None


@dataclass(frozen=True)
class Recipe:
    """What a controller is built from: the cell and its people (`scenario`), the filter and
    its settings, and the guard mode (app.world.GUARD_LABEL). Plain data, so a GUI action can
    hand it to a control loop in another process."""

    scenario: Scenario
    algorithm: str
    params: IndexParams
    mode: str


@dataclass(frozen=True)
class ControllerBuilder:
    """Builds the demo's controllers (each on its own model of the arm) and gives them the
    demo's tasks: the one place both the server and a control loop in its own process get
    them from."""

    robot_spec: RobotSpec
    backend: str = "compiled"
    pick_place: PickPlace | None = None
    tracked: bool = False  # people from a tracker: no sample after its timeout, and the arm stops at once

    def build(self, recipe: Recipe) -> Controller:
        c = build_for_mode(recipe.scenario, recipe.algorithm, recipe.params, recipe.mode,
                           robot=self.robot_spec.load(), backend=self.backend)
        if self.tracked:
            # the receiver's timeout is the tracking timeout: the control loop gives the
            # controller no sample once it passed, and the controller stops the arm at once
            c.config.tracking_timeout = 0.0
        return c

    def give(self, controller: Controller, task: str) -> None:
        give_task(controller, task, self.pick_place)

    def warm_up(self, recipe: Recipe) -> None:
        """A few ticks of a throwaway controller: the first step of a process loads the compiled
        kernels (most of a second: a hundred ticks late, or a hundred cycles of a Stream Motion
        controller, which would stop the arm); done before a control loop starts. The kernels'
        own warm-up too: these three ticks need not build the guard's rows (a kernel of its own,
        90 ms from the disk cache, seconds to compile, at the first tick that does)."""
        if self.backend == "compiled":
            from jssa.compiled import warm_up

            warm_up()
        c = self.build(recipe)
        for x in (2.0, 0.6, 0.35):
            c.step([HumanPose(x, 1.5 * p, math.pi) for p in range(c.people)])


# ---- the GUI's commands: plain data, run on the control thread as cmd(loop) -------------------
@dataclass(frozen=True)
class SetSafety:
    """The filter's settings; `mode`: what jssa guards (app.world.GUARD_LABEL), None: as it is."""

    algorithm: str
    params: IndexParams
    mode: str | None = None

    def __call__(self, loop: "ControlLoop") -> None:
        loop.set_safety(self.algorithm, self.params, self.mode)


@dataclass(frozen=True)
class SetTask:
    task: str

    def __call__(self, loop: "ControlLoop") -> None:
        loop.set_task(self.task, loop.builder.give)


@dataclass(frozen=True)
class SetPaused:
    paused: bool

    def __call__(self, loop: "ControlLoop") -> None:
        loop.set_paused(self.paused)


@dataclass(frozen=True)
class Reset:
    """The arm home at rest, the counts cleared, the task given again, running."""

    def __call__(self, loop: "ControlLoop") -> None:
        loop.reset(loop.builder.give)
        loop.set_paused(False)


def _chain(source: Future, target: Future) -> None:
    """target gets source's outcome."""
    def done(f: Future) -> None:
        if f.exception() is not None:
            target.set_exception(f.exception())
        else:
            target.set_result(f.result())

    source.add_done_callback(done)


@dataclass
class _PendingSwap:
    controller: Controller
    give: Callable[[Controller, str], None]
    on_swap: Callable[["ControlLoop"], None] | None
    future: Future
    limit: int
    ticks_left: int = 0


class ControlLoop:
    """The 125 Hz control thread around one `Controller` (replaceable by `swap`)."""

    def __init__(self, controller: Controller, people: People | HumanInput, sink: Callable[[object], None] | None = None,
                 tau: float = TAU, world: int = 0, task: str = "home", builder: ControllerBuilder | None = None):
        self.controller = controller
        self.people = People([people]) if isinstance(people, HumanInput) else people
        self.builder = builder
        self.people.set_clock(self.played_time)
        self.sink = sink or (lambda item: None)
        self.tau = tau
        self.world = world
        self.task = task
        self.latest: TickRecord | None = None
        self.seq = 0
        self.overruns = 0
        self.missed = 0
        self.faults = 0
        self.error: str | None = None
        self.paused = False
        self.sim_k = 0  # ticks stepped over the session: the clock of scenario playback
        self.counts = SafetyCounts()
        self._pending: _PendingSwap | None = None
        self._consecutive_faults = 0
        self._frozen = False
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, name="jssa-control", daemon=True)
        self._period = np.full(WINDOW, np.nan)
        self._lateness = np.full(WINDOW, np.nan)
        self._step = np.full(WINDOW, np.nan)
        self._applied_key: tuple = ()
        self.applied: Applied = None  # type: ignore[assignment]  (set by the next line)
        self._refresh_applied()

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 1.0) -> bool:
        """Bring the arm to a jerk-bounded stop (at most STOP_TIME_LIMIT of ticks) and end the
        thread. Returns whether it ended within `timeout`."""
        self._stop.set()
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def submit(self, fn: Callable[["ControlLoop"], object]) -> Future:
        """Run fn(loop) on the control thread before the next tick; the future gets its result
        or its exception."""
        fut: Future = Future()
        if self._stopped.is_set() or self._stop.is_set():
            fut.set_exception(RuntimeError("the control loop is not running"))
            return fut
        self._commands.put((fn, fut))
        return fut

    # ---- commands (run on the control thread through `submit`) -------------------------------
    def set_safety(self, algorithm: str, params: IndexParams, mode: str | None = None) -> None:
        """The filter's settings; `mode`: what jssa guards (app.world.GUARD_LABEL)."""
        if mode is None:
            self.controller.set_algorithm(algorithm, params)
        else:
            paper, constraints = mode_settings(mode)
            self.controller.set_algorithm(algorithm, params, constraints, paper)

    def set_task(self, task: str, give: Callable[[Controller, str], None]) -> None:
        give(self.controller, task)
        self.task = task

    def set_paused(self, paused: bool) -> None:
        self.paused = paused

    def reset(self, give: Callable[[Controller, str], None] | None = None) -> None:
        """Arm at rest at the start posture, fault and safety counts cleared, the task given again."""
        self.controller.reset()
        if give is not None:
            give(self.controller, self.task)
        self.counts = SafetyCounts()
        self.error = None
        self._frozen = False
        self._consecutive_faults = 0

    def swap(self, controller: Controller, world: int, task: str) -> None:
        """Run another controller (a new world) from the next tick on."""
        self.controller = controller
        self.world = world
        self.task = task
        self.error = None
        self._frozen = False
        self._consecutive_faults = 0
        self._refresh_applied()

    def swap_at_rest(self, controller: Controller, give: Callable[[Controller, str], None],
                     on_swap: Callable[["ControlLoop"], None] | None = None,
                     limit_ticks: int = SWAP_LIMIT_TICKS) -> Future:
        """Any thread. Bring the arm to a bounded-jerk stop with the running controller (its
        filter still acting), then, at the first tick the arm is at rest, continue with
        `controller` reset to that posture and given the same task; `on_swap(loop)` runs on this
        thread just before. The future gets None at the swap, or RuntimeError when the arm is
        not at rest within `limit_ticks` (the running controller then gets its task back) or the
        loop is paused while the arm moves."""
        done: Future = Future()

        def begin(loop: "ControlLoop") -> None:
            if loop._pending is not None:
                raise RuntimeError("another change of the controller is under way")
            c = loop.controller
            moving = not at_rest(c.state)
            if moving and (loop.paused or loop._frozen):
                raise RuntimeError("the arm is halted while moving (paused or in fault): resume or reset first")
            loop._pending = _PendingSwap(controller, give, on_swap, done, limit_ticks, limit_ticks)
            if moving:
                c.set_task(HoldTask(c.robot, c.planner))
                c.stop()
            loop._try_swap()

        def started(f: Future) -> None:
            if f.exception() is not None and not done.done():
                done.set_exception(f.exception())

        self.submit(begin).add_done_callback(started)
        return done

    def _built(self, recipe: Recipe, then: Callable[[Controller], Future]) -> Future:
        """Build recipe's controller on a thread of its own (the ticks go on meanwhile), then
        `then(controller)`; the future gets its outcome, or the build's error."""
        done: Future = Future()

        def build() -> None:
            try:
                controller = self.builder.build(recipe)
            except Exception as e:  # noqa: BLE001 - handed to the caller; nothing changed
                done.set_exception(e)
                return
            _chain(then(controller), done)

        threading.Thread(target=build, name="jssa-build", daemon=True).start()
        return done

    def hand_over(self, recipe: Recipe, on_swap: Callable[[], None] | None = None) -> Future:
        """Any thread. The arm to a controller built from `recipe`, at its next rest
        (`swap_at_rest`); `on_swap()` runs on this thread just before the swap."""
        return self._built(recipe, lambda c: self.swap_at_rest(
            c, self.builder.give, None if on_swap is None else (lambda loop: on_swap())))

    def play(self, recipe: Recipe, world: int, on_swap: Callable[[float], None] | None = None) -> Future:
        """Any thread. Another cell from the next tick (a controller built from `recipe`, the
        cell's generation `world`, its scenario's task), running; `on_swap(t0)` runs between the
        same two ticks, t0 the simulated time (s) of the first tick of the new cell, where the
        people start to follow its paths. The future gets t0."""
        def swap_to(controller: Controller) -> Future:
            def swap(loop: "ControlLoop") -> float:
                # the swap first: with --stream-motion it refuses while the arm moves, and then nothing changed
                loop.swap(controller, world, recipe.scenario.task)
                loop.set_paused(False)
                t0 = loop.now()
                if on_swap is not None:
                    on_swap(t0)
                return t0

            return self.submit(swap)

        return self._built(recipe, swap_to)

    def _try_swap(self) -> None:
        p = self._pending
        if p is None:
            return
        c = self.controller
        if self._stop.is_set():
            self._pending = None
            p.future.set_exception(RuntimeError("the control loop is stopping"))
        elif at_rest(c.state):
            self._pending = None
            try:
                p.controller.reset(c.q.copy())
                p.give(p.controller, self.task)
                if p.on_swap is not None:
                    p.on_swap(self)
            except Exception as e:  # noqa: BLE001 - handed to the caller; the old controller goes on
                self._give_back(p)
                p.future.set_exception(e)
                return
            self.swap(p.controller, self.world, self.task)
            p.future.set_result(None)
        elif p.ticks_left <= 0:
            self._pending = None
            self._give_back(p)
            p.future.set_exception(RuntimeError(
                f"the arm did not come to rest within {p.limit * self.tau:g} s (the safe control kept "
                "moving it?); nothing changed, try again"))
        else:
            p.ticks_left -= 1

    def _give_back(self, p: _PendingSwap) -> None:
        """A swap that did not happen: the running controller gets its task back."""
        try:
            p.give(self.controller, self.task)
        except Exception as e:  # noqa: BLE001 - as a failing tick: stop the arm, keep the loop
            self._fault(e)

    def now(self) -> float:
        """Simulated time of the next tick (s), over the whole session."""
        return self.sim_k * self.tau

    def played_time(self) -> float:
        """Simulated time of the last tick stepped (s; one tau before the first): where the
        readers other than the tick see a playing person."""
        return (self.sim_k - 1) * self.tau

    def _refresh_applied(self) -> None:
        """`applied` anew when the controller, its settings, its task or the loop's task or world
        changed (the control thread; a few identity checks when nothing did)."""
        c = self.controller
        cfg = c.config
        key = (c, cfg.algorithm, cfg.params, cfg.paper, cfg.constraints, c.task, self.task, self.world)
        if len(key) == len(self._applied_key) and all(a is b for a, b in zip(key, self._applied_key)):
            return
        self._applied_key = key
        self.applied = Applied.of(c, self.task, self.world, self.applied)

    # ---- statistics (any thread) -------------------------------------------------------------
    def stats(self) -> LoopStats:
        return loop_stats(self._period.copy(), self._lateness.copy(), self._step.copy(), self.seq, self.overruns,
                          self.missed, self.state, self.error)

    @property
    def guarded(self) -> int:
        """How many people the running controller guards."""
        return self.controller.people

    @property
    def state(self) -> str:
        if self._stopped.is_set():
            return "stopped"
        if self._stop.is_set():
            return "stopping"
        if self._frozen:
            return "fault (frozen)"
        if self.error is not None:
            return "fault (stopping the arm)"
        return "paused" if self.paused else "running"

    # ---- the thread --------------------------------------------------------------------------
    def _drain_commands(self) -> None:
        while True:
            try:
                fn, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                result = fn(self)
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                self._refresh_applied()
                fut.set_exception(e)
            else:
                self._refresh_applied()  # (what the command applied is seen once its future is done)
                fut.set_result(result)

    def _fault(self, e: BaseException) -> None:
        """A tick raised: stop the arm with bounded jerk and hold; freeze after repeats."""
        self.faults += 1
        self._consecutive_faults += 1
        self.error = f"{type(e).__name__}: {e}"
        self.sink(FaultEvent(self.seq, self.error, traceback.format_exc()))
        if self._consecutive_faults >= FAULT_FREEZE_AFTER:
            self._frozen = True
            return
        try:
            c = self.controller
            if not isinstance(c.task, HoldTask):
                c.set_task(HoldTask(c.robot, c.planner))
            c.stop()
        except Exception:  # noqa: BLE001 - the stop itself failed: freeze
            self._frozen = True

    def _halted(self) -> bool:
        """Whether this tick leaves the controller alone (paused, or frozen after faults)."""
        return self.paused or self._frozen

    def _step_once(self, period: float, lateness: float, t_start: float) -> None:
        c = self.controller
        if self._halted():
            return
        try:
            poses = self.people.poses_at(self.sim_k * self.tau, c.people)
            # a tracker that lost someone: no new sample (the controller holds the last poses,
            # and with the demo's tracking_timeout of 0 stops the arm at once, bounded jerk)
            tick = c.step(None if self.people.tracking_lost(c.people) else poses)
        except Exception as e:  # noqa: BLE001 - any failure: stop the arm, keep the loop
            self._fault(e)
            return
        self.sim_k += 1
        self._consecutive_faults = 0
        step = time.perf_counter() - t_start
        i = self.seq % WINDOW
        self._period[i], self._lateness[i], self._step[i] = period, lateness, step
        self.counts = self.counts.after(tick)
        self._refresh_applied()
        rec = TickRecord(self.seq, tick, poses[0], t_start, period, lateness, step, self.overruns, self.missed,
                         self.applied, self.counts, c.infeasible_count, c.last_error, poses)
        self.seq += 1
        self.latest = rec
        self.sink(rec)

    def _begin_stop(self) -> None:
        """Shutdown: hold the task and bring the arm to rest with bounded jerk (a fault is kept)."""
        self.paused = False
        try:
            c = self.controller
            c.set_task(HoldTask(c.robot, c.planner))
            c.stop()
        except Exception as e:  # noqa: BLE001
            self._fault(e)

    def _run(self) -> None:
        tau = self.tau
        perf, sleep = time.perf_counter, time.sleep
        t0 = perf()
        k = 0
        last = t0 - tau
        stop_deadline = None
        try:
            while True:
                if self._stop.is_set() and stop_deadline is None:
                    # shutdown: the arm comes to rest with bounded jerk, then the thread ends
                    stop_deadline = perf() + STOP_TIME_LIMIT
                    self._begin_stop()
                if stop_deadline is not None and (at_rest(self.controller.state) or self._frozen
                                                  or perf() > stop_deadline):
                    return
                deadline = t0 + k * tau
                now = perf()
                if deadline > now:
                    sleep(deadline - now)
                    now = perf()
                lateness = now - deadline
                if lateness >= tau:  # woke a whole tick late or more: skip, do not burst
                    skipped = int(lateness // tau)
                    self.missed += skipped
                    k += skipped
                period = now - last
                last = now
                self._drain_commands()
                self._step_once(period, lateness, now)
                self._try_swap()
                k += 1
                if perf() > t0 + k * tau:  # this tick's work ran past the next deadline
                    self.overruns += 1
        finally:
            self._finish()

    def _finish(self) -> None:
        """The thread's end: stopped, and every pending change or command failed."""
        self._stopped.set()
        if self._pending is not None and not self._pending.future.done():
            self._pending.future.set_exception(RuntimeError("the control loop has stopped"))
        # fail the commands that will never run
        while True:
            try:
                _, fut = self._commands.get_nowait()
            except queue.Empty:
                break
            if fut.set_running_or_notify_cancel():
                fut.set_exception(RuntimeError("the control loop has stopped"))


def loop_stats(period: np.ndarray, lateness: np.ndarray, step: np.ndarray, ticks: int, overruns: int, missed: int,
               state: str, error: str | None) -> LoopStats:
    """LoopStats of a timing window (s; NaN where no tick was recorded yet)."""
    ok = np.isfinite(period)
    if not ok.any():
        nan = float("nan")
        return LoopStats(ticks, nan, nan, nan, nan, nan, nan, overruns, missed, state, error)
    return LoopStats(
        ticks=ticks,
        period_mean_ms=float(np.mean(period[ok]) * 1e3),
        period_max_ms=float(np.max(period[ok]) * 1e3),
        lateness_max_ms=float(np.max(lateness[ok]) * 1e3),
        lateness_p99_ms=float(np.percentile(lateness[ok], 99) * 1e3),
        step_mean_ms=float(np.mean(step[ok]) * 1e3),
        step_max_ms=float(np.max(step[ok]) * 1e3),
        overruns=overruns,
        missed=missed,
        state=state,
        error=error,
    )


def fmt_ms(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.2f}"
