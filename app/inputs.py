"""The human as the clients steer it: a lock-protected snapshot that the GUI callbacks write and
the control thread reads once per tick, and the checks every client message goes through before
it may change that snapshot.

Bad input from a client is clamped or refused here, counted by reason, and never reaches the
controller: positions or rotations that are not finite numbers, a jump of more than `MAX_JUMP`
(the body; the controller's limit) or `MAX_HAND_JUMP` (the hand) in one message, malformed
vectors, a body off the floor area, tilted or lifted off the floor, a hand out of reach of the
shoulder or under the floor.

Only the GUI callbacks and the server write the snapshot; the control thread's `pose_at` and the
other readers compute the pose (a scenario's path at a time, a tracker's latest fit) and write
nothing.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np

from jssa.controller import ControllerConfig
from jssa.human import RIGHT_ARM, HumanPose, HumanShape, body_rotation, clamp_hand, shoulder_world
from jssa.scenario import Scenario, pose_at

MAX_PEOPLE = 2
"""The most people the demo shows and guards at once."""

MAX_JUMP = ControllerConfig.max_jump
"""Largest move of the body (x, y) in one client message (m); a drag moves far less. The
controller's own pose gate (`ControllerConfig.max_jump`, the one source of the limit): a message
that moves further is refused here at once, with the gizmo put back, and anything taken here the
controller takes at once too, so the scene never shows a pose the controller holds back."""

MAX_HAND_JUMP = 1.0
"""Largest move of the hand in one client message (m). The controller does not gate the hand
(it only refuses a non-finite one); the reach clamp bounds it to the shoulder's reach, and this
refuses a message that throws it across. (At MAX_JUMP, a hand held out could not be moved under
the floor, and that check would never run.)"""

FLOOR_LIMIT = 4.0
"""The body stays within |x|, |y| <= FLOOR_LIMIT (m), the floor grid of the scene."""

DEFAULT_HAND_LOCAL = np.array([0.30, -0.20, 1.00])
"""Where the right hand goes, in the body frame (m), when the handover task needs one and no
client has placed it yet: held out in front at waist height (as in the handover scenario)."""

# reasons, as shown in the status panel
NOT_FINITE = "not finite"
MALFORMED = "malformed"
JUMP = "jump"
OFF_AREA = "off the floor area"
OFF_FLOOR = "off the floor"
TILTED = "tilted"
OUT_OF_REACH = "hand out of reach"
UNDER_FLOOR = "hand under the floor"
TRACKED = "driven by the tracker"


@dataclass(frozen=True)
class Verdict:
    """What became of one client message. `accepted`: the snapshot changed; `corrected`: the
    accepted value differs from the message (clamped or projected), or the message was refused,
    so the client's gizmo must be put back where the snapshot is; `reasons`: why."""

    accepted: bool
    corrected: bool
    reasons: tuple[str, ...] = ()


def yaw_of(wxyz) -> tuple[float, float]:
    """Heading about +z of a unit quaternion (w, x, y, z), and the tilt (rad) it also carried:
    the angle between the rotated +z axis and +z."""
    w, x, y, z = (float(v) for v in wxyz)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    zz = 1.0 - 2.0 * (x * x + y * y)  # z component of the rotated z axis
    return yaw, math.acos(max(-1.0, min(1.0, zz)))


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


