"""The human: six capsules posed by the body's floor position and heading, an optional right-hand
target, and the velocity estimate that feeds the constant-velocity prediction (paper eq. 4)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

HUMAN_CAPSULE_NAMES = ("head", "core_body", "right_arm", "left_arm", "right_leg", "left_leg")
"""Capsule i has the paper's id i + 1 (Fig. 6: 1 head, 2 core body, 3 right arm, ...)."""

RIGHT_ARM = 2  # index of the right arm capsule (paper id 3)


@dataclass(frozen=True)
class HumanShape:
    """Capsules of an adult about 1.75 m tall, in the body frame (x forward, y left, z up; m).

    `segments[i]` = (a, b) of capsule i; `radii[i]` its radius. The right arm runs from the right
    shoulder to the right hand; `reach` is the longest shoulder-hand distance (m).
    """

    segments: np.ndarray = field(default_factory=lambda: np.array([
        [[0.0, 0.0, 1.63], [0.0, 0.0, 1.63]],       # 1 head (a sphere)
        [[0.0, 0.0, 1.00], [0.0, 0.0, 1.36]],       # 2 core body, hip to chest
        [[0.0, -0.20, 1.44], [0.05, -0.26, 0.82]],  # 3 right arm, shoulder to hand
        [[0.0, 0.20, 1.44], [0.05, 0.26, 0.82]],    # 4 left arm
        [[0.0, -0.10, 0.90], [0.0, -0.12, 0.08]],   # 5 right leg, hip to ankle
        [[0.0, 0.10, 0.90], [0.0, 0.12, 0.08]],     # 6 left leg
    ]))
    radii: np.ndarray = field(default_factory=lambda: np.array([0.12, 0.17, 0.055, 0.055, 0.075, 0.075]))
    reach: float = 0.65

    @property
    def right_shoulder(self) -> np.ndarray:
        return self.segments[RIGHT_ARM, 0]


@dataclass
class HumanPose:
    """Where the human is: body position on the floor (m), heading yaw (rad, about +z; 0 faces +x)
    and, optionally, the right hand's world position (m). `segments`, optionally: the six capsules'
    world endpoints (6, 2, 3) as a tracker measured them (`jssa.human_frame`); when given they are
    the person's capsules and x, y, yaw, right_hand only summarise them."""

    x: float
    y: float
    yaw: float
    right_hand: np.ndarray | None = None
    segments: np.ndarray | None = None


def body_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def shoulder_world(pose: HumanPose, shape: HumanShape) -> np.ndarray:
    """World position of the right shoulder (m)."""
    return body_rotation(pose.yaw) @ shape.right_shoulder + np.array([pose.x, pose.y, 0.0])


def clamp_hand(pose: HumanPose, shape: HumanShape, hand: np.ndarray, shoulder: np.ndarray | None = None) -> np.ndarray:
    """The nearest hand position within reach of the right shoulder and above the floor (m).
    `shoulder`: the shoulder's world position when the caller has it (else from the pose)."""
    if shoulder is None:
        shoulder = shoulder_world(pose, shape)
    r = hand - shoulder
    n = math.sqrt(float(r @ r))  # |r| (np.linalg.norm is the same sum, through more Python)
    if n > shape.reach:
        hand = shoulder + r * (shape.reach / n)
    hand = hand.copy()
    hand[2] = max(hand[2], shape.radii[RIGHT_ARM])
    return hand


def human_capsules(pose: HumanPose, shape: HumanShape, out: np.ndarray | None = None) -> np.ndarray:
    """World endpoints of the six capsules, shape (6, 2, 3) (m): x_world = R(yaw) x_body + (x, y, 0).

    The right arm capsule ends at `pose.right_hand` when one is given (clamped within reach).
    A pose with measured `segments` (a tracked person) has exactly those capsules.
    """
    if pose.segments is not None:
        if out is not None:
            out[...] = pose.segments
            return out
        return np.array(pose.segments, dtype=float)
    R = body_rotation(pose.yaw)
    origin = np.array([pose.x, pose.y, 0.0])
    seg = shape.segments @ R.T + origin
    if pose.right_hand is not None:
        seg[RIGHT_ARM, 1] = clamp_hand(pose, shape, np.asarray(pose.right_hand, dtype=float), seg[RIGHT_ARM, 0])
    if out is not None:
        out[...] = seg
        return out
    return seg


class VelocityEstimator:
    """Velocity of the capsule endpoints from successive samples (m/s).

    A first-order low-pass filter of the finite difference, with time constant `time_constant`
    (s), each component clipped to +-`max_speed` (m/s). The first sample gives zero velocity (no
    jump for the filter to react to); a sample that moves a point faster than 10 `max_speed` is a
    teleport (a reset or a new scenario) and restarts the estimate at zero.
    """

    def __init__(self, time_constant: float = 0.04, max_speed: float = 3.0):
        self.time_constant = time_constant
        self.max_speed = max_speed
        self.prev: np.ndarray | None = None
        self.velocity = np.zeros((6, 2, 3))

    def reset(self) -> None:
        self.prev = None
        self.velocity[...] = 0.0

    def update(self, points: np.ndarray, dt: float) -> np.ndarray:
        """Feed the endpoints of a new sample, taken dt (s) after the previous one."""
        if self.prev is None or self.prev.shape != points.shape:
            self.prev = points.copy()
            self.velocity = np.zeros_like(points)
            return self.velocity
        raw = (points - self.prev) / dt
        self.prev[...] = points
        if np.abs(raw).max() > 10.0 * self.max_speed:
            self.velocity[...] = 0.0
            return self.velocity
        m = self.max_speed
        np.minimum(np.maximum(raw, -m, out=raw), m, out=raw)  # clip (np.clip costs twice as much)
        alpha = dt / (dt + self.time_constant)
        # v += alpha (raw - v), in place
        np.subtract(raw, self.velocity, out=raw)
        raw *= alpha
        self.velocity += raw
        return self.velocity


class PeopleEstimate:
    """Each tick's capsules of every person, stacked (6 p, 2, 3) (m), and the velocity of their
    endpoints (m/s) for the prediction (4): `human_capsules` of each pose and a
    `VelocityEstimator` over them. `clip` (m/s): each axis of the velocity clipped to +-clip (the
    original code's 0.1); None: the estimate as it is. The compiled backend's is
    `jssa.compiled_step.CompiledPeople`."""

    def __init__(self, shape: HumanShape, clip: float | None = None):
        self.shape, self.clip = shape, clip
        self.estimator = VelocityEstimator()

    def reset(self) -> None:
        """Forget the last sample: the next one gives zero velocity."""
        self.estimator.reset()

    @property
    def velocity(self) -> np.ndarray:
        """The estimate after the last sample (6 p, 2, 3), before the clip (m/s)."""
        return self.estimator.velocity

    def __call__(self, poses: list[HumanPose], dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(capsules, their endpoints' velocity) for this tick's poses, taken dt (s) after the last."""
        if len(poses) == 1:
            segments = human_capsules(poses[0], self.shape)
        else:
            segments = np.concatenate([human_capsules(p, self.shape) for p in poses])
        vel = self.estimator.update(segments, dt)
        if self.clip is not None:
            vel = np.minimum(np.maximum(vel, -self.clip), self.clip)
        return segments, vel
