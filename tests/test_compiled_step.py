"""jssa.compiled_step: the compiled pieces of a tick around the filter (the people's capsules and
velocity, the shield's choice, the integration) give what their Python references give."""

from __future__ import annotations

import numpy as np
import pytest

from jssa import compiled, compiled_step
from jssa.dynamics import step_joints
from jssa.geometry import DistanceModel
from jssa.human import HumanPose, PeopleEstimate, human_capsules
from jssa.shield import BrakingShield


def _pose(rng, shape, x0=1.0):
    """A person near the arm: a hand target in half the poses (some out of reach, some below the
    floor), measured capsules in a tenth."""
    pose = HumanPose(x0 + rng.uniform(-0.4, 0.4), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi))
    r = rng.random()
    if r < 0.5:
        pose.right_hand = np.array([pose.x, pose.y, 0.0]) + rng.uniform([-1.2, -1.2, -0.2], [1.2, 1.2, 1.8])
    elif r < 0.6:
        pose.segments = human_capsules(pose, shape) + rng.normal(scale=0.02, size=(6, 2, 3))
    return pose


@pytest.mark.parametrize("people, clip", [(1, None), (2, None), (2, 0.1)])
def test_the_compiled_people_are_the_reference_s_capsules_and_velocity(shape, rng, people, clip):
    """Walks with small steps, a hand that moves, teleports (the estimate restarts), a reset: the
    capsules and the velocity agree on every sample to round-off."""
    ref, fast = PeopleEstimate(shape, clip), compiled_step.CompiledPeople(shape, people, clip)
    poses = [_pose(rng, shape, 1.0 + i) for i in range(people)]
    moved = 0.0
    for k in range(300):
        for p in poses:
            p.x += rng.normal(scale=0.004)
            p.y += rng.normal(scale=0.004)
            p.yaw += rng.normal(scale=0.01)
            if p.right_hand is not None:
                p.right_hand = p.right_hand + rng.normal(scale=0.005, size=3)
        if k % 97 == 50:                      # a teleport
            poses[0].x += 2.0
        if k == 200:
            ref.reset()
            fast.reset()
        if k % 41 == 0:                       # a new kind of pose now and then
            poses[-1] = _pose(rng, shape, poses[-1].x)
        a_seg, a_vel = ref(poses, 0.008)
        b_seg, b_vel = fast(poses, 0.008)
        np.testing.assert_allclose(b_seg, a_seg, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b_vel, a_vel, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.velocity, ref.velocity, rtol=0, atol=1e-9)
        moved = max(moved, float(np.abs(a_vel).max()))
    assert moved > 0.05                        # the estimate was not zero all along
    if clip is not None:
        assert moved <= clip


def test_the_people_kernel_keeps_a_hand_within_reach_and_above_the_floor(shape):
    fast = compiled_step.CompiledPeople(shape, 1)
    pose = HumanPose(1.0, 0.0, 0.0, right_hand=np.array([5.0, 0.0, -3.0]))
    seg, _ = fast([pose], 0.008)
    shoulder, hand = seg[2]
    assert np.linalg.norm(hand - shoulder) == pytest.approx(shape.reach, abs=1e-12)
    assert hand[2] >= shape.radii[2] - 1e-15


def test_the_compiled_integration_is_the_reference_s_bit_for_bit(rng):
    for _ in range(50):
        q, dq, ddq, u = (rng.normal(size=6) for _ in range(4))
        a = np.array(step_joints(q, dq, ddq, u, 0.008))
        b = compiled_step.step_joints(q, dq, ddq, u, 0.008)
        assert np.array_equal(a, b)


