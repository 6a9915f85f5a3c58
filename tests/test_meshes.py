"""The visual meshes: valid, in the right frames and colours, and inside the collision capsules."""

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from jssa.meshes import (
    DARK_GREY,
    GREY,
    YELLOW,
    LinkVisual,
    human_capsule_mesh,
    pedestal_mesh,
    robot_visuals,
    tool_visual,
)
from jssa.robot import RobotModel

ARM_LINKS = ["base_link", "link_1", "link_2", "link_3", "link_4", "link_5", "link_6"]
INFLATE = 0.02       # m, capsule inflation allowed for the visual meshes
MIN_INSIDE = 0.95    # fraction of vertices that must be inside the inflated capsules


@pytest.fixture(scope="module")
def robot():
    return RobotModel()


@pytest.fixture(scope="module")
def visuals(robot):
    return robot_visuals(robot)


def _segment_distance(P, a, b):
    """Distance (m) from each row of P to the segment a-b."""
    ab = b - a
    t = np.clip((P - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def _by_frame(visuals):
    return {v.frame: v for v in visuals}


def _check_valid(v: LinkVisual, robot):
    assert isinstance(v, LinkVisual)
    assert isinstance(v.mesh, trimesh.Trimesh)
    assert len(v.mesh.faces) > 0 and len(v.mesh.vertices) > 0
    assert np.all(np.isfinite(v.mesh.vertices))
    assert v.mesh.is_watertight and v.mesh.is_winding_consistent
    assert robot.model.existFrame(v.frame), v.frame
    assert len(v.color) == 3 and all(isinstance(c, int) and 0 <= c <= 255 for c in v.color)


def test_arm_visuals_are_valid_meshes(robot, visuals):
    for v in visuals:
        _check_valid(v, robot)
    assert sorted(v.frame for v in visuals) == sorted(ARM_LINKS)


def test_arm_is_light(visuals):
    assert sum(len(v.mesh.faces) for v in visuals) < 5000


def test_fanuc_colours(visuals):
    by = _by_frame(visuals)
    assert by["base_link"].color == GREY
    for i in range(1, 6):
        assert by[f"link_{i}"].color == YELLOW == (245, 194, 33)
    assert by["link_6"].color == DARK_GREY
    assert max(GREY) - min(GREY) < 10 and 50 <= GREY[0] <= 90


def test_links_span_the_urdf_joint_offsets(robot, visuals):
    """The upper arm reaches J3 and the forearm reaches J5 (read from the model, not hard-coded)."""
    by = _by_frame(visuals)
    model = robot.model
    j3 = model.jointPlacements[model.getJointId("joint_3")].translation
    j5 = model.jointPlacements[model.getJointId("joint_5")].translation
    assert by["link_2"].mesh.bounds[1][2] >= j3[2]
    assert by["link_2"].mesh.bounds[0][2] <= 0.0
    assert by["link_4"].mesh.bounds[1][0] >= j5[0]


@pytest.mark.parametrize("frame", ["link_2", "link_5", "link_6"])
def test_link_inside_its_own_capsule(robot, visuals, frame):
    """In the link frame, most vertices lie within the link's capsule inflated by 2 cm."""
    mesh = _by_frame(visuals)[frame].mesh
    (cap,) = [c for c in robot.capsules if c.link == frame]
    d = _segment_distance(mesh.vertices, cap.a, cap.b)
    assert np.mean(d <= cap.radius + INFLATE) >= MIN_INSIDE


def _poses(robot):
    rng = np.random.default_rng(7)
    qs = [np.zeros(robot.nq), robot.home.copy()]
    qs += [rng.uniform(robot.limits.lower, robot.limits.upper) for _ in range(10)]
    return qs


@pytest.mark.parametrize("frame", ["link_2", "link_3", "link_4", "link_5", "link_6"])
def test_link_inside_nearby_capsules_in_any_pose(robot, visuals, frame):
    """Posed with pinocchio, most vertices of links 2..6 lie within the capsules of the link and its
    neighbours across a joint, inflated by 2 cm. (link_3, the elbow, has no capsule of its own; the
    J5 fork of link_4 sits in the wrist capsule of link_5.)"""
    model, data = robot.model, robot.data
    mesh = _by_frame(visuals)[frame].mesh
    fid = model.getFrameId(frame)
    j = model.frames[fid].parentJoint
    near = [i for i, cj in enumerate(robot.capsule_joint) if abs(cj - j) <= 1]
    assert near
    for q in _poses(robot):
        segs = robot.capsule_segments(q)
        pin.framesForwardKinematics(model, data, q)
        M = data.oMf[fid]
        P = mesh.vertices @ M.rotation.T + M.translation
        excess = np.min([_segment_distance(P, segs[i, 0], segs[i, 1]) - robot.capsules[i].radius
                         for i in near], axis=0)
        assert np.mean(excess <= INFLATE) >= MIN_INSIDE, (frame, np.degrees(q).round(1))


def test_tool_drill(robot):
    tool = tool_visual()
    _check_valid(tool, robot)
    assert tool.frame == "flange"
    lo, hi = tool.mesh.bounds
    assert 0.17 <= hi[0] - lo[0] <= 0.23
    assert lo[0] >= -1e-9                                     # starts at the flange face
    tip = robot.model.frames[robot.model.getFrameId("tool_tip")].placement.translation
    flange = robot.model.frames[robot.model.getFrameId("flange")].placement.translation
    assert hi[0] == pytest.approx(tip[0] - flange[0], abs=5e-3)


@pytest.mark.parametrize("height", [0.87, 0.5])
def test_pedestal(height):
    mesh = pedestal_mesh(height)
    assert isinstance(mesh, trimesh.Trimesh) and mesh.is_watertight
    lo, hi = mesh.bounds
    assert hi[2] == pytest.approx(height)
    assert lo[2] == pytest.approx(0.0)
    assert np.max(np.linalg.norm(mesh.vertices[:, :2], axis=1)) <= 0.5
    assert 0.3 <= hi[0] - lo[0] <= 0.45


def test_human_capsule_sphere_and_capsule():
    sphere = human_capsule_mesh(0.1, 0.0)
    assert sphere.is_watertight
    np.testing.assert_allclose(sphere.bounds, [[-0.1] * 3, [0.1] * 3], atol=1e-3)
    cap = human_capsule_mesh(0.1, 0.3, sections=12)
    assert cap.is_watertight
    np.testing.assert_allclose(cap.bounds, [[-0.1, -0.1, -0.25], [0.1, 0.1, 0.25]], atol=2e-3)