def scenario_track(scenario: Scenario, person: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Person `person`'s path (and right hand's) in `scenario`: what they follow while it plays."""
    return (scenario.path, scenario.right_hand) if person == 0 else scenario.others[person - 1]


class HumanInput:
    """The human's pose, shared by the GUI callbacks (writers) and the control thread (reader).

    The pose is the body (x, y, yaw) on the floor and, optionally, the right hand, kept in the
    body frame so the hand walks with the body. While a scenario plays, the pose is the
    scenario's path at a simulated time: the control thread's for its tick (`pose_at`), `clock()`
    for the other readers (the time of the loop's last tick: `People.set_clock`); a drag takes
    over where the path has the person then.
    """

    def __init__(self, shape: HumanShape, start: HumanPose):
        self.shape = shape
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self._revision = 0  # grows whenever the server itself moved the human (reset, playback)
        self.clock = lambda: self._scenario_t0  # (s) the simulated time the readers see a playing person at
        self._start = start
        self._set(start)
        self._scenario: tuple[np.ndarray, np.ndarray | None] | None = None  # (path, hand) being played
        self._scenario_t0 = 0.0
        self._tracker = None  # a jssa.human_frame.FrameTracker that drives this person, and its id
        self._track_id = 0
        self._world = 0       # the cell's generation whose scenario plays
        self._board = None    # a control loop in another process reads the pose here (app.loop_process.PoseBoard)
        self._slot = 0

    def attach(self, board, slot: int) -> None:
        """Write the pose to slot `slot` of `board` from now on, whenever it changes."""
        with self._lock:
            self._board, self._slot = board, slot
            self._publish()

    def _publish(self, took_over: bool = False) -> None:
        """The snapshot, and what plays, to the board (call with the lock held); `took_over`:
        a client's move or a reset replaced what played."""
        if self._board is None:
            return
        fit_time = None  # (s, the tracker's clock: time.monotonic) when the person is tracked
        pose = self._pose
        if self._tracker is not None:
            fit = self._tracker.latest(self._track_id)
            fit_time = -math.inf if fit is None else fit.time
            pose = pose if fit is None else fit.pose
        self._board.write(self._slot, pose, self._world if self._scenario is not None else None,
                          self._scenario_t0, took_over, fit_time)

    def track(self, tracker, person_id: int) -> None:
        """From now on the person is where `tracker`'s latest fit of `person_id` says (the
        scenario and the gizmos no longer move them); until its first fit, where they stand."""
        with self._lock:
            self._tracker, self._track_id = tracker, person_id
            self._scenario = None
            self._publish()

    def publish_fit(self) -> None:
        """A tracked person's latest fit to the board (the tracker's thread, after each frame it took)."""
        with self._lock:
            if self._tracker is not None:
                self._publish()

    @property
    def tracked(self) -> bool:
        return self._tracker is not None

    @property
    def tracking_lost(self) -> bool:
        """A tracked person the tracker has not placed within its timeout (or not yet)."""
        return self._tracker is not None and self._tracker.lost(self._track_id)

    @property
    def revision(self):
        """Changes whenever the server itself moved the human (reset, playback start) and, while
        a scenario plays, with the time it is seen at: the scene then moves the body gizmo."""
        with self._lock:
            return self._revision if self._scenario is None else (self._revision, self.clock())

    # ---- helpers (call with the lock held) ---------------------------------------------------
    def _current(self, t: float | None = None) -> HumanPose:
        """The pose at simulated time t (None: `clock()`): the tracker's latest fit of a tracked
        person (until the first, the snapshot), a playing person's path, else the snapshot.
        Writes nothing."""
        if self._tracker is not None:
            fit = self._tracker.latest(self._track_id)
            return self._pose if fit is None else fit.pose
        if self._scenario is not None:
            return pose_at(*self._scenario, (self.clock() if t is None else t) - self._scenario_t0)
        return self._pose

    def _take_over(self) -> None:
        """A drag takes a playing person over: the snapshot where the path has them now, and
        the playback stopped."""
        if self._scenario is None:
            return
        p = self._current()
        self._x, self._y, self._yaw = p.x, p.y, p.yaw
        if p.right_hand is not None:
            self._hand_local = body_rotation(p.yaw).T @ (p.right_hand - self._origin())
        self._pose = p
        self._scenario = None

    def _set(self, pose: HumanPose) -> None:
        self._x, self._y, self._yaw = float(pose.x), float(pose.y), float(pose.yaw)
        if pose.right_hand is None:
            self._hand_local = None
        else:
            self._hand_local = body_rotation(self._yaw).T @ (np.asarray(pose.right_hand, float) - self._origin())
        self._rebuild()

    def _origin(self) -> np.ndarray:
        return np.array([self._x, self._y, 0.0])

    def _rebuild(self) -> None:
        hand = None
        if self._hand_local is not None:
            hand = body_rotation(self._yaw) @ self._hand_local + self._origin()
        self._pose = HumanPose(self._x, self._y, self._yaw, hand)

    def _hand_world(self, pose: HumanPose) -> np.ndarray:
        """Where the hand of `pose` is: the given one, or the end of the hanging arm."""
        if pose.right_hand is not None:
            return pose.right_hand
        return body_rotation(pose.yaw) @ self.shape.segments[RIGHT_ARM, 1] + np.array([pose.x, pose.y, 0.0])

    # ---- the control thread ------------------------------------------------------------------
    def pose_at(self, t: float) -> HumanPose:
        """The pose for the tick at simulated time t (s); reads only. Cheap: no allocation
        unless a scenario is playing."""
        with self._lock:
            return self._current(t)

    # ---- readers -----------------------------------------------------------------------------
    def pose(self) -> HumanPose:
        with self._lock:
            return self._current()

    def hand_position(self) -> np.ndarray:
        """World position of the hand gizmo: the hand, or the end of the hanging arm (m)."""
        with self._lock:
            return self._hand_world(self._current()).copy()

    @property
    def playing(self) -> bool:
        return self._scenario is not None

    def refused(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def count_summary(self) -> str:
        with self._lock:
            return ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())) or "none"

    # ---- the server --------------------------------------------------------------------------
    def reset(self, start: HumanPose | None = None) -> None:
        """Back to the start pose (or a new one), hand released, playback stopped."""
        with self._lock:
            if start is not None:
                self._start = start
            self._scenario = None
            self._set(self._start)
            self._revision += 1
            self._publish(took_over=True)

    def play(self, scenario: Scenario, t0: float, person: int = 0, world: int = 0) -> None:
        """Follow person `person`'s path of the scenario (the cell of generation `world`) from
        simulated time t0 (s) until a drag takes over; its start becomes this person's start."""
        track = scenario_track(scenario, person)
        with self._lock:
            self._scenario = None if self._tracker is not None else track
            self._scenario_t0 = t0
            self._world = world
            self._start = pose_at(*track, 0.0)
            self._set(self._start)
            self._revision += 1
            self._publish()

    def ensure_hand(self) -> None:
        """Give the human a hand position (held out in front) if none was set."""
        with self._lock:
            if self._hand_local is None:
                self._hand_local = DEFAULT_HAND_LOCAL.copy()
                self._rebuild()
                self._revision += 1
                self._publish()

    # ---- client messages ---------------------------------------------------------------------
    def move_body(self, position, wxyz) -> Verdict:
        """A client dragged the body gizmo to `position` (m) with rotation `wxyz`: x, y and the
        heading are taken, projected to the floor; refused when not finite or a jump (or the
        person is tracked)."""
        if self._tracker is not None:
            return self._refuse(TRACKED)
        try:
            p = np.array(position, dtype=float).reshape(3)
            q = np.array(wxyz, dtype=float).reshape(4)
        except (TypeError, ValueError):
            return self._refuse(MALFORMED)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            return self._refuse(NOT_FINITE)
        n = float(np.linalg.norm(q))
        if n < 1e-9:
            return self._refuse(NOT_FINITE)
        reasons = []
        yaw, tilt = yaw_of(q / n)
        if tilt > 1e-3:
            reasons.append(TILTED)
        if abs(p[2]) > 1e-3:
            reasons.append(OFF_FLOOR)
        x, y = float(p[0]), float(p[1])
        cx, cy = min(max(x, -FLOOR_LIMIT), FLOOR_LIMIT), min(max(y, -FLOOR_LIMIT), FLOOR_LIMIT)
        if (cx, cy) != (x, y):
            reasons.append(OFF_AREA)
        with self._lock:
            now = self._current()
            if math.hypot(cx - now.x, cy - now.y) > MAX_JUMP:
                self.counts[JUMP] += 1
                return Verdict(False, True, (JUMP,))
            for r in reasons:
                self.counts[r] += 1
            self._take_over()
            self._x, self._y, self._yaw = cx, cy, yaw
            self._rebuild()
            self._publish(took_over=True)
        return Verdict(True, bool(reasons), tuple(reasons))

    def move_hand(self, position) -> Verdict:
        """A client dragged the hand gizmo to `position` (m): kept within reach of the shoulder
        and above the floor (jssa.human.clamp_hand); refused when not finite or a jump (or the
        person is tracked)."""
        if self._tracker is not None:
            return self._refuse(TRACKED)
        try:
            p = np.array(position, dtype=float).reshape(3)
        except (TypeError, ValueError):
            return self._refuse(MALFORMED)
        if not np.all(np.isfinite(p)):
            return self._refuse(NOT_FINITE)
        with self._lock:
            if float(np.linalg.norm(p - self._hand_world(self._current()))) > MAX_HAND_JUMP:
                self.counts[JUMP] += 1
                return Verdict(False, True, (JUMP,))
            self._take_over()
            clamped = clamp_hand(self._pose, self.shape, p)
            reasons = []
            if clamped[2] > p[2] + 1e-9 and p[2] < self.shape.radii[RIGHT_ARM]:
                reasons.append(UNDER_FLOOR)
            reach = float(np.linalg.norm(p - shoulder_world(self._pose, self.shape)))
            if reach > self.shape.reach + 1e-9:
                reasons.append(OUT_OF_REACH)
            for r in reasons:
                self.counts[r] += 1
            self._hand_local = body_rotation(self._yaw).T @ (clamped - self._origin())
            self._rebuild()
            self._publish(took_over=True)
        return Verdict(True, bool(reasons), tuple(reasons))

    def _refuse(self, reason: str) -> Verdict:
        with self._lock:
            self.counts[reason] += 1
        return Verdict(False, True, (reason,))


