"""jssa.robot: the URDF and its limits, the collision capsules, the kinematics of a point up to
the jerk (eq. 10) and the position IK."""

from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from conftest import ASSETS, random_robot_state
from jssa.dynamics import step_joints
from jssa.robot import RobotModel

PAPER_JERK_DEG = np.array([3798, 3408, 3505, 7011, 7011, 10712], dtype=float)
JOINT_NAMES = [f"joint_{i}" for i in range(1, 7)]


def urdf_joint_limits():
    root = ET.parse(ASSETS / "lrmate200id7l.urdf").getroot()
    lim = {j.get("name"): j.find("limit") for j in root.iter("joint") if j.get("type") == "revolute"}
    return (
        np.array([float(lim[n].get("lower")) for n in JOINT_NAMES]),
        np.array([float(lim[n].get("upper")) for n in JOINT_NAMES]),
        np.array([float(lim[n].get("velocity")) for n in JOINT_NAMES]),
    )


def robot_config():
    with open(ASSETS / "lrmate200id7l.toml", "rb") as f:
        return tomllib.load(f)


def frame_position(robot, name, q):
    robot.forward(q)
    return robot.data.oMf[robot.model.getFrameId(name)].translation.copy()


# ---- the model --------------------------------------------------------------------------------
def test_urdf_loads_as_a_six_joint_serial_arm(robot):
    assert robot.nq == 6
    assert list(robot.model.names)[1:] == JOINT_NAMES
    assert robot.urdf_path.name == "lrmate200id7l.urdf"
    for name in ["base_link", "flange", "tool0", "tool_tip"] + [f"link_{i}" for i in range(1, 7)]:
        assert robot.model.existFrame(name), name


def test_base_link_stands_on_the_pedestal_at_z_0_87(robot):
    np.testing.assert_allclose(frame_position(robot, "base_link", np.zeros(6)), [0.0, 0.0, 0.87], atol=1e-12)


def test_flange_at_zero_is_0_55_0_0_805_above_base_link(robot):
    q = np.zeros(6)
    flange = frame_position(robot, "flange", q)
    base = frame_position(robot, "base_link", q)
    np.testing.assert_allclose(flange - base, [0.550, 0.0, 0.805], atol=1e-9)
    np.testing.assert_allclose(flange, [0.55, 0.0, 1.675], atol=1e-9)


def test_wrist_reach_from_the_j1_axis_is_0_9115_m(robot):
    """facts.md: 0.05 + 0.44 + sqrt(0.42^2 + 0.035^2) = 0.9115 m, with the upper arm horizontal
    (J2 = 90 deg) and the forearm turned so that its 0.035 m offset lines up (J3 = 90 deg - atan(0.035/0.42))."""
    q = np.zeros(6)
    q[1] = np.pi / 2
    q[2] = np.pi / 2 - np.arctan2(0.035, 0.42)
    robot.forward(q)
    wrist = robot.data.oMi[5].translation
    np.testing.assert_allclose(wrist, [0.05 + 0.44 + np.hypot(0.42, 0.035), 0.0, 0.87 + 0.33], atol=1e-9)


def test_home_is_0_0_0_0_minus90_0_deg_with_the_tool_pointing_down(robot):
    np.testing.assert_allclose(np.degrees(robot.home), [0, 0, 0, 0, -90, 0], atol=1e-12)
    flange = frame_position(robot, "flange", robot.home)
    tip = robot.tool_position(robot.home)
    np.testing.assert_allclose(tip - flange, [0.0, 0.0, -0.2], atol=1e-9)
    np.testing.assert_allclose(tip, [0.47, 0.0, 1.395], atol=1e-9)


def test_position_and_velocity_limits_in_radians_match_the_urdf(robot):
    lower, upper, velocity = urdf_joint_limits()
    np.testing.assert_allclose(robot.limits.lower, lower, rtol=1e-12)
    np.testing.assert_allclose(robot.limits.upper, upper, rtol=1e-12)
    np.testing.assert_allclose(robot.limits.velocity, velocity, rtol=1e-12)
    # and the manual's values in degrees (facts.md)
    np.testing.assert_allclose(np.degrees(robot.limits.lower), [-170, -100, -70, -190, -125, -360], atol=1e-3)
    np.testing.assert_allclose(np.degrees(robot.limits.upper), [170, 145, 213, 190, 125, 360], atol=1e-3)
    np.testing.assert_allclose(np.degrees(robot.limits.velocity), [370, 310, 410, 550, 545, 1000], atol=1e-3)


