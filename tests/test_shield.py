"""jssa.shield: the braking shield after the QP, and the plan check before a plan is loaded."""

from __future__ import annotations

import numpy as np
import pytest

from jssa.braking import brake_jerk
from jssa.controller import Controller, ControllerConfig
from jssa.dynamics import TAU, step_joints
from jssa.geometry import capsule_clearance, movable_capsules
from jssa.human import HumanPose, human_capsules
from jssa.safety import admissible_jerk
from jssa.shield import BrakingShield

D_MIN, MARGIN = 0.05, 0.01


@pytest.fixture(scope="module")
def shield(robot, shape):
    return BrakingShield(robot, movable_capsules(robot), shape.radii, D_MIN, MARGIN, TAU)


def _clearance(robot, shield, q, seg, shape):
    arm = robot.capsule_segments(q)[shield.movable]
    return float(capsule_clearance(arm, shield.robot_radii, seg, shape.radii).min())


def test_far_from_everyone_the_command_passes_untouched(robot, shield, shape):
    seg = human_capsules(HumanPose(3.0, 0.0, np.pi), shape)
    x = (robot.home, np.full(6, 0.5), np.zeros(6))
    u = np.full(6, 3.0)
    lo, hi = admissible_jerk(x[2], robot.limits, TAU, *x[:2])
    out, braked = shield(x, u, lo, hi, seg, np.zeros_like(seg), 2.0)
    assert not braked and out is u


def test_an_arm_driven_into_a_standing_person_stops_short_of_d_min(robot, shield, shape, rng):
    """The shield's promise: from a state whose brake path is clear, a nominal that drives the
    arm at full jerk into a person standing still never brings any movable capsule within d_min
    of them; every tick the shield overrides is the brake of `brake_jerk`."""
    trials = 0
    while trials < 5:
        q = robot.home + rng.uniform(-0.3, 0.3, 6)
        pose = HumanPose(rng.uniform(0.6, 1.0), rng.uniform(-0.4, 0.4), np.pi)
        seg = human_capsules(pose, shape)
        target = np.array([pose.x, pose.y, 1.1])
        still = np.zeros_like(seg)
        x = (q, np.zeros(6), np.zeros(6))
        if _clearance(robot, shield, q, seg, shape) < 0.3:
            continue
        trials += 1
        lim = robot.limits
        worst, brakes = np.inf, 0
        for _ in range(250):
            lo, hi = admissible_jerk(x[2], lim, TAU, x[0], x[1])
            # the nominal: the tool at 1 m/s straight at the person's chest
            J = robot.point_kinematics(x[0], x[1], x[2], robot.capsule_joint[4], robot.capsule_in_joint[4][1]).J
            e = target - robot.tool_position(x[0])
            v_want = np.linalg.pinv(J) @ (e / np.linalg.norm(e))
            u_nom = np.clip(300.0 * (v_want - x[1]) - 40.0 * x[2], lo, hi)
            d_now = _clearance(robot, shield, x[0], seg, shape)
            u, braked = shield(x, u_nom, lo, hi, seg, still, d_now)
            if braked:
                brakes += 1
                assert np.allclose(u, np.clip(brake_jerk(x[1], x[2], lim.acceleration, lim.jerk, TAU), lo, hi))
            x = step_joints(*x, u, TAU)
            worst = min(worst, _clearance(robot, shield, x[0], seg, shape))
        assert worst >= D_MIN - 1e-3, f"the arm reached {worst:.4f} m"
        assert brakes > 0


def test_a_plan_through_a_person_waits_until_they_leave(robot, shape):
    """The guard's host plan is not loaded while its path would bring the arm within d_min +
    plan_margin of a person as they stand (counted in plans_held); it loads once they leave."""
    ctrl = Controller(robot, "home", ControllerConfig(), start=np.radians([40, 30, -10, 0, -80, 0]))
    tool = robot.tool_position(robot.home)
    in_the_way = HumanPose(tool[0] + 0.3, tool[1], np.pi)
    for _ in range(40):
        tick = ctrl.step(in_the_way)
        assert not tick.host_replan
    assert ctrl.plans_held > 0
    assert np.allclose(ctrl.q, np.radians([40, 30, -10, 0, -80, 0]))
    away = HumanPose(3.0, 0.0, np.pi)
    loaded = False
    for _ in range(200):
        loaded |= ctrl.step(away).host_replan
    assert loaded
