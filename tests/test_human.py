"""jssa.human: the six capsules of an adult, their pose from (x, y, yaw) and the right hand, and
the velocity estimate that feeds the constant-velocity prediction (eq. 4)."""

from __future__ import annotations

import numpy as np
import pytest

from jssa.human import (
    HUMAN_CAPSULE_NAMES, RIGHT_ARM, HumanPose, HumanShape, VelocityEstimator, body_rotation, clamp_hand,
    human_capsules, shoulder_world,
)

DT = 0.008


# ---- ids and shape ----------------------------------------------------------------------------
def test_capsule_ids_follow_the_paper_fig6():
    paper = {1: "head", 2: "core_body", 3: "right_arm", 4: "left_arm", 5: "right_leg", 6: "left_leg"}
    assert {i + 1: n for i, n in enumerate(HUMAN_CAPSULE_NAMES)} == paper
    assert HUMAN_CAPSULE_NAMES[RIGHT_ARM] == "right_arm"


def test_distance_model_names_the_human_geometries_by_paper_id(distance_model):
    names = [distance_model.geom_model.geometryObjects[g].name for g in distance_model.human_geoms]
    assert names == [f"human_{i + 1}_{n}" for i, n in enumerate(HUMAN_CAPSULE_NAMES)]


def test_shape_is_that_of_an_adult_about_1_75_m_tall(shape):
    seg, r = shape.segments, shape.radii
    assert seg.shape == (6, 2, 3) and r.shape == (6,)
    top = np.max(seg[:, :, 2] + r[:, None])
    bottom = np.min(seg[:, :, 2] - r[:, None])
    assert 1.70 <= top <= 1.80
    assert 0.0 <= bottom <= 0.05  # the feet touch (not pierce) the floor
    assert 0.08 <= r[0] <= 0.15  # a head, not a balloon
    assert 0.12 <= r[1] <= 0.25  # the torso is the thickest capsule
    assert r[1] == r.max()
    shoulders = abs(seg[2, 0, 1] - seg[3, 0, 1])
    assert 0.3 <= shoulders <= 0.5
    arm = np.linalg.norm(seg[2, 1] - seg[2, 0])
    assert 0.5 <= arm <= shape.reach <= 0.8
    leg = np.linalg.norm(seg[4, 1] - seg[4, 0])
    assert 0.7 <= leg <= 1.0


def test_right_capsules_are_on_the_bodys_right_and_left_on_its_left(shape):
    """Body frame: x forward, y left."""
    seg = shape.segments
    assert np.all(seg[2, :, 1] < 0) and np.all(seg[4, :, 1] < 0)  # right arm, right leg
    assert np.all(seg[3, :, 1] > 0) and np.all(seg[5, :, 1] > 0)  # left arm, left leg
    np.testing.assert_allclose(shape.right_shoulder, seg[RIGHT_ARM, 0])


# ---- pose -------------------------------------------------------------------------------------
def test_human_capsules_at_the_origin_facing_x_are_the_body_frame_shape(shape):
    np.testing.assert_allclose(human_capsules(HumanPose(0.0, 0.0, 0.0), shape), shape.segments, atol=1e-15)


def test_human_capsules_rotate_by_yaw_about_z_and_translate_on_the_floor(shape, rng):
    for _ in range(10):
        x, y, yaw = rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi)
        seg = human_capsules(HumanPose(x, y, yaw), shape)
        c, s = np.cos(yaw), np.sin(yaw)
        b = shape.segments
        np.testing.assert_allclose(seg[..., 0], c * b[..., 0] - s * b[..., 1] + x, atol=1e-12)
        np.testing.assert_allclose(seg[..., 1], s * b[..., 0] + c * b[..., 1] + y, atol=1e-12)
        np.testing.assert_allclose(seg[..., 2], b[..., 2], atol=1e-15)  # heights do not change


