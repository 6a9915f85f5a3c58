"""Behaviour of the integrated controller (JPC + safety filter + replan) on the shipped scenarios:
what a user of the paper's method expects to see."""

from __future__ import annotations

import dataclasses

import copy

import numpy as np
import pytest

from jssa.controller import Controller, ControllerConfig
from jssa.human import HumanPose
from jssa.robot import RobotModel
from jssa.safety import IndexParams
from jssa.scenario import load_scenario
from jssa.simulation import run_scenario

D_MIN = 0.05


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def approach(robot):
    sc = load_scenario("approach_retreat")
    runs = {algo: run_scenario(sc, algo, robot=robot) for algo in ("jssa", "none", "ssa")}
    runs["paper"] = run_scenario(sc, "jssa", robot=robot, paper=True)
    return runs


def human_closest_time(sc) -> float:
    """When the scenario's human is nearest the robot base (s)."""
    return float(sc.path[np.argmin(np.hypot(sc.path[:, 1], sc.path[:, 2])), 0])


def test_jssa_keeps_the_distance_above_d_min_on_approach_retreat(approach):
    m = approach["jssa"].metrics
    assert m["min_distance"] >= D_MIN
    assert m["violation_ticks"] == 0 and m["collision_ticks"] == 0


def test_without_a_filter_the_human_comes_closer_than_d_min(approach):
    assert approach["none"].metrics["min_distance"] < D_MIN
    assert approach["none"].metrics["violation_ticks"] > 0


def test_jssa_triggers_while_the_human_approaches(approach):
    res = approach["jssa"]
    first = res.metrics["first_trigger_s"]
    assert first is not None
    assert first < human_closest_time(res.scenario)
    # at the first trigger the human is still walking toward the arm: d is falling
    k = int(round(first / 0.008))
    assert res.log.d_dot[k] < 0


def test_jssa_moves_the_arm_away_from_the_human(approach, robot):
    """While the filter acts the arm leaves its home posture and the tool gets further from the
    human than it would be at home."""
    log = approach["jssa"].log
    dev = np.degrees(np.max(np.abs(log.q - robot.home), axis=1))
    assert dev.max() > 5.0
    k = int(np.argmin(log.d))
    tool_now = robot.tool_position(log.q[k])
    tool_home = robot.tool_position(robot.home)
    human = log.agent_point[k]
    assert np.linalg.norm(tool_now - human) > np.linalg.norm(tool_home - human) + 0.05


def test_jssa_returns_home_after_the_human_leaves(approach):
    assert approach["jssa"].metrics["final_joint_error_deg"] < 0.5


@pytest.mark.parametrize("algo", ["jssa", "ssa", "none"])
def test_no_command_exceeds_the_jerk_bound(approach, algo):
    assert approach[algo].metrics["max_jerk_ratio"] <= 1.0 + 1e-9


def test_jssa_holds_the_acceleration_and_speed_limits(approach):
    m = approach["jssa"].metrics
    assert m["max_acceleration_ratio"] <= 1.0 + 1e-9
    assert m["max_velocity_ratio"] <= 1.0 + 1e-9


def test_the_arm_stays_within_its_joint_range(approach, robot):
    log = approach["jssa"].log
    assert np.all(log.q >= robot.limits.lower - 1e-9) and np.all(log.q <= robot.limits.upper + 1e-9)


def test_ssa_saturates_the_jerk_more_often_than_jssa(approach):
    assert approach["ssa"].metrics["ticks_at_jerk_bound"] > approach["jssa"].metrics["ticks_at_jerk_bound"]


def test_the_papers_filter_replans_on_its_first_inactive_tick_then_the_host_after_its_delay(approach):
    log = approach["paper"].log
    internal = np.flatnonzero(log.internal_replan)
    host = np.flatnonzero(log.host_replan)
    assert internal.size > 0 and host.size > 1  # the first host plan is the initial one
    # every internal replan on a filter release follows an active tick
    releases = [k for k in internal if k > 0 and log.active[k - 1] and not log.active[k]]
    assert releases
    # the host's plans after a release come no sooner than its delay (0.1 s = 12.5 ticks)
    later = host[host > releases[0]]
    assert later.size > 0 and (later[0] - releases[0]) * 0.008 >= 0.1 - 1e-9


