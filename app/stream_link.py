"""`jssa-demo --stream-motion HOST:PORT`: the control loop on the clock of a FANUC Stream Motion
controller (or `jssa-fanuc-sim`).

`StreamControlLoop` is the demo's `ControlLoop` with another clock: instead of sleeping to
absolute 8 ms deadlines it is driven by `jssa.stream_client.StreamLoop` (the same client as the
headless `jssa run --stream-motion`): each status packet of the controller is one tick, and each
tick answers with the joints the Controller (JPC + the guard) integrated, with that status's seq.
The tick itself is the demo's: GUI commands between ticks, the people's latest poses (a tracker's
lost tracking gives no sample), the TickRecord for the scene and rerun. The Controller steps from
its own integrated state, seeded from the first status's joints (why: `jssa/stream_client.py`);
the scene draws the joints the controller reports (`reported_q`).

What changes because the arm is real:
- Pause: the arm is brought to rest with bounded jerk (the filter still acting), then held there
  (every status answered with the rest posture); Resume gives the task again.
- Reset and playing another scenario only at rest, at the posture the arm is in (a jump to the
  start posture would be an alarm, or a blow).
- A controller that froze after repeated faults while the arm moved sends no command: the
  controller holds the last velocity, then stops hard (FANUC's rule for a missed command).
- No status for `hold_cycles` cycles: the loop holds (the controller is not stepped) and the
  status panel says so; after `give_up_s` the session is over (link lost), the page stays up.
- Stop (Ctrl-C, SIGTERM, the end of the session): a bounded-jerk stop of at most `rest_s` s of the
  controller's clock, then the stop packet.
"""

from __future__ import annotations

import math
import time

import numpy as np

from jssa import stream_motion as sm
from jssa.controller import Controller
from jssa.dynamics import TAU
from jssa.stream_client import NO_COMMAND, StreamClient, StreamLinkError, StreamLoop
from jssa.tasks import HoldTask, at_rest

from .control import ControlLoop, SafetyCounts
from .inputs import HumanInput, People

LOOKAHEAD = 2
"""Ticks the demo's controller computes ahead of the last status: a late tick now and then is
absorbed; a tracker's pose reaches the arm up to this many cycles later (16 ms)."""

REST_S = 2.0
"""At shutdown, the longest the loop keeps ticking (the controller's clock) to bring the arm to
rest before the stop packet (s)."""

__all__ = ["StreamControlLoop", "StreamLinkError", "LOOKAHEAD", "REST_S"]