def test_the_compiled_shield_chooses_as_the_reference_does(robot, shape, rng):
    """Random states with a person near and far, random commands in U: the same choice (keep or
    brake) and the same jerk; both choices are seen."""
    chain = compiled.SerialChain.from_robot(robot)
    dm = DistanceModel(robot, shape.radii)
    ref = BrakingShield(robot, dm.movable, dm.human_radii, 0.05, 0.02, 0.008)
    fast = BrakingShield(robot, dm.movable, dm.human_radii, 0.05, 0.02, 0.008, chain=chain)
    jmax = robot.limits.jerk
    seen = {True: 0, False: 0}
    for _ in range(300):
        q = robot.home + rng.uniform(-0.8, 0.8, 6)
        dq, ddq = rng.uniform(-1.0, 1.0, 6), rng.uniform(-3.0, 3.0, 6)
        seg = human_capsules(HumanPose(rng.uniform(0.3, 1.6), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi)),
                             shape)
        vel = rng.normal(scale=0.3, size=seg.shape)
        d_person = rng.uniform(0.0, 1.5)    # (the closest pair's distance, as the filter found it)
        lo, hi = -jmax, jmax
        u = rng.uniform(-1.0, 1.0, 6) * jmax
        a_u, a_b = ref((q, dq, ddq), u, lo, hi, seg, vel, d_person)
        b_u, b_b = fast((q, dq, ddq), u, lo, hi, seg, vel, d_person)
        assert b_b == a_b
        np.testing.assert_allclose(b_u, a_u, rtol=0, atol=1e-9 * jmax.max())
        seen[bool(a_b)] += 1
    assert seen[True] >= 10 and seen[False] >= 10
    assert fast.brakes == ref.brakes == seen[True]


def test_who_moved_compiled_is_the_reference_s_on_every_tick_below_d_min(robot):
    """The shipped scenarios under the paper's filter, the guard and no filter at all (the arm
    then drives into the person): on every tick with a person pair below d_min, the compiled test
    of who moved gives the reference's answer, and both answers occur."""
    from jssa.guard import default_params
    from jssa.scenario import load_scenario
    from jssa.simulation import controller_for

    answers = {True: 0, False: 0}
    for name in ("approach_retreat", "pick_place", "handover"):
        for algo, paper in (("jssa", True), ("jssa", False), ("none", False)):
            sc = load_scenario(name)
            ctrl = controller_for(sc, robot, algo, default_params(algo, paper), 0.008, paper=paper)
            d_min = ctrl.config.params.d_min
            for k in range(int(round(sc.duration / 0.008))):
                tick = ctrl.step(sc.human_pose(k * 0.008))
                d = ctrl.distance.person_distances()
                if not d.min() < d_min:
                    continue
                q, dq, _ = ctrl._x_k
                fast = ctrl._moves_toward(ctrl.distance.compiled_rows, d, d_min, q, dq, 0.05)
                ref = ctrl._robot_moves_toward(d, tick.human_segments, ctrl.humans.velocity)
                assert fast == ref, (name, paper, k)
                answers[ref] += 1
    assert answers[True] >= 5 and answers[False] >= 5, answers


def test_a_capped_clearance_is_the_exact_one_cut_at_the_cap(robot, shape, rng):
    """`jssa.compiled._clearance` with a cap (the shield's d_min + margin) gives min(exact, cap),
    overall and per person capsule, for people near and far, still and moving."""
    chain = compiled.SerialChain.from_robot(robot)
    dm = DistanceModel(robot, shape.radii)
    k = compiled.CompiledShieldKernels(chain, np.flatnonzero(dm.movable))
    below = 0
    for _ in range(200):
        qs = robot.home + rng.uniform(-0.8, 0.8, (6, 6))
        times = np.linspace(0.0, 0.4, 6)
        seg = human_capsules(HumanPose(rng.uniform(0.2, 1.2), rng.uniform(-0.6, 0.6), rng.uniform(-np.pi, np.pi)),
                             shape)
        vel = rng.normal(scale=0.5, size=seg.shape)
        cap = rng.uniform(0.02, 0.3)
        exact_h, capped_h = np.empty(len(seg)), np.empty(len(seg))
        exact = compiled._clearance(*k._chain_args, k.robot_radii, qs, times, seg, vel, dm.human_radii, True, exact_h,
                                    np.inf)
        capped = compiled._clearance(*k._chain_args, k.robot_radii, qs, times, seg, vel, dm.human_radii, True,
                                     capped_h, cap)
        assert capped == pytest.approx(min(exact, cap), abs=1e-12)
        np.testing.assert_allclose(capped_h, np.minimum(exact_h, cap), rtol=0, atol=1e-12)
        below += int((exact_h < cap).sum())
    assert below >= 100     # capsules below the cap were seen, not only far ones
