"""Geometry and distance: the critical pair, the closest pair of points between the robot's
capsules and every agent (human capsules, static boxes and capsules; paper Sec. III-B).

All pairs go through one pinocchio GeometryModel of coal shapes, so the distances of the 30+
pairs are computed in C++ in one call; only the closest pair is read back into Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .human import HUMAN_CAPSULE_NAMES
from .robot import RobotModel

OBSTACLE_ID_OFFSET = 100
"""Agent ids: person p's capsule c (the paper's ids 1..6) is 10 p + c (the first person 1..6, a
second one 11..16, ...); the static obstacles are 100, 101, ... in order."""
PERSON_STRIDE = 10
GJK_TOLERANCE = 1e-9
"""coal's GJK stops within this of the distance (coal's default, 1e-6, left the closest point of
a capsule to a box up to 8 mm off and its distance 2e-6 m; at 1e-9 both are the closed form's
(`jssa.compiled._segment_box`) to 2e-10 m)."""


def human_agent_id(person: int, capsule: int) -> int:
    """Agent id of capsule `capsule` (0..5) of person `person` (0, 1, ...)."""
    return PERSON_STRIDE * person + capsule + 1


def human_index(agent_id: int, per_person: int = 6) -> int:
    """Row of an agent id in the (6 n, 2, 3) array of every person's capsules."""
    return per_person * ((agent_id - 1) // PERSON_STRIDE) + (agent_id - 1) % PERSON_STRIDE


@dataclass(frozen=True)
class Obstacle:
    """A static agent (paper eq. 2). Box: `center` and full `size` (m), axis-aligned.
    Capsule: axis from `a` to `b` (m) and `radius` (m)."""

    kind: str  # "box" | "capsule"
    center: np.ndarray | None = None
    size: np.ndarray | None = None
    a: np.ndarray | None = None
    b: np.ndarray | None = None
    radius: float = 0.0


@dataclass
class CriticalPair:
    """The closest robot/agent pair of points.

    `distance` is the signed surface distance (m, negative when penetrating). `robot_point` (M)
    and `agent_point` (H) are the closest points on the two axes (on the box surface for a box),
    so |M - H| = distance + radius_sum. M is also given in its joint's frame (`point_in_joint`),
    since the safety filter needs its kinematics. `robot_surface` / `agent_surface` are the
    witness points on the surfaces (for display).
    """

    distance: float
    robot_link: int
    agent_id: int
    joint_id: int
    point_in_joint: np.ndarray
    robot_point: np.ndarray
    agent_point: np.ndarray
    agent_velocity: np.ndarray
    radius_sum: float
    robot_surface: np.ndarray
    agent_surface: np.ndarray

    @property
    def agent_is_human(self) -> bool:
        return self.agent_id < OBSTACLE_ID_OFFSET


_Z = np.array([0.0, 0.0, 1.0])
_IDENTITY_Q = pin.Quaternion(1.0, 0.0, 0.0, 0.0)


def segment_placement(a: np.ndarray, b: np.ndarray) -> pin.SE3:
    """Placement of a coal capsule (centred, along its local z) whose axis runs from a to b."""
    axis = b - a
    if float(axis @ axis) < 1e-24:
        return pin.SE3(np.eye(3), 0.5 * (a + b))
    return pin.SE3(pin.Quaternion.FromTwoVectors(_Z, axis), 0.5 * (a + b))


# ---- capsule distances, batched (numpy over many pairs at once) ------------------------------
def segment_parameters(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closest points of segments [p1, q1] and [p2, q2] as c1 = p1 + s (q1 - p1),
    c2 = p2 + t (q2 - p2), for any broadcast shape (..., 3) of the endpoints: (s, t). The clamped
    closed form: s from the unclamped minimiser, t from s, s again from the clamped t."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    b = np.einsum("...i,...i->...", d1, d2)
    c = np.einsum("...i,...i->...", d1, r)
    f = np.einsum("...i,...i->...", d2, r)
    eps = 1e-12
    denom = a * e - b * b
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0.0, 1.0), 0.0)
    t = np.clip((b * s + f) / np.maximum(e, eps), 0.0, 1.0)
    t = np.where(e > eps, t, 0.0)
    s = np.where(a > eps, np.clip((b * t - c) / np.maximum(a, eps), 0.0, 1.0), 0.0)
    return s, t


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance between the closest points of segments [p1, q1] and [p2, q2] (m), any broadcast
    shape (..., 3) of the endpoints."""
    s, t = segment_parameters(p1, q1, p2, q2)
    gap = (p1 - p2) + s[..., None] * (q1 - p1) - t[..., None] * (q2 - p2)
    return np.sqrt(np.einsum("...i,...i->...", gap, gap))


def capsule_clearance(robot_segments: np.ndarray, robot_radii: np.ndarray, human_segments: np.ndarray,
                      human_radii: np.ndarray) -> np.ndarray:
    """Surface distance of every robot capsule to every human capsule (m): robot_segments
    (..., n_r, 2, 3), human_segments (..., n_h, 2, 3) with the same leading shape; returns
    (..., n_r, n_h)."""
    R = robot_segments[..., :, None, :, :]
    H = human_segments[..., None, :, :, :]
    d = segment_distances(R[..., 0, :], R[..., 1, :], H[..., 0, :], H[..., 1, :])
    return d - robot_radii[:, None] - human_radii[None, :]


def movable_capsules(robot: RobotModel, samples: int = 3) -> np.ndarray:
    """Per robot capsule: whether any joint motion moves a point of its axis (bool). A capsule
    whose axis lies on its joint's rotation axis (the base, turning about itself) has a zero
    point Jacobian at both ends in every posture: no jerk changes its distance to anything."""
    model = robot.model
    data = model.createData()
    rng = np.random.default_rng(0)
    moves = np.zeros(len(robot.capsules), dtype=bool)
    lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -math.pi)
    hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, math.pi)
    for _ in range(samples):
        q = rng.uniform(lo, hi)
        pin.computeJointJacobians(model, data, q)
        for i, (joint, ends) in enumerate(zip(robot.capsule_joint, robot.capsule_in_joint)):
            Jj = pin.getJointJacobian(model, data, joint, pin.LOCAL_WORLD_ALIGNED)
            M = data.oMi[joint]
            for e in ends:
                r = M.rotation @ e                       # the point from the joint origin, world axes
                Jp = Jj[:3] - np.cross(r, Jj[3:].T).T    # v = v_o + w x r
                moves[i] |= bool(np.abs(Jp).max() > 1e-9)
    return moves


class DistanceModel:
    """Every robot capsule against every agent, in one pinocchio GeometryModel."""

    def __init__(self, robot: RobotModel, human_radii: np.ndarray, obstacles: list[Obstacle] = (), people: int = 1,
                 static_fixture_pairs: bool = True, chain=None):
        """`people` persons of the capsules `human_radii` (6 each); their capsules are then posed
        as one (6 people, 2, 3) array, person after person. `static_fixture_pairs=False` leaves
        out the pairs of a robot capsule that no joint moves (`movable_capsules`) with a fixture:
        their distance is a constant that would stand for the person (the paper's model, and
        `--paper`, keep them). `chain` (a `jssa.compiled.SerialChain`): `critical_pair(..., q=q)`
        computes the robot x person pairs compiled (coal keeps the fixtures)."""
        self.robot = robot
        self.movable = movable_capsules(robot)
        gm = pin.GeometryModel()
        self.robot_geoms: list[int] = []
        for cap, joint, (a, b) in zip(robot.capsules, robot.capsule_joint, robot.capsule_in_joint):
            shape = coal.Capsule(cap.radius, float(np.linalg.norm(b - a)))
            obj = pin.GeometryObject(f"robot_{cap.id}_{cap.name}", joint, segment_placement(a, b), shape)
            self.robot_geoms.append(gm.addGeometryObject(obj))
        self.human_geoms: list[int] = []
        per = len(human_radii)
        self.people = people
        self.human_radii = np.tile(np.asarray(human_radii, dtype=float), people)
        self.human_ids = [human_agent_id(i // per, i % per) for i in range(per * people)]
        self._human_shapes = []
        for i, r in enumerate(self.human_radii):
            shape = coal.Capsule(float(r), 0.0)  # length set per pose
            self._human_shapes.append(shape)
            name = f"human_{i % per + 1}_{HUMAN_CAPSULE_NAMES[i % per]}"
            if people > 1:
                name = f"person{i // per + 1}_{name}"
            self.human_geoms.append(gm.addGeometryObject(pin.GeometryObject(name, 0, pin.SE3.Identity(), shape)))
        self.obstacles = list(obstacles)
        self.obstacle_geoms: list[int] = []
        for k, ob in enumerate(self.obstacles):
            if ob.kind == "box":
                shape, M = coal.Box(*[float(s) for s in ob.size]), pin.SE3(np.eye(3), np.asarray(ob.center, float))
            else:
                a, b = np.asarray(ob.a, float), np.asarray(ob.b, float)
                shape, M = coal.Capsule(float(ob.radius), float(np.linalg.norm(b - a))), segment_placement(a, b)
            obj = pin.GeometryObject(f"obstacle_{k + 1}_{ob.kind}", 0, M, shape)
            self.obstacle_geoms.append(gm.addGeometryObject(obj))
        # pair table: (robot index, agent id, agent radius)
        self.pair_info: list[tuple[int, int, float]] = []
        for ri, rg in enumerate(self.robot_geoms):
            for hi, hg in enumerate(self.human_geoms):
                gm.addCollisionPair(pin.CollisionPair(rg, hg))
                self.pair_info.append((ri, self.human_ids[hi], float(self.human_radii[hi])))
            for k, og in enumerate(self.obstacle_geoms):
                if not static_fixture_pairs and not self.movable[ri]:
                    continue
                gm.addCollisionPair(pin.CollisionPair(rg, og))
                ob = self.obstacles[k]
                self.pair_info.append((ri, OBSTACLE_ID_OFFSET + k, ob.radius if ob.kind == "capsule" else 0.0))
        # per pair: its robot capsule, and its human capsule's row (-1: a static obstacle)
        self.pair_robot = np.array([ri for ri, _, _ in self.pair_info], dtype=int)
        self.pair_human_row = np.array([human_index(a, per) if a < OBSTACLE_ID_OFFSET else -1
                                        for _, a, _ in self.pair_info], dtype=int)
        self.person_pair = self.pair_human_row >= 0
        self._person_k = np.flatnonzero(self.person_pair)
        self.movable_pair = self.movable[self.pair_robot]
        self.geom_model = gm
        self.geom_data = gm.createData()
        for request in self.geom_data.distanceRequests:
            request.gjk_tolerance = GJK_TOLERANCE
        self._closest = 0
        self._distances: np.ndarray | None = None
        self._person_distances: np.ndarray | None = None
        self._human_objects = [gm.geometryObjects[g] for g in self.human_geoms]  # references
        self._human_cache = np.full((len(self.human_geoms), 2, 3), np.nan)
        self._human_axes = np.full((len(self.human_geoms), 3), np.nan)
        self._human_placements = [pin.SE3.Identity() for _ in self.human_geoms]
        self.chain = chain
        self._compiled = None   # [d, M, H, t, E] of every pair at the last compiled critical_pair
        if chain is not None:
            from .compiled import BOX, CAPSULE, COAL_ANSWERS, PERSON, PairTable

            kind = [PERSON if a < OBSTACLE_ID_OFFSET else BOX if self.obstacles[a - OBSTACLE_ID_OFFSET].kind == "box"
                    else CAPSULE for _, a, _ in self.pair_info]
            agent = [human_index(a, per) if a < OBSTACLE_ID_OFFSET else a - OBSTACLE_ID_OFFSET for _, a, _ in self.pair_info]
            ends = [np.array([ob.center - 0.5 * ob.size, ob.center + 0.5 * ob.size], dtype=float) if ob.kind == "box"
                    else np.array([ob.a, ob.b], dtype=float) for ob in self.obstacles]
            self._pair_table = PairTable(chain, self.movable, self.pair_robot, kind, agent,
                                         [r for _, _, r in self.pair_info], np.reshape(ends, (-1, 2, 3)),
                                         [ob.radius if ob.kind == "capsule" else 0.0 for ob in self.obstacles])
            # per pair, what its CriticalPair says of it: robot link id, agent id, joint, radius sum
            self._pair_fixed = [(robot.capsules[ri].id, a, int(robot.capsule_joint[ri]), robot.capsules[ri].radius + r)
                                for ri, a, r in self.pair_info]
            self._box_k = np.flatnonzero(np.array(kind) == BOX)   # coal answers those of an axis inside or parallel
            self._coal_answers = COAL_ANSWERS

    def set_human(self, segments: np.ndarray) -> None:
        """Pose the human capsules from their world endpoints, shape (6 people, 2, 3) (m). Only the
        capsules that moved are touched; the placements go into the geometry objects (children
        of the universe), which `updateGeometryPlacements` then applies with the robot's.

        Capsule i from a to b: its axis b - a, half-length |b - a| / 2, centre (a + b) / 2 and
        the rotation taking z to the axis, computed for all capsules in one numpy pass over the
        array (per-capsule numpy on 3-vectors costs about 1 us a call). A capsule that only
        translated (its axis unchanged: a walking person) keeps its rotation and half-length."""
        n = len(segments)
        moved = (segments != self._human_cache).reshape(n, 6).any(axis=1).tolist()
        if not any(moved):
            return
        a, b = segments[:, 0], segments[:, 1]
        axes = b - a
        turned = (axes != self._human_axes).any(axis=1).tolist()
        halves = (0.5 * np.sqrt(np.vecdot(axes, axes))).tolist()
        centres = 0.5 * (a + b)
        shapes, objects, placements = self._human_shapes, self._human_objects, self._human_placements
        for i, (m, t, half) in enumerate(zip(moved, turned, halves)):
            if not m:
                continue
            if t:
                shape = shapes[i]
                if shape.halfLength != half:  # the right arm stretches with the hand
                    shape.halfLength = half
                    shape.computeLocalAABB()
                rot = pin.Quaternion.FromTwoVectors(_Z, axes[i]) if half > 1e-12 else _IDENTITY_Q
                placements[i] = M = pin.SE3(rot, centres[i])
            else:
                M = placements[i]
                M.translation = centres[i]
            objects[i].placement = M  # (a copy into the geometry object)
        self._human_cache[...] = segments
        self._human_axes[...] = axes

    def critical_pair(self, human_segments: np.ndarray, human_velocity: np.ndarray,
                      among: np.ndarray | None = None, q: np.ndarray | None = None) -> CriticalPair:
        """The closest pair over all robot x agent pairs (or over the pairs where `among`, a bool
        per pair, holds), for the placements of the last `robot.forward(q)` (or `robot.prepare`)
        call and the given human capsules (6, 2, 3) and their endpoint velocities (6, 2, 3)
        (m, m/s). Every pair's distance is computed (`distances`). With a compiled `chain` and the
        posture q of those placements, the person pairs run compiled (the same distances; the
        witness points of two parallel axes may differ from coal's, any closest pair is one)."""
        robot = self.robot
        if self.chain is not None and q is not None:
            return self._critical_pair_compiled(q, human_segments, human_velocity, among)
        self._compiled = None
        self.set_human(human_segments)
        pin.updateGeometryPlacements(robot.model, robot.data, self.geom_model, self.geom_data)
        k = pin.computeDistances(self.geom_model, self.geom_data)
        self._distances = self._person_distances = None
        if among is not None:
            k = int(np.argmin(np.where(among, self.distances(), np.inf)))
        self._closest = k
        return self._pair(k, human_segments, human_velocity)

    def _critical_pair_compiled(self, q, human_segments, human_velocity, among) -> CriticalPair:
        rows, closest = self._pair_table.critical(q, human_segments, human_velocity, self.human_radii,
                                                  self._pair_table.every_pair if among is None else among)
        if closest[0] >= 0.0:
            return self.compiled_pair(rows, closest)
        # a robot axis inside a box (the signed distance) or parallel to its face (which point)
        self.robot.forward(q)
        pin.updateGeometryPlacements(self.robot.model, self.robot.data, self.geom_model, self.geom_data)
        for k in self._box_k[rows[self._box_k, 7] == self._coal_answers].tolist():
            res = pin.computeDistance(self.geom_model, self.geom_data, k)
            n = res.normal
            rows[k, 0] = res.min_distance
            rows[k, 1:4] = res.getNearestPoint1() - self.robot.capsules[self.pair_robot[k]].radius * n
            rows[k, 4:7] = res.getNearestPoint2()
            rows[k, 8:11] = self.robot.data.oMi[self.robot.capsule_joint[self.pair_robot[k]]].actInv(rows[k, 1:4])
        dist = rows[:, 0]
        k = int(np.argmin(dist if among is None else np.where(among, dist, np.inf)))
        self.take_compiled(rows, k)
        return self._pair(k, human_segments, human_velocity)

    def compiled_pair(self, rows: np.ndarray, closest: np.ndarray) -> CriticalPair:
        """The critical pair of a compiled kernel's tick (`jssa.compiled.PairTable.critical`): its
        rows of every pair, and `closest`, [k, v_H, robot surface, agent surface] of the closest
        pair k (which `take_compiled` then records)."""
        k = int(closest[0])
        self.take_compiled(rows, k)
        link, agent, joint, radius = self._pair_fixed[k]
        r = rows[k]
        return CriticalPair(float(r[0]), link, agent, joint, r[8:11], r[1:4], r[4:7], closest[1:4], radius,
                            closest[4:7], closest[7:10])

    def take_compiled(self, rows: np.ndarray, k: int) -> None:
        """The pairs of this tick as a compiled kernel found them (`jssa.compiled.PairTable`'s rows,
        every pair's [d, M, H, t, E]) and the critical one, k: what `distances`, `pair` and the
        rest then read."""
        self._distances, self._person_distances = rows[:, 0], None
        self._compiled = rows
        self._closest = k

    @property
    def compiled_rows(self) -> np.ndarray | None:
        """Every pair's [d, M, H, t, E] (`jssa.compiled.PairTable`) of the last `critical_pair`
        call when the kernels found it (None when coal did)."""
        return self._compiled

    def distances(self) -> np.ndarray:
        """The surface distance of every pair (m), from the last `critical_pair` call (read once
        per call; do not change the array)."""
        if self._distances is None:
            self._distances = np.array([r.min_distance for r in self.geom_data.distanceResults])
        return self._distances

    def closest_person_distance(self) -> float:
        """The least robot x person surface distance (m; inf without people), from the last
        `critical_pair` call (`person_distances().min()`, without the array)."""
        if self._person_k.size == 0:
            return math.inf
        return float(self.distances()[self._person_k].min())

    def person_distances(self) -> np.ndarray:
        """The surface distance of every robot x person pair (m, inf for the fixture pairs), from
        the last `critical_pair` call."""
        if self._person_distances is None:
            self._person_distances = np.where(self.person_pair, self.distances(), np.inf)
        return self._person_distances

    def capsule_person_distances(self) -> np.ndarray:
        """Per robot capsule, the distance to its closest person capsule (m), from the last
        `critical_pair` call."""
        d = self.person_distances()
        out = np.full(len(self.robot_geoms), np.inf)
        np.minimum.at(out, self.pair_robot, d)
        return out

    def pair(self, k: int, human_segments: np.ndarray, human_velocity: np.ndarray) -> CriticalPair:
        """The CriticalPair of pair k of the last `critical_pair` call."""
        return self._pair(k, human_segments, human_velocity)

    def other_pairs(self, keep: np.ndarray, human_segments: np.ndarray, human_velocity: np.ndarray) -> list[CriticalPair]:
        """The CriticalPair of every pair where `keep` (bool per pair) holds, the critical pair
        of the last `critical_pair` call left out."""
        keep = keep.copy()
        keep[self._closest] = False
        return [self._pair(k, human_segments, human_velocity) for k in np.flatnonzero(keep).tolist()]

    def nearby_pairs(self, human_segments: np.ndarray, human_velocity: np.ndarray, activation: float) -> list[CriticalPair]:
        """Every other pair closer than `activation` (m), from the distances of the last
        `critical_pair` call."""
        return self.other_pairs(self.distances() < activation, human_segments, human_velocity)

    def _pair_compiled(self, k: int, ri: int, agent_id: int, agent_r: float, human_velocity: np.ndarray) -> CriticalPair:
        """Pair k from the compiled closest points (`jssa.compiled.PairTable`): the normal n from M
        to H, the surfaces M + r_robot n and H - r_agent n, a person's v_H at H's place t on its
        axis (a fixture's is zero)."""
        row = self._compiled[k]
        M, H, t = row[1:4].copy(), row[4:7].copy(), float(row[7])
        gap = H - M
        norm = math.sqrt(float(gap @ gap))
        n = gap / norm if norm > 1e-12 else _Z
        r = self.robot.capsules[ri].radius
        if agent_id < OBSTACLE_ID_OFFSET:
            vel = human_velocity[self.pair_human_row[k]]
            v_H = vel[0] + t * (vel[1] - vel[0])
        else:
            v_H = np.zeros(3)
        return self._make_pair(float(row[0]), ri, agent_id, agent_r, M, H, v_H, M + r * n, H - agent_r * n,
                               row[8:11].copy())

    def _make_pair(self, distance: float, ri: int, agent_id: int, agent_r: float, M, H, v_H, robot_surface,
                   agent_surface, point_in_joint=None) -> CriticalPair:
        """(`point_in_joint`: M in its joint's frame, or None: from the placements in robot.data)"""
        robot = self.robot
        cap = robot.capsules[ri]
        joint = robot.capsule_joint[ri]
        if point_in_joint is None:
            point_in_joint = robot.data.oMi[joint].actInv(M)
        return CriticalPair(distance=distance, robot_link=cap.id, agent_id=agent_id, joint_id=joint,
                            point_in_joint=point_in_joint, robot_point=M, agent_point=H,
                            agent_velocity=v_H, radius_sum=cap.radius + agent_r, robot_surface=robot_surface,
                            agent_surface=agent_surface)

    def _pair(self, k: int, human_segments: np.ndarray, human_velocity: np.ndarray) -> CriticalPair:
        """The CriticalPair of pair k from coal's result: M and H are the witness points moved
        along the normal by the radii, H's velocity interpolates the capsule's endpoint
        velocities at H's place s on the axis, v_H = v_a + s (v_b - v_a)."""
        robot = self.robot
        ri, agent_id, agent_r = self.pair_info[k]
        if self._compiled is not None:
            return self._pair_compiled(k, ri, agent_id, agent_r, human_velocity)
        res = self.geom_data.distanceResults[k]
        cap = robot.capsules[ri]
        n = res.normal
        surf_r, surf_a = res.getNearestPoint1(), res.getNearestPoint2()
        M = surf_r - cap.radius * n
        H = surf_a + agent_r * n
        if agent_id < OBSTACLE_ID_OFFSET:
            row = human_index(agent_id, len(self.human_radii) // self.people)
            seg, vel = human_segments[row], human_velocity[row]  # (indexing rows: unpacking costs 5x)
            a = seg[0]
            ab = seg[1] - a
            L2 = float(ab @ ab)
            s = min(max(float((H - a) @ ab) / L2, 0.0), 1.0) if L2 > 1e-12 else 0.0
            va = vel[0]
            vH = va + s * (vel[1] - va)
        else:
            vH = np.zeros(3)
        return self._make_pair(float(res.min_distance), ri, agent_id, agent_r, M, H, vH, surf_r, surf_a)