class StreamControlLoop(ControlLoop):
    """The control loop on a Stream Motion controller's clock. `start()` sends the start packet
    and waits for the first status (StreamLinkError when none comes)."""

    def __init__(self, controller: Controller, people: People | HumanInput, address: str, sink=None,
                 tau: float = TAU, world: int = 0, task: str = "home", give=None, lookahead: int = LOOKAHEAD,
                 hold_cycles: int = 25, give_up_s: float = 5.0, start_timeout: float = 5.0, rest_s: float = REST_S,
                 builder=None):
        super().__init__(controller, people, sink, tau, world, task, builder)
        self.address = address
        self.host, self.port = sm.parse_address(address)   # ValueError
        self.client = StreamClient(self.host, self.port)    # StreamLinkError: the host does not resolve
        self.link = StreamLoop(controller, self.client, tau, hold_cycles, give_up_s, start_timeout, lookahead)
        self.give = give
        self.rest_s = rest_s
        self._stop_left: int | None = None
        self._pause_task = False   # the pause replaced the task: give it back on resume
        self._last = math.nan

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        try:
            q0 = self.link.open()
        except StreamLinkError:
            self.client.close()
            raise
        self.controller.reset(q0)
        self._thread.start()

    def stop(self, timeout: float | None = None) -> bool:
        """Bring the arm to rest (at most rest_s of ticks), then the stop packet; at once when
        the link is holding or the thread never ran."""
        self._stop.set()
        if self._thread.ident is None:
            self.client.close()
            return True
        if self.link.holding:
            self.link.abort()
        self._thread.join(self.rest_s + 3.0 if timeout is None else timeout)
        if self._thread.is_alive():
            self.link.abort()
            self._thread.join(1.0)
        self.client.stop()  # (sent already unless the thread is stuck)
        return not self._thread.is_alive()

    def _run(self) -> None:
        try:
            self.link.drive(self._compute)
        except Exception as e:  # noqa: BLE001 - reported in the status panel
            self.error = f"{type(e).__name__}: {e}"
        finally:
            self._finish()
            self.client.close()

    def _compute(self):
        """One tick on the controller's clock: the joints to command, None at the end, or
        NO_COMMAND."""
        if self._stop.is_set():
            if self._stop_left is None:  # shutdown: a bounded-jerk stop, then the stop packet
                self._stop_left = int(round(self.rest_s / self.tau))
                self._begin_stop()
            if at_rest(self.controller.state) or self._frozen or self._stop_left <= 0:
                return None
            self._stop_left -= 1
        now = time.perf_counter()
        period = now - self._last
        self._last = now
        self._drain_commands()
        self._step_once(period, math.nan, now)  # (lateness: no deadline of its own; the link counts late ticks)
        self._try_swap()
        c = self.controller
        if self._frozen and not at_rest(c.state):
            return NO_COMMAND
        return c.q

    # ---- what differs for a real arm (these run on the control thread) ------------------------
    def _halted(self) -> bool:
        # paused: stepped until the arm is at rest (its stop was loaded by set_paused)
        return self._frozen or (self.paused and at_rest(self.controller.state))

    def set_paused(self, paused: bool) -> None:
        if paused == self.paused:
            return
        c = self.controller
        if paused and not at_rest(c.state):
            c.set_task(HoldTask(c.robot, c.planner))
            c.stop()
            self._pause_task = True
        elif not paused and self._pause_task:
            self._pause_task = False
            if self.give is not None:
                self.give(c, self.task)
        self.paused = paused

    def reset(self, give=None) -> None:
        """At rest only: the counts cleared and the task given again, at the posture the arm is in."""
        c = self.controller
        if not at_rest(c.state):
            raise RuntimeError("with --stream-motion the arm is reset only at rest (pause first): "
                               "a reset while it moves would be a jump")
        c.reset(c.q.copy())
        if give is not None:
            give(c, self.task)
        self.counts = SafetyCounts()
        self.error = None
        self._frozen = False
        self._consecutive_faults = 0

    def swap(self, controller: Controller, world: int, task: str) -> None:
        """Another controller from the next tick, taking over at rest where the arm is."""
        old = self.controller
        if not at_rest(old.state):
            raise RuntimeError("with --stream-motion another cell takes over only at rest (pause first)")
        if not np.array_equal(controller.q, old.q) or not at_rest(controller.state):
            controller.reset(old.q.copy())
        self.link.ctrl = controller
        super().swap(controller, world, task)

    # ---- what the GUI shows (any thread) -----------------------------------------------------
    @property
    def q0(self) -> np.ndarray | None:
        """The joints of the controller's first status (rad), once started."""
        return self.link.q0

    @property
    def reported_q(self) -> np.ndarray | None:
        """The joints the controller reported last (rad, URDF convention)."""
        return self.link.reported_q

    @property
    def state(self) -> str:
        link = self.link
        if link.ended == "link lost":
            return "link lost: no status from the controller (the session is over; restart jssa-demo)"
        if link.ended == "motion dropped":
            return "stopped by the controller: motion no longer possible (an alarm or a hard stop)"
        if link.holding and link.last_status_at is not None:
            return f"holding: no status from the controller for {time.monotonic() - link.last_status_at:.1f} s"
        return super().state

    def link_text(self) -> str:
        """The link row of the status panel."""
        d = self.link.stats
        text = (f"{self.host}:{self.port}: {d.cycles} cycles, {d.missed} missed, {d.seq_errors} seq errors, "
                f"{d.lost_statuses} statuses lost, {d.late} late, {d.holds} holds, {d.reanchors} re-anchored, "
                f"tracking error max {d.max_tracking_error_deg:.4f} deg")
        if d.withheld:
            text += f", {d.withheld} withheld"
        if d.motion_dropped:
            text += ", motion dropped by the controller"
        if self.link.holding:
            text += ", HOLDING"
        elif self.link.ended:
            text += f", ended: {self.link.ended}"
        return text
