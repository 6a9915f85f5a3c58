"""The human as the clients steer it: a lock-protected snapshot that the GUI callbacks write and
the control thread reads once per tick, and the checks every client message goes through before
it may change that snapshot.

Bad input from a client is clamped or refused here, counted by reason, and never reaches the
controller: positions or rotations that are not finite numbers, a jump of more than `MAX_JUMP`
in one message, malformed vectors, a body off the floor area, tilted or lifted off the floor, a
hand out of reach of the shoulder or under the floor.
"""

from __future__ import annotations

import math
import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np

from jssa.human import RIGHT_ARM, HumanPose, HumanShape, body_rotation, clamp_hand, shoulder_world
from jssa.scenario import Scenario, pose_at

MAX_PEOPLE = 2
"""The most people the demo shows and guards at once."""

MAX_JUMP = 1.0
"""Largest move of the body or of the hand in one client message (m); a drag moves far less."""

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


class HumanInput:
    """The human's pose, shared by the GUI callbacks (writers) and the control thread (reader).

    The pose is the body (x, y, yaw) on the floor and, optionally, the right hand, kept in the
    body frame so the hand walks with the body. While a scenario plays, the control thread reads
    the pose from the scenario's path at its own simulated time; any drag takes over.
    """

    def __init__(self, shape: HumanShape, start: HumanPose):
        self.shape = shape
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.revision = 0  # grows whenever the server itself moved the human (reset, playback)
        self._start = start
        self._set(start)
        self._scenario: tuple[np.ndarray, np.ndarray | None] | None = None  # (path, hand) being played
        self._scenario_t0 = 0.0

    # ---- helpers (call with the lock held) ---------------------------------------------------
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

    def _hand_world(self) -> np.ndarray:
        """Where the hand is now: the given one, or the end of the hanging arm."""
        if self._pose.right_hand is not None:
            return self._pose.right_hand
        return body_rotation(self._yaw) @ self.shape.segments[RIGHT_ARM, 1] + self._origin()

    # ---- the control thread ------------------------------------------------------------------
    def pose_at(self, t: float) -> HumanPose:
        """The pose for the tick at simulated time t (s). Cheap: no allocation unless a scenario
        is playing."""
        with self._lock:
            if self._scenario is not None:
                p = pose_at(*self._scenario, t - self._scenario_t0)
                self._x, self._y, self._yaw = p.x, p.y, p.yaw
                if p.right_hand is not None:
                    self._hand_local = body_rotation(p.yaw).T @ (p.right_hand - self._origin())
                self._pose = p
                self.revision += 1
            return self._pose

    # ---- readers -----------------------------------------------------------------------------
    def pose(self) -> HumanPose:
        with self._lock:
            return self._pose

    def hand_position(self) -> np.ndarray:
        """World position of the hand gizmo: the hand, or the end of the hanging arm (m)."""
        with self._lock:
            return self._hand_world().copy()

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
            self.revision += 1

    def play(self, scenario: Scenario, t0: float, person: int = 0) -> None:
        """Follow person `person`'s path of the scenario from simulated time t0 (s) until a drag
        takes over; its start becomes this person's start."""
        track = (scenario.path, scenario.right_hand) if person == 0 else scenario.others[person - 1]
        with self._lock:
            self._scenario = track
            self._scenario_t0 = t0
            self._start = pose_at(*track, 0.0)
            self._set(self._start)
            self.revision += 1

    def ensure_hand(self) -> None:
        """Give the human a hand position (held out in front) if none was set."""
        with self._lock:
            if self._hand_local is None:
                self._hand_local = DEFAULT_HAND_LOCAL.copy()
                self._rebuild()
                self.revision += 1

    # ---- client messages ---------------------------------------------------------------------
    def move_body(self, position, wxyz) -> Verdict:
        """A client dragged the body gizmo to `position` (m) with rotation `wxyz`: x, y and the
        heading are taken, projected to the floor; refused when not finite or a jump."""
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
            if math.hypot(cx - self._x, cy - self._y) > MAX_JUMP:
                self.counts[JUMP] += 1
                return Verdict(False, True, (JUMP,))
            for r in reasons:
                self.counts[r] += 1
            self._scenario = None
            self._x, self._y, self._yaw = cx, cy, yaw
            self._rebuild()
        return Verdict(True, bool(reasons), tuple(reasons))

    def move_hand(self, position) -> Verdict:
        """A client dragged the hand gizmo to `position` (m): kept within reach of the shoulder
        and above the floor (jssa.human.clamp_hand); refused when not finite or a jump."""
        try:
            p = np.array(position, dtype=float).reshape(3)
        except (TypeError, ValueError):
            return self._refuse(MALFORMED)
        if not np.all(np.isfinite(p)):
            return self._refuse(NOT_FINITE)
        with self._lock:
            if float(np.linalg.norm(p - self._hand_world())) > MAX_JUMP:
                self.counts[JUMP] += 1
                return Verdict(False, True, (JUMP,))
            clamped = clamp_hand(self._pose, self.shape, p)
            reasons = []
            if clamped[2] > p[2] + 1e-9 and p[2] < self.shape.radii[RIGHT_ARM]:
                reasons.append(UNDER_FLOOR)
            reach = float(np.linalg.norm(p - shoulder_world(self._pose, self.shape)))
            if reach > self.shape.reach + 1e-9:
                reasons.append(OUT_OF_REACH)
            for r in reasons:
                self.counts[r] += 1
            self._scenario = None
            self._hand_local = body_rotation(self._yaw).T @ (clamped - self._origin())
            self._rebuild()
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

    def add(self, human: HumanInput) -> None:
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