def test_jerk_bounds_are_the_papers_in_radians(robot):
    np.testing.assert_allclose(robot.limits.jerk, np.radians(PAPER_JERK_DEG), rtol=1e-14)
    np.testing.assert_allclose(np.degrees(robot.limits.jerk), PAPER_JERK_DEG, rtol=1e-12)


def test_acceleration_limits_are_the_config_files_in_radians(robot):
    cfg = robot_config()
    np.testing.assert_allclose(robot.limits.acceleration, np.radians(cfg["limits"]["acceleration"]), rtol=1e-14)
    np.testing.assert_allclose(robot.limits.jerk, np.radians(cfg["limits"]["jerk"]), rtol=1e-14)
    assert np.all(robot.limits.acceleration > 0)


# ---- capsules ---------------------------------------------------------------------------------
def test_five_capsules_with_link_ids_1_to_5_from_base_to_end_effector(robot):
    assert [c.id for c in robot.capsules] == [1, 2, 3, 4, 5]
    assert [c.name for c in robot.capsules] == ["base", "upper_arm", "forearm", "wrist", "end_effector"]
    assert all(0.02 < c.radius < 0.2 for c in robot.capsules)
    assert robot.capsule_joint == sorted(robot.capsule_joint)  # base to tip along the chain


def test_capsule_segments_at_home_follow_the_kinematics(robot):
    seg = robot.capsule_segments(robot.home)
    assert seg.shape == (5, 2, 3)
    want = np.array([
        [[0.0, 0.0, 0.98], [0.0, 0.0, 1.20]],     # base: link_1 at z = 0.87 + 0.33, 0.22 down
        [[0.05, 0.0, 1.20], [0.05, 0.0, 1.64]],   # upper arm, vertical
        [[0.02, 0.0, 1.675], [0.39, 0.0, 1.675]],  # forearm, horizontal along +x
        [[0.47, 0.0, 1.715], [0.47, 0.0, 1.615]],  # wrist: J5 = -90 deg turns link_5's x down
        [[0.47, 0.0, 1.595], [0.47, 0.0, 1.395]],  # end effector and tool, pointing down
    ])
    np.testing.assert_allclose(seg, want, atol=1e-9)


def test_capsule_segments_without_q_uses_the_last_forward_call(robot, rng):
    q = rng.uniform(robot.limits.lower, robot.limits.upper)
    with_q = robot.capsule_segments(q)
    robot.forward(q)
    np.testing.assert_array_equal(robot.capsule_segments(), with_q)
    robot.forward(robot.home)
    assert not np.allclose(robot.capsule_segments(), with_q)


def test_capsule_ends_are_the_config_points_in_their_link_frames(robot, rng):
    q = rng.uniform(robot.limits.lower, robot.limits.upper)
    seg = robot.capsule_segments(q)
    for c, s in zip(robot.capsules, seg):
        M = robot.data.oMf[robot.model.getFrameId(c.link)]
        np.testing.assert_allclose(s[0], M.act(c.a), atol=1e-12)
        np.testing.assert_allclose(s[1], M.act(c.b), atol=1e-12)


# ---- point kinematics (eq. 10) ----------------------------------------------------------------
def point_world(robot, q, joint_id, point):
    """Forward kinematics of a point fixed to a joint's body, straight from pinocchio."""
    pin.forwardKinematics(robot.model, robot.data, q)
    return robot.data.oMi[joint_id].act(point)


@pytest.mark.parametrize("joint_id", [1, 2, 4, 5, 6])
def test_point_kinematics_p_v_a_and_jerk_match_finite_differences_along_a_trajectory(robot, rng, joint_id):
    h = 1e-3  # the trajectory under a constant jerk is a cubic in time: central differences of it
    for _ in range(3):
        q, dq, ddq = random_robot_state(rng, robot, speed=0.3, acc=0.5)
        u = rng.uniform(-0.5, 0.5, 6) * robot.limits.jerk
        point = rng.uniform(-0.1, 0.1, 3)
        pk = robot.point_kinematics(q, dq, ddq, joint_id, point)
        ps = [point_world(robot, step_joints(q, dq, ddq, u, k * h)[0], joint_id, point) for k in (-2, -1, 0, 1, 2)]
        v_fd = (ps[3] - ps[1]) / (2 * h)
        a_fd = (ps[3] - 2 * ps[2] + ps[1]) / h**2
        j_fd = (ps[4] - 2 * ps[3] + 2 * ps[1] - ps[0]) / (2 * h**3)
        np.testing.assert_allclose(pk.p, ps[2], atol=1e-12)
        np.testing.assert_allclose(pk.v, v_fd, atol=1e-5 * max(1.0, np.abs(v_fd).max()))
        np.testing.assert_allclose(pk.v, pk.J @ dq, atol=1e-12)
        np.testing.assert_allclose(pk.a, a_fd, atol=1e-4 * max(1.0, np.abs(a_fd).max()))
        jerk = pk.J @ u + pk.drift
        np.testing.assert_allclose(jerk, j_fd, atol=2e-3 * max(1.0, np.abs(j_fd).max()))