def test_the_guard_replans_after_six_ticks_without_a_safety_action_and_plans_go_on_meanwhile(approach):
    """The guard's internal replan after a safety action fires on the 6th consecutive tick with
    none (the original's debounce), never on the release itself; the host's plan follows after
    its delay. (While the filter acts with the buffer empty, the arm is brought to rest: the
    replans on active ticks.)"""
    log = approach["jssa"].log
    internal = [k for k in np.flatnonzero(log.internal_replan) if not log.active[k]]
    assert internal
    for k in internal:
        assert log.active[k - 6] and not log.active[k - 5:k + 1].any(), k
    host = np.flatnonzero(log.host_replan)
    later = host[host > internal[0]]
    assert later.size > 0 and (later[0] - internal[0]) * 0.008 >= 0.1 - 1e-9


def test_larger_lambda1_triggers_earlier_as_in_table_i(robot):
    """Table I: the first trigger moves earlier as lambda1 grows (6, 7, 8)."""
    sc = load_scenario("approach_retreat")
    firsts = [run_scenario(sc, "jssa", IndexParams(lambda1=l1, lambda2=6.0), robot=robot).metrics["first_trigger_s"]
              for l1 in (6.0, 7.0, 8.0)]
    assert firsts[0] > firsts[1] > firsts[2]


def test_larger_lambda2_lets_a_decelerating_human_come_closer(robot):
    """Table I and design note 5: lambda2 relaxes the filter when the human decelerates."""
    sc = load_scenario("approach_retreat")
    near = [run_scenario(sc, "jssa", IndexParams(lambda1=8.0, lambda2=l2), robot=robot).metrics["min_distance"]
            for l2 in (1.0, 8.0)]
    assert near[1] < near[0]


def test_pick_and_place_progresses_and_stays_safe(robot):
    sc = load_scenario("pick_place")
    res = run_scenario(sc, "jssa", robot=robot)
    m = res.metrics
    assert m["min_distance"] >= D_MIN
    assert m["task_progress"] >= 4  # waypoints reached
    assert m["max_jerk_ratio"] <= 1.0 + 1e-9


def test_handover_delivers_the_tool_to_the_hand(robot):
    sc = load_scenario("handover")
    res = run_scenario(sc, "jssa", robot=robot)
    m = res.metrics
    assert m["min_distance"] >= D_MIN
    assert m["task_progress"] == 1.0
    assert m["tool_goal_error_m"] < 0.02
    # the filter acts while the hand rises (2-3 s) and the delivery resumes after it lets go
    log = res.log
    rising = (log.t >= 2.0) & (log.t <= 3.5)
    assert log.active[rising].any()
    assert np.any(log.host_replan & (log.t > 3.0))


def test_a_paused_or_stopped_arm_comes_to_rest_with_bounded_jerk(robot):
    ctrl = Controller(robot, "waypoints", waypoints=[np.radians([30, 30, -10, 0, -80, 0]), robot.home])
    far = HumanPose(3.0, 0.0, np.pi)
    for _ in range(40):
        ctrl.step(far)
    assert np.max(np.abs(ctrl.dq)) > 1e-3  # moving
    ctrl.stop()
    ratios = []
    for _ in range(200):
        t = ctrl.step(far)
        ratios.append(np.max(np.abs(t.u) / robot.limits.jerk))
    assert max(ratios) <= 1.0
    assert np.max(np.abs(ctrl.dq)) < 1e-9 and np.max(np.abs(ctrl.ddq)) < 1e-9


def test_swapping_the_algorithm_keeps_the_arm_state(robot):
    ctrl = Controller(robot, "home", ControllerConfig(algorithm="none"))
    pose = HumanPose(2.0, 0.0, np.pi)
    for _ in range(10):
        ctrl.step(pose)
    q = ctrl.q.copy()
    ctrl.set_algorithm("jssa", IndexParams(lambda1=6.0, lambda2=6.0))
    assert ctrl.filter.name == "jssa" and ctrl.config.params.lambda1 == 6.0
    np.testing.assert_array_equal(ctrl.q, q)


def test_an_invalid_parameter_change_is_refused_and_changes_nothing(robot):
    from jssa.safety import InvalidParameter

    ctrl = Controller(robot, "home")
    before = ctrl.filter
    with pytest.raises(InvalidParameter, match="complex"):
        ctrl.set_params(IndexParams(lambda1=1.0, lambda2=3.0))
    assert ctrl.filter is before