def test_a_quarter_turn_makes_the_body_face_plus_y(shape):
    seg = human_capsules(HumanPose(0.0, 0.0, np.pi / 2), shape)
    # the right arm (body -y) ends up at world +x, the left one at world -x
    assert seg[2, 0, 0] > 0.1 and seg[3, 0, 0] < -0.1
    np.testing.assert_allclose(body_rotation(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_a_human_facing_the_robot_has_the_right_hand_at_plus_y(shape):
    """The scenarios' convention: yaw = pi faces -x (the robot), the right side is then +y."""
    seg = human_capsules(HumanPose(1.0, 0.0, np.pi), shape)
    assert np.all(seg[2, :, 1] > 0) and np.all(seg[3, :, 1] < 0)


def test_right_hand_moves_the_end_of_the_right_arm_capsule_only(shape):
    pose = HumanPose(1.0, 0.2, np.pi)
    free = human_capsules(pose, shape)
    hand = shoulder_world(pose, shape) + np.array([-0.3, 0.1, -0.2])  # within reach
    pose.right_hand = hand
    seg = human_capsules(pose, shape)
    np.testing.assert_allclose(seg[RIGHT_ARM, 1], hand, atol=1e-15)
    np.testing.assert_allclose(seg[RIGHT_ARM, 0], free[RIGHT_ARM, 0], atol=1e-15)  # the shoulder stays
    others = [i for i in range(6) if i != RIGHT_ARM]
    np.testing.assert_array_equal(seg[others], free[others])


def test_right_hand_out_of_reach_is_clamped_to_the_reach_along_the_same_direction(shape):
    pose = HumanPose(1.0, 0.0, np.pi)
    shoulder = shoulder_world(pose, shape)
    wanted = shoulder + np.array([-2.0, 0.5, 0.3])
    pose.right_hand = wanted
    hand = human_capsules(pose, shape)[RIGHT_ARM, 1]
    assert np.linalg.norm(hand - shoulder) == pytest.approx(shape.reach, rel=1e-12)
    d_want = (wanted - shoulder) / np.linalg.norm(wanted - shoulder)
    np.testing.assert_allclose((hand - shoulder) / shape.reach, d_want, atol=1e-12)


def test_right_hand_is_kept_above_the_floor(shape):
    pose = HumanPose(0.0, 0.0, 0.0)
    shape_low = HumanShape(reach=2.0)  # long enough to reach the floor
    hand = clamp_hand(pose, shape_low, np.array([0.3, -0.3, -0.5]))
    assert hand[2] == pytest.approx(shape_low.radii[RIGHT_ARM])
    seg = human_capsules(HumanPose(0.0, 0.0, 0.0, right_hand=np.array([0.3, -0.3, -0.5])), shape_low)
    assert seg[RIGHT_ARM, 1, 2] - shape_low.radii[RIGHT_ARM] >= -1e-15


def test_clamp_hand_leaves_a_reachable_hand_alone_and_does_not_alias_its_input(shape):
    pose = HumanPose(0.5, 0.5, 1.0)
    hand = shoulder_world(pose, shape) + np.array([0.1, 0.1, -0.3])
    kept = hand.copy()
    out = clamp_hand(pose, shape, hand)
    np.testing.assert_array_equal(out, kept)
    out[0] += 1.0
    np.testing.assert_array_equal(hand, kept)


def test_human_capsules_writes_into_out_when_given(shape):
    out = np.zeros((6, 2, 3))
    ret = human_capsules(HumanPose(0.3, -0.2, 0.7), shape, out=out)
    assert ret is out
    np.testing.assert_array_equal(out, human_capsules(HumanPose(0.3, -0.2, 0.7), shape))


# ---- velocity estimate --------------------------------------------------------------------------
def walk(shape, v, t):
    return human_capsules(HumanPose(1.0 + v[0] * t, v[1] * t, np.pi), shape)


def test_velocity_estimator_first_sample_gives_zero_velocity(shape):
    est = VelocityEstimator()
    out = est.update(walk(shape, (0.6, 0.0), 0.0), DT)
    assert out.shape == (6, 2, 3)
    assert np.all(out == 0.0)


def test_velocity_estimator_second_sample_is_one_low_pass_step_of_the_difference(shape):
    est = VelocityEstimator(time_constant=0.04)
    est.update(walk(shape, (0.6, 0.0), 0.0), DT)
    out = est.update(walk(shape, (0.6, 0.0), DT), DT)
    alpha = DT / (DT + 0.04)
    np.testing.assert_allclose(out[..., 0], alpha * 0.6, rtol=1e-9)
    np.testing.assert_allclose(out[..., 1:], 0.0, atol=1e-12)


def test_velocity_estimator_converges_to_a_constant_velocity(shape):
    est = VelocityEstimator()
    v = np.array([-0.6, 0.25])
    for k in range(200):
        out = est.update(walk(shape, v, k * DT), DT)
    np.testing.assert_allclose(out[..., 0], v[0], rtol=1e-6)
    np.testing.assert_allclose(out[..., 1], v[1], rtol=1e-6)
    np.testing.assert_allclose(out[..., 2], 0.0, atol=1e-9)


def test_velocity_estimator_clips_each_component_to_max_speed(shape):
    est = VelocityEstimator(max_speed=3.0)
    for k in range(200):
        out = est.update(walk(shape, (5.0, -4.0), k * DT), DT)  # fast, but well below a teleport
    np.testing.assert_allclose(out[..., 0], 3.0, rtol=1e-6)
    np.testing.assert_allclose(out[..., 1], -3.0, rtol=1e-6)
    assert np.max(np.abs(out)) <= 3.0 + 1e-12


def test_velocity_estimator_resets_on_a_teleport_and_then_tracks_again(shape):
    est = VelocityEstimator()
    for k in range(100):
        est.update(walk(shape, (0.6, 0.0), k * DT), DT)
    assert np.max(np.abs(est.velocity)) > 0.5
    jumped = human_capsules(HumanPose(4.0, 3.0, 0.0), shape)  # metres in one tick
    out = est.update(jumped, DT)
    assert np.all(out == 0.0)
    # the next sample differences from the new place: no spike
    moved = human_capsules(HumanPose(4.0 + 0.6 * DT, 3.0, 0.0), shape)
    out = est.update(moved, DT)
    assert np.max(np.abs(out)) <= 0.6 + 1e-9


def test_velocity_estimator_reset_forgets_the_previous_sample(shape):
    est = VelocityEstimator()
    for k in range(50):
        est.update(walk(shape, (0.6, 0.0), k * DT), DT)
    est.reset()
    assert np.all(est.velocity == 0.0)
    assert np.all(est.update(walk(shape, (0.6, 0.0), 1.0), DT) == 0.0)


def test_velocity_estimator_does_not_keep_a_reference_to_the_callers_array(shape):
    est = VelocityEstimator()
    pts = walk(shape, (0.0, 0.0), 0.0)
    est.update(pts, DT)
    pts += 0.001  # the caller reuses its buffer (a 0.125 m/s step if it were aliased)
    out = est.update(walk(shape, (0.0, 0.0), 0.0), DT)
    assert np.all(out == 0.0)
