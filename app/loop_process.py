"""The demo's control loop in a process of its own (`jssa-demo --loop process`, the default).

    server process                                    control process (spawned)
    GUI callbacks -> HumanInput --PoseBoard (shared memory, a seqlock per person)--> BoardPeople
    GUI actions ---> ProcessLoop --commands (pipe: SetSafety, hand_over, play, ...)--> ControlLoop
    scene, rerun <-- ProcessLoop <--TickRecords, faults, replies (pipe, a sender thread)-- ControlLoop

The control process runs the same `app.control.ControlLoop` as the thread does, with its own
interpreter: viser's event loop, the scene pusher and the rerun publisher no longer hold the lock
it needs when its deadline comes. Its tick reads the poses from shared memory (no message per
drag), and hands each TickRecord to a sender thread, which pickles and sends it, so the tick never
waits on the pipe. `ProcessLoop` is what the server holds instead of the loop: the same
properties (latest, applied, stats, state, alive) and commands (submit, hand_over, play), each a
Future the child's reply resolves.

Either side sees the other end: the server when the pipe closes (the status says the control
process exited, and the GUI refuses commands), the control process when the server's end closes
(the server crashed or was killed): it brings the arm to rest with bounded jerk, as at a stop,
and exits. Ctrl-C in a terminal reaches both processes; the control process ignores it, and the
server stops it as it stops the thread.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import os
import pickle
import queue
import signal
import sys
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Callable

import numpy as np

from jssa.dynamics import TAU
from jssa.human import HumanPose
from jssa.scenario import pose_at

from .control import (STOP_TIME_LIMIT, WINDOW, Applied, ControlLoop, ControllerBuilder, FaultEvent, LoopStats, Recipe,
                      TickRecord, loop_stats)
from .inputs import MAX_PEOPLE, People, scenario_track
from .stream_link import StreamControlLoop

HEARTBEAT = 0.1
"""Longest the control process stays silent (s): a loop that makes no ticks (paused, or holding
for a Stream Motion controller's status) still sends its state this often."""

SLOT = 12
"""Floats per person on the board: seq, world, t0, takeovers, x, y, yaw, has hand, hand x, y, z,
and the time of a tracked person's latest fit (time.monotonic s; -inf before the first, NaN for
a person the tracker does not drive)."""

SERVER_NICE = 5
"""How much the server process yields the CPU to its control process (nice increment): once the
control process is spawned (at the server's priority), every thread of the server, viser's and
rerun's among them and the ones it starts later, runs this much nicer, so that a busy GUI or
stream waits for the tick and not the other way round (Linux; elsewhere nothing changes)."""

START_TIMEOUT = 180.0
"""Longest the server waits for the control process to load the kernels and build its first
controller (s); a fresh kernel cache compiles for a minute or two."""


class PoseBoard:
    """Every person's pose in shared memory: each HumanInput of the server writes its own slot,
    the control process reads all of them once per tick. A slot is a seqlock: its counter is odd
    while the writer is inside, and a reader that saw it change reads again, so it never takes
    half of a pose. A slot says what the person's input holds: the snapshot (a drag's), which
    cell's scenario they follow and from when (world, t0; NaN when none), and how many times a
    client's move or a reset took over."""

    def __init__(self, raw):
        self.raw = raw  # a multiprocessing RawArray("d", people * SLOT), handed to the child at spawn
        self._a = np.frombuffer(raw, dtype=float).reshape(-1, SLOT)
        self._last: list[tuple] = [(math.nan, math.nan, 0.0, HumanPose(0.0, 0.0, 0.0), math.nan)] * len(self._a)

    @classmethod
    def create(cls, ctx, people: int = MAX_PEOPLE) -> "PoseBoard":
        """An empty board: nobody follows a path or is tracked."""
        board = cls(ctx.RawArray("d", people * SLOT))
        board._a[:, [1, 2, 11]] = math.nan
        return board

    def write(self, slot: int, pose: HumanPose, world: int | None, t0: float, took_over: bool,
              fit_time: float | None = None) -> None:
        """The server (one writer per slot: the person's HumanInput, under its lock)."""
        a = self._a[slot]
        a[0] += 1.0  # odd: being written
        a[1] = math.nan if world is None else world
        a[2] = math.nan if world is None else t0
        a[3] += float(took_over)
        a[4], a[5], a[6] = pose.x, pose.y, pose.yaw
        if pose.right_hand is None:
            a[7] = 0.0
        else:
            a[7] = 1.0
            a[8:11] = pose.right_hand
        a[11] = math.nan if fit_time is None else fit_time
        a[0] += 1.0  # even: done

    def read(self, slot: int) -> tuple[float, float, float, HumanPose]:
        """(world, t0, takeovers, snapshot) of a slot: the control process. A writer that stays
        inside for more than a millisecond (the server stopped mid-write) gets the last whole read."""
        return self.slot(slot)[:4]

    def fit_time(self, slot: int) -> float:
        """When the tracker last placed the person of `slot` (time.monotonic s; -inf: never; NaN: not tracked)."""
        return self.slot(slot)[4]

    def slot(self, slot: int) -> tuple:
        """(world, t0, takeovers, snapshot, fit_time) of a slot, read whole."""
        a = self._a[slot]
        end = None
        while True:
            s = a[0]
            if s % 2.0 == 0.0:
                v = a.copy()
                if a[0] == s:
                    break
            end = end or time.perf_counter() + 1e-3
            if time.perf_counter() > end:
                return self._last[slot]
        hand = v[8:11].copy() if v[7] else None
        got = (v[1], v[2], v[3], HumanPose(float(v[4]), float(v[5]), float(v[6]), hand), v[11])
        self._last[slot] = got
        return got


class BoardPeople:
    """The people as the control process sees them: the poses on the board, and the scenario
    paths they follow computed here at the tick's own time (as HumanInput.pose_at does in the
    server). `follow` starts the paths at a swap, before the server has written the new cell to
    the board; from then the board says who still follows (a drag or a reset stops them)."""

    def __init__(self, board: PoseBoard, tracking_timeout: float = math.inf):
        self.board = board
        self.tracking_timeout = tracking_timeout  # s without a fit of a tracked person: lost
        self._world = -1.0                 # the cell whose scenario `_tracks` are
        self._tracks: list = []
        self._bridge: list = [None] * len(board._a)  # (t0, takeovers then) until the board says it plays

    def set_clock(self, clock) -> None:
        pass  # (the tick passes its time)

    def follow(self, scenario, t0: float, world: int) -> None:
        """Everyone in `scenario` (cell generation `world`) follows its path from time t0 (s)."""
        self._world = float(world)
        self._tracks = [scenario_track(scenario, p) for p in range(scenario.people)]
        for p in range(len(self._bridge)):
            self._bridge[p] = (t0, self.board.read(p)[2]) if p < len(self._tracks) else None

    def poses_at(self, t: float, n: int) -> list[HumanPose]:
        out = []
        for p in range(n):
            world, t0, takeovers, pose, fit_time = self.board.slot(p)
            bridge = self._bridge[p]
            if not math.isnan(fit_time):  # tracked: where the tracker says (as HumanInput), never a path
                self._bridge[p] = None
            elif world == self._world and math.isfinite(t0) and p < len(self._tracks):
                self._bridge[p] = None
                pose = pose_at(*self._tracks[p], t - t0)
            elif bridge is not None and takeovers == bridge[1]:
                pose = pose_at(*self._tracks[p], t - bridge[0])
            else:
                self._bridge[p] = None
            out.append(pose)
        return out

    def tracking_lost(self, n: int) -> bool:
        """Whether the tracker has not placed one of the first n people within its timeout (as
        FrameTracker.lost, on the same clock)."""
        now = time.monotonic()
        return any(now - self.board.fit_time(p) > self.tracking_timeout for p in range(n))


@dataclass(frozen=True)
class LoopStatus:
    """What the server shows of the control process's loop, sent with every message."""

    seq: int
    sim_k: int
    paused: bool
    state: str
    error: str | None
    overruns: int
    missed: int
    applied: Applied
    guarded: int  # the people the running controller guards
    link: str | None = None            # --stream-motion: the link's status row
    reported_q: np.ndarray | None = None  # the joints the controller reported last (rad)
    q0: np.ndarray | None = None       # the joints of its first status (rad)
    running: bool = False              # the loop's thread is ticking (a Stream Motion session can end by itself)


def _status(loop: ControlLoop) -> LoopStatus:
    stream = isinstance(loop, StreamControlLoop)
    return LoopStatus(loop.seq, loop.sim_k, loop.paused, loop.state, loop.error, loop.overruns, loop.missed,
                      loop.applied, loop.guarded, loop.link_text() if stream else None,
                      loop.reported_q if stream else None, loop.q0 if stream else None, loop.alive)


def _picklable(e: BaseException) -> BaseException:
    try:
        pickle.dumps(e)
        return e
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(e).__name__}: {e}")