class People:
    """Everyone the clients steer, one `HumanInput` each, person 1 first. The list is replaced,
    never changed in place, so the control thread reads a consistent one without a lock."""

    def __init__(self, inputs: list[HumanInput]):
        if not inputs:
            raise ValueError("at least one person")
        self._inputs = list(inputs)
        self._clock = None
        self._board = None

    def attach(self, board) -> None:
        """Everyone's pose to `board` (person i to slot i), the people added later's too."""
        self._board = board
        for i, h in enumerate(self._inputs):
            h.attach(board, i)

    def set_clock(self, clock) -> None:
        """The simulated time (s) everyone's readers see a playing person at, now and for the
        people added later (the control loop's last tick: `ControlLoop.played_time`)."""
        self._clock = clock
        for h in self._inputs:
            h.clock = clock

    def __len__(self) -> int:
        return len(self._inputs)

    def __getitem__(self, i: int) -> HumanInput:
        return self._inputs[i]

    def __iter__(self):
        return iter(list(self._inputs))

    def poses_at(self, t: float, n: int) -> list[HumanPose]:
        """The first n people's poses for the tick at simulated time t (s) (the control thread)."""
        return [h.pose_at(t) for h in self._inputs[:n]]

    def poses(self) -> list[HumanPose]:
        return [h.pose() for h in self._inputs]

    def tracking_lost(self, n: int) -> bool:
        """Whether the tracker has lost any of the first n people it drives."""
        return any(h.tracking_lost for h in self._inputs[:n])

    def add(self, human: HumanInput) -> None:
        if self._clock is not None:
            human.clock = self._clock
        if self._board is not None:
            human.attach(self._board, len(self._inputs))
        self._inputs = self._inputs + [human]

    def truncate(self, n: int) -> None:
        """Keep the first n people (n >= 1)."""
        self._inputs = self._inputs[:max(1, n)]

    def refused(self) -> int:
        return sum(h.refused() for h in self._inputs)

    def count_summary(self) -> str:
        """Refused or clamped input by reason: person 1's, then the others' (named)."""
        parts = [self._inputs[0].count_summary()]
        parts += [f"person {i + 1}: {h.count_summary()}" for i, h in enumerate(self._inputs[1:], 1)
                  if h.refused()]
        return "; ".join(parts)