def test_point_kinematics_jacobian_is_the_positional_derivative_in_q(robot, rng):
    q, dq, ddq = random_robot_state(rng, robot)
    point = np.array([0.05, -0.02, 0.03])
    pk = robot.point_kinematics(q, dq, ddq, 6, point)
    h = 1e-6
    J_fd = np.column_stack([
        (point_world(robot, q + h * e, 6, point) - point_world(robot, q - h * e, 6, point)) / (2 * h) for e in np.eye(6)
    ])
    np.testing.assert_allclose(pk.J, J_fd, atol=1e-8)


def test_point_kinematics_drift_is_the_point_jerk_at_zero_joint_jerk(robot, rng):
    q, dq, ddq = random_robot_state(rng, robot)
    point = np.array([0.1, 0.0, 0.0])
    pk = robot.point_kinematics(q, dq, ddq, 5, point)
    h = 1e-3
    ps = [point_world(robot, step_joints(q, dq, ddq, np.zeros(6), k * h)[0], 5, point) for k in (-2, -1, 1, 2)]
    j_fd = (ps[3] - 2 * ps[2] + 2 * ps[1] - ps[0]) / (2 * h**3)
    np.testing.assert_allclose(pk.drift, j_fd, atol=2e-3 * max(1.0, np.abs(j_fd).max()))


def test_point_kinematics_at_rest_has_zero_velocity_acceleration_and_drift(robot, rng):
    q = rng.uniform(robot.limits.lower, robot.limits.upper)
    pk = robot.point_kinematics(q, np.zeros(6), np.zeros(6), 6, np.array([0.1, 0.0, 0.0]))
    assert np.all(pk.v == 0) and np.all(pk.a == 0) and np.all(pk.drift == 0)
    assert pk.J.shape == (3, 6) and np.abs(pk.J).max() > 0.05


# ---- inverse kinematics -------------------------------------------------------------------------
def test_inverse_kinematics_position_reaches_a_reachable_target(robot, rng):
    for _ in range(5):
        q_target = robot.home + rng.uniform(-0.6, 0.6, 6)
        target = robot.tool_position(q_target)
        q, residual = robot.inverse_kinematics_position(target, robot.home)
        assert residual < 1e-3
        np.testing.assert_allclose(robot.tool_position(q), target, atol=1e-3)
        assert np.linalg.norm(robot.tool_position(q) - target) == pytest.approx(residual, abs=1e-4)
        assert np.all(q >= robot.limits.lower) and np.all(q <= robot.limits.upper)


def test_inverse_kinematics_position_reports_the_residual_for_an_unreachable_target(robot):
    q, residual = robot.inverse_kinematics_position(np.array([3.0, 0.0, 1.2]), robot.home)
    assert residual > 1.5  # the arm reaches less than 1.2 m from its base
    assert np.all(q >= robot.limits.lower) and np.all(q <= robot.limits.upper)


def test_inverse_kinematics_does_not_modify_the_start_posture(robot):
    q0 = robot.home.copy()
    robot.inverse_kinematics_position(np.array([0.6, 0.2, 1.3]), q0)
    np.testing.assert_array_equal(q0, robot.home)


# ---- config errors ------------------------------------------------------------------------------
def _config_text(**replace):
    text = (ASSETS / "lrmate200id7l.toml").read_text()
    text = text.replace('urdf = "lrmate200id7l.urdf"', f'urdf = "{(ASSETS / "lrmate200id7l.urdf").as_posix()}"')
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


def test_a_config_with_an_unknown_tool_frame_is_rejected_naming_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(_config_text(**{'tool_frame = "tool_tip"': 'tool_frame = "no_such_frame"'}))
    with pytest.raises(ValueError, match=r"bad\.toml.*no_such_frame"):
        RobotModel(p)


def test_a_capsule_on_an_unknown_link_is_rejected_naming_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(_config_text(**{'link = "link_6"': 'link = "link_7"'}))
    with pytest.raises(ValueError, match=r"bad\.toml.*link_7"):
        RobotModel(p)