class _Terminated(Exception):
    """SIGTERM to the control process alone."""


def _terminated(*_) -> None:
    raise _Terminated


def _child(conn, raw, builder: ControllerBuilder, recipe: Recipe, task: str, tau: float, follow: bool,
           tracking_timeout: float, stream: tuple[str, int] | None) -> None:
    """The control process: build, warm up, tick; a command thread (this one) and a sender.
    `stream`: (HOST:PORT, lookahead) of a Stream Motion controller whose clock the loop runs on."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (Ctrl-C reaches the whole terminal group: the server decides)
    sys.setswitchinterval(0.0005)  # the control thread gets the interpreter back from the sender within 0.5 ms
    out: queue.SimpleQueue = queue.SimpleQueue()

    loop: ControlLoop | None = None

    def send() -> None:
        while True:
            try:
                item = out.get(timeout=HEARTBEAT)
            except queue.Empty:
                if loop is None:
                    continue
                item = ("status", _status(loop))
            if item is None:
                return
            if item[0] in ("tick", "fault"):  # the loop's status with it, built here, off the control thread
                item = (*item, _status(loop))
            try:
                conn.send(item)
            except (OSError, ValueError):  # the server's end is gone
                return

    sender = threading.Thread(target=send, name="jssa-send", daemon=True)
    sender.start()
    people = BoardPeople(PoseBoard(raw), tracking_timeout)
    try:
        builder.warm_up(recipe)
        if stream is None:
            loop = ControlLoop(builder.build(recipe), people, tau=tau, world=0, task=task, builder=builder)
        else:
            loop = StreamControlLoop(builder.build(recipe), people, stream[0], tau=tau, world=0, task=task,
                                     give=builder.give, lookahead=stream[1], builder=builder)
    except Exception as e:  # noqa: BLE001 - the server says why it cannot start
        out.put(("failed", _picklable(e)))
        out.put(None)
        sender.join(5.0)
        return
    if follow:
        people.follow(recipe.scenario, 0.0, 0)
    loop.sink = lambda item: out.put(("tick" if isinstance(item, TickRecord) else "fault", item))
    signal.signal(signal.SIGTERM, _terminated)  # (killed alone: stop as when the server is gone)
    out.put(("ready", _status(loop)))

    def reply(i: int):
        def done(f: Future) -> None:
            e = f.exception()
            out.put(("reply", i, None if e else f.result(), None if e is None else _picklable(e), _status(loop)))
        return done

    started = False
    timeout = STOP_TIME_LIMIT + 1.0
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError, _Terminated):  # the server is gone: the arm to rest, then end
            break
        kind = msg[0]
        if kind == "start":
            try:
                loop.start()
                started = True
                out.put(("reply", msg[1], None, None, _status(loop)))
            except Exception as e:  # noqa: BLE001 - the server says why (a controller that never answered)
                out.put(("reply", msg[1], None, _picklable(e), _status(loop)))
        elif kind == "stop":
            timeout = msg[1]
            break
        elif kind == "submit":
            loop.submit(msg[2]).add_done_callback(reply(msg[1]))
        elif kind == "hand_over":
            loop.hand_over(msg[2]).add_done_callback(reply(msg[1]))
        elif kind == "play":
            r, world = msg[2], msg[3]
            loop.play(r, world, lambda t0: people.follow(r.scenario, t0, world)).add_done_callback(reply(msg[1]))
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if started or stream is not None:  # (a Stream Motion loop that never started closes its socket)
        loop.stop(timeout)
    out.put(("stopped", _status(loop)))
    out.put(None)
    sender.join(5.0)


def yield_cpu_to(pid: int, increment: int) -> None:
    """Renice every thread of this process (Linux: a thread's priority is its own, and a new
    thread takes its creator's) to `increment` above process `pid`'s niceness, so that `pid` runs
    first when both want the CPU. Does nothing where the threads cannot be listed or reniced."""
    try:
        target = min(os.getpriority(os.PRIO_PROCESS, pid) + increment, 19)
        for tid in os.listdir("/proc/self/task"):
            try:
                os.setpriority(os.PRIO_PROCESS, int(tid), max(target, os.getpriority(os.PRIO_PROCESS, int(tid))))
            except OSError:   # (a thread that ended meanwhile)
                pass
    except (OSError, AttributeError):
        pass


class ProcessLoop:
    """The server's handle on the control loop in its own process: ControlLoop's face (what
    the GUI, the scene and the recordings read; the commands as futures), the work elsewhere.
    Spawned at once; `wait_ready` returns when the child has warmed up and built its first
    controller, `start` begins the ticks."""

    def __init__(self, builder: ControllerBuilder, recipe: Recipe, people: People, sink: Callable[[object], None],
                 task: str = "home", tau: float = TAU, follow: bool = False, tracking_timeout: float = math.inf,
                 stream: tuple[str, int] | None = None):
        ctx = multiprocessing.get_context("spawn")  # (fork would copy the server's threads' locks)
        self.tau = tau
        self.people = people
        self.sink = sink
        self.board = PoseBoard.create(ctx)
        people.attach(self.board)
        people.set_clock(self.played_time)
        self.latest: TickRecord | None = None
        self._status: LoopStatus | None = None
        self._failure: str | None = None
        self._exit: str | None = None  # why the control process is gone, when it went by itself
        self._stopping = False
        self._started = False
        self._futures: dict[int, tuple[Future, Callable | None]] = {}
        self._ids = itertools.count()
        self._send_lock = threading.Lock()
        self._ready = threading.Event()
        self._gone = threading.Event()
        self._period = np.full(WINDOW, np.nan)
        self._lateness = np.full(WINDOW, np.nan)
        self._step = np.full(WINDOW, np.nan)
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_child,
                                   args=(child, self.board.raw, builder, recipe, task, tau, follow, tracking_timeout,
                                         stream),
                                   name="jssa-control", daemon=True)
        self.process.start()
        child.close()
        yield_cpu_to(self.process.pid, SERVER_NICE)
        self._receiver = threading.Thread(target=self._receive, name="jssa-receive", daemon=True)
        self._receiver.start()

    # ---- lifecycle ---------------------------------------------------------------------------
    def wait_ready(self, timeout: float = START_TIMEOUT) -> None:
        """Until the control process is ready to tick (RuntimeError with its reason when it is
        not: it failed, exited or did not answer within `timeout`)."""
        if not self._ready.wait(timeout):
            raise RuntimeError(f"the control process did not start within {timeout:g} s")
        if isinstance(self._failure, BaseException):
            raise self._failure  # (the library's own error: a bad --stream-motion host, ...)
        if self._status is None:
            raise RuntimeError(f"the control process could not start: {self._failure or self._exit}")

    def start(self, timeout: float = 30.0) -> None:
        """The first tick (with --stream-motion: the start packet, and the controller's first
        status, or its StreamLinkError)."""
        self.wait_ready()
        self._request("start").result(timeout)
        self._started = True

    def stop(self, timeout: float | None = 1.0) -> bool:
        """Bring the arm to rest (the control process ticks at most STOP_TIME_LIMIT more; with
        --stream-motion, until rest and the stop packet) and end the process. Returns whether it
        ended in time (`timeout` plus its own exit; None: as long as it takes)."""
        self._stopping = True
        if self.process.is_alive():
            try:
                self._send(("stop", timeout))
            except (OSError, ValueError):
                pass
        self.process.join(None if timeout is None else timeout + STOP_TIME_LIMIT + 2.0)
        ended = not self.process.is_alive()
        if not ended:
            self.process.terminate()
            self.process.join(2.0)
        self._receiver.join(2.0)
        self._conn.close()
        return ended

    @property
    def alive(self) -> bool:
        """Whether the loop ticks (or, before `start`, could): its process is up and, once
        started, its thread has not ended."""
        if self._gone.is_set() or not self.process.is_alive():
            return False
        return not self._started or (self._status is not None and self._status.running)

    # ---- what the others read ----------------------------------------------------------------
    @property
    def applied(self) -> Applied:
        self.wait_ready()
        return self._status.applied

    @property
    def paused(self) -> bool:
        return self._status is not None and self._status.paused

    @property
    def error(self) -> str | None:
        """The last tick's fault (the process's own end is in `state`)."""
        return self._status.error if self._status else None

    @property
    def state(self) -> str:
        if self._exit is not None:
            return f"stopped: {self._exit}"
        if self._gone.is_set():
            return "stopped"
        return self._status.state if self._status else "starting"

    @property
    def reported_q(self) -> np.ndarray | None:
        """--stream-motion: the joints the controller reported last (rad)."""
        return self._status.reported_q if self._status else None

    @property
    def q0(self) -> np.ndarray | None:
        """--stream-motion: the joints of the controller's first status (rad)."""
        return self._status.q0 if self._status else None

    def link_text(self) -> str:
        """--stream-motion: the link row of the status panel."""
        return (self._status.link if self._status else None) or "-"

    @property
    def guarded(self) -> int:
        """How many people the running controller guards."""
        return self._status.guarded if self._status else 0

    @property
    def seq(self) -> int:
        return self._status.seq if self._status else 0

    def played_time(self) -> float:
        """Simulated time of the last tick stepped (s): where the server's readers see a playing person."""
        return ((self._status.sim_k if self._status else 0) - 1) * self.tau

    def stats(self) -> LoopStats:
        st = self._status
        return loop_stats(self._period.copy(), self._lateness.copy(), self._step.copy(), self.seq,
                          st.overruns if st else 0, st.missed if st else 0, self.state, self.error)

    # ---- commands (any thread; futures) ------------------------------------------------------
    def submit(self, command: Callable[[ControlLoop], object]) -> Future:
        """Run a command (app.control: SetSafety, SetTask, SetPaused, Reset) on the control
        thread before its next tick."""
        return self._request("submit", command)

    def hand_over(self, recipe: Recipe, on_swap: Callable[[], None] | None = None) -> Future:
        """ControlLoop.hand_over in the control process; `on_swap()` runs here once it swapped."""
        return self._request("hand_over", recipe, then=None if on_swap is None else (lambda _: on_swap()))

    def play(self, recipe: Recipe, world: int, on_swap: Callable[[float], None] | None = None) -> Future:
        """ControlLoop.play in the control process (its people follow the paths from the first
        tick of the new cell); `on_swap(t0)` runs here once it swapped. The future gets t0."""
        def then(t0: float) -> float:
            if on_swap is not None:
                on_swap(t0)
            return t0
        return self._request("play", recipe, world, then=then)

    def _request(self, kind: str, *args, then: Callable | None = None) -> Future:
        fut: Future = Future()
        if not self.process.is_alive() or self._gone.is_set() or self._stopping:
            fut.set_exception(RuntimeError("the control loop is not running"))
            return fut
        i = next(self._ids)
        self._futures[i] = (fut, then)
        try:
            self._send((kind, i, *args))
        except (OSError, ValueError) as e:
            self._futures.pop(i, None)
            fut.set_exception(RuntimeError(f"the control process is gone ({e})"))
        return fut

    def _send(self, msg: tuple) -> None:
        with self._send_lock:
            self._conn.send(msg)

    # ---- the receiver thread -----------------------------------------------------------------
    def _receive(self) -> None:
        try:
            while True:
                try:
                    msg = self._conn.recv()
                except (EOFError, OSError):
                    return
                kind = msg[0]
                if kind == "tick":
                    rec: TickRecord = msg[1]
                    self._status = msg[2]
                    i = rec.seq % WINDOW
                    self._period[i], self._lateness[i], self._step[i] = rec.period, rec.lateness, rec.step
                    self.latest = rec
                    self.sink(rec)
                elif kind == "fault":
                    self._status = msg[2]
                    self.sink(msg[1])
                elif kind == "reply":
                    _, i, value, error, self._status = msg
                    self._resolve(i, value, error)
                elif kind in ("ready", "stopped", "status"):
                    self._status = msg[1]
                    self._ready.set()
                elif kind == "failed":
                    self._failure = msg[1]
                    self._ready.set()
        finally:
            self._ended()

    def _resolve(self, i: int, value, error: BaseException | None) -> None:
        fut, then = self._futures.pop(i, (None, None))
        if fut is None:
            return
        if error is not None:
            fut.set_exception(error)
            return
        try:
            fut.set_result(value if then is None else then(value))
        except Exception as e:  # noqa: BLE001 - handed to the caller
            fut.set_exception(e)

    def _ended(self) -> None:
        """The pipe closed: the control process ended (asked to, or by itself)."""
        self.process.join(1.0)
        if not self._stopping:
            code = self.process.exitcode
            self._exit = (f"the control process exited (code {code})" if code is not None
                          else "the control process stopped answering")
            self.sink(FaultEvent(self.seq, self._exit, ""))
        self._gone.set()
        self._ready.set()
        for fut, _ in list(self._futures.values()):
            if not fut.done():
                fut.set_exception(RuntimeError("the control loop has stopped"))
        self._futures.clear()