def test_a_human_path_that_teleports_does_not_kick_the_velocity_estimate(robot):
    sc = copy.deepcopy(load_scenario("approach_retreat"))
    sc.path = np.array([[0.0, 2.5, 0.0, np.pi], [1.0, 2.5, 0.0, np.pi], [1.008, 1.2, 0.0, np.pi], [3.0, 1.2, 0.0, np.pi]])
    sc.duration = 2.0
    res = run_scenario(sc, "jssa", robot=robot)
    assert res.metrics["violation_ticks"] == 0


def test_lost_tracking_stops_the_arm_with_bounded_jerk_and_it_resumes_when_poses_return(robot):
    wp = [np.radians([30, 30, -10, 0, -80, 0]), robot.home]
    ctrl = Controller(robot, "waypoints", waypoints=wp)
    far = HumanPose(3.0, 0.0, np.pi)
    for _ in range(40):
        ctrl.step(far)
    assert np.max(np.abs(ctrl.dq)) > 1e-3
    ratios, lost = [], []
    for _ in range(150):                      # 1.2 s without a pose
        t = ctrl.step(None)
        ratios.append(np.max(np.abs(t.u) / robot.limits.jerk))
        lost.append(t.tracking_lost)
    assert lost[-1] and not lost[0]           # lost only after the timeout
    assert max(ratios) <= 1.0
    assert np.max(np.abs(ctrl.dq)) < 1e-9     # at rest, and it stays there
    q_rest = ctrl.q.copy()
    for _ in range(100):
        ctrl.step(far)                        # poses are back: the task resumes
    assert not ctrl.tracking_lost
    assert np.max(np.abs(ctrl.q - q_rest)) > 1e-3


@pytest.mark.parametrize("bad", [
    HumanPose(float("nan"), 0.0, np.pi), HumanPose(1.0, float("inf"), np.pi),
    HumanPose(1.0, 0.0, np.pi, np.array([0.5, np.nan, 1.0])),
])
def test_a_non_finite_pose_is_refused_and_counted_and_the_loop_goes_on(robot, bad):
    ctrl = Controller(robot, "home")
    good = HumanPose(2.0, 0.0, np.pi)
    ctrl.step(good)
    tick = ctrl.step(bad)
    assert ctrl.refused_poses == 1
    assert np.isfinite(tick.d) and np.all(np.isfinite(tick.u)) and np.all(np.isfinite(ctrl.q))
    np.testing.assert_allclose(tick.human_segments, ctrl.step(good).human_segments)  # the good pose was held


def test_a_pose_that_jumps_metres_is_refused_until_confirmed(robot):
    ctrl = Controller(robot, "home")
    for _ in range(5):
        ctrl.step(HumanPose(2.5, 0.0, np.pi))
    n = ctrl.config.reacquire_ticks
    ticks = [ctrl.step(HumanPose(0.8, 0.0, np.pi)) for _ in range(n + 2)]
    assert ctrl.refused_poses == n - 1
    held = ticks[0].human_segments[1, 0, 0]   # the core body stayed at 2.5 m while refused
    assert held == pytest.approx(2.5)
    assert ticks[-1].human_segments[1, 0, 0] == pytest.approx(0.8)  # then taken as the new place


# ---- the default guard on the shipped scenarios (issue 10's figures) --------------------------------
def test_the_guard_keeps_d_min_on_approach_retreat_with_at_most_three_switches(approach):
    m = approach["jssa"].metrics
    assert m["min_person_distance"] >= D_MIN and m["violation_ticks"] == 0
    assert 1 <= m["active_switches"] <= 3  # the paper's Fig. 6 has one active window


def test_the_guard_loses_no_waypoint_of_pick_place_when_the_person_is_out_of_the_way(robot):
    sc = load_scenario("pick_place")
    away = dataclasses.replace(sc, path=sc.path + [0.0, 3.0, 0.0, 0.0], right_hand=sc.right_hand + [0.0, 3.0, 0.0, 0.0])
    guarded, free = (run_scenario(away, a, robot=robot).metrics for a in ("jssa", "none"))
    assert guarded["waypoints_reached"] == free["waypoints_reached"] > 0
    assert guarded["active_switches"] == 0


def test_the_guard_delivers_the_handover_without_a_tick_below_d_min(robot):
    m = run_scenario(load_scenario("handover"), "jssa", robot=robot).metrics
    assert m["handover_delivered"] and m["handover_time_s"] < 14.0
    assert m["violation_ticks"] == 0 and m["tool_goal_error_m"] < 0.02
