"""Forward kinematics for display, on a pinocchio Data of its own: the controller's
`robot.data` belongs to the control thread and is never read from another thread."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from jssa.robot import RobotModel


class RobotPoser:
    """World placements of frames and robot capsules for a joint vector, in the calling thread."""

    def __init__(self, robot: RobotModel):
        self.robot = robot  # (read-only here: its model and capsules, never its Data)
        self.model = robot.model
        self.data = robot.model.createData()

    def frame_id(self, name: str) -> int:
        if not self.model.existFrame(name):
            raise KeyError(f"{name!r} is not a frame of the robot model")
        return self.model.getFrameId(name)

    def update(self, q: np.ndarray) -> None:
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))

    def frame(self, frame_id: int) -> pin.SE3:
        """World placement of a frame after `update` (a reference into this poser's Data)."""
        return self.data.oMf[frame_id]

    def capsule_segments(self) -> np.ndarray:
        """World endpoints of the robot capsules after `update`, shape (n, 2, 3) (m)."""
        return self.robot.capsule_segments(data=self.data)


def wxyz(rotation: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(rotation)
    return np.array([q.w, q.x, q.y, q.z])


_Z = np.array([0.0, 0.0, 1.0])


def segment_pose(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz, centre) of a mesh centred at the origin along +z that spans a..b."""
    axis = np.asarray(b, float) - np.asarray(a, float)
    centre = 0.5 * (np.asarray(a, float) + np.asarray(b, float))
    if float(axis @ axis) < 1e-18:
        return np.array([1.0, 0.0, 0.0, 0.0]), centre
    q = pin.Quaternion.FromTwoVectors(_Z, axis)
    return np.array([q.w, q.x, q.y, q.z]), centre
