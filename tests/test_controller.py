"""Behaviour of the integrated controller (JPC + safety filter + replan) on the shipped scenarios:
what a user of the paper's method expects to see."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from jssa.controller import Controller, ControllerConfig
from jssa.dynamics import TAU
from jssa.human import RIGHT_ARM, HumanPose, HumanShape
from jssa.metrics import closest_approach, person_segments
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
    """Table I, on the paper's filter: lambda2 relaxes it when the human decelerates (d-ddot holds
    the tangential term (|v_rel|^2 - d-dot^2) / d >= 0, which lowers phi). (The guard comes to the
    same closest distance, 0.400 m, on both settings: here its rows cannot all be met on 379
    ticks, and the relaxed QP decides.)"""
    sc = load_scenario("approach_retreat")
    near = [run_scenario(sc, "jssa", IndexParams(lambda1=8.0, lambda2=l2), robot=robot, paper=True).metrics[
        "min_distance"] for l2 in (1.0, 8.0)]
    assert near[1] < near[0] - 0.02  # (0.208 m against 0.263 m)


def test_pick_and_place_progresses_and_stays_safe(robot):
    sc = load_scenario("pick_place")
    res = run_scenario(sc, "jssa", robot=robot)
    m = res.metrics
    assert m["min_distance"] >= D_MIN
    assert m["task_progress"] >= 4  # waypoints reached
    assert m["max_jerk_ratio"] <= 1.0 + 1e-9


def test_handover_delivers_the_tool_and_only_the_receiving_hand_comes_within_d_min(robot):
    sc = load_scenario("handover")
    res = run_scenario(sc, "jssa", robot=robot)
    m = res.metrics
    assert m["handover_delivered"] and m["task_progress"] == 1.0
    assert m["tool_goal_error_m"] < 0.02
    assert m["robot_caused_violation_ticks"] == 0
    # the hand rises into the tool waiting beside it (2-3 s): that hand may come close (its row
    # caps the speed toward it), the rest of the person keeps the full guard
    log = res.log
    q_k = np.vstack([np.radians(sc.start_deg), log.q[:-1]])          # the state each tick started from
    robot_segments = np.array([robot.capsule_segments(q) for q in q_k])
    humans = person_segments(sc, len(log.t), TAU)
    radii = np.array([c.radius for c in robot.capsules])
    rest = np.arange(6) != RIGHT_ARM
    shape = HumanShape()
    assert closest_approach(robot_segments, radii, humans[:, rest], shape.radii[rest]) >= D_MIN
    assert m["min_distance"] < D_MIN  # (the hand does reach the tool: the check above is not vacuous)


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


def test_an_unknown_algorithm_is_refused_and_keeps_the_filter_and_its_shield(robot):
    from jssa.safety import InvalidParameter

    ctrl = Controller(robot, "home")
    before = (ctrl.filter, ctrl.shield)
    for name, constraints in (("mpc", None), ("jssa", "some")):
        with pytest.raises(InvalidParameter):
            ctrl.set_algorithm(name, constraints=constraints)
        assert (ctrl.filter, ctrl.shield) == before and ctrl.guarded


def _same_output(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))


@pytest.mark.parametrize("algorithm, paper, constraints, kind", [
    ("jssa", False, "single", "GuardFilter"), ("jssa", True, "single", "JSSAFilter"),
    ("jssa", True, "all", "MultiJSSAFilter"), ("ssa", False, "single", "SSAFilter"),
    ("ssm", True, "single", "SSMFilter"), ("cbf", False, "all", "CBFFilter"), ("none", True, "single", "NoFilter"),
])
def test_every_filter_the_controller_builds_answers_the_one_call_as_its_own_call_form(robot, algorithm, paper,
                                                                                       constraints, kind):
    """`jssa.filters.controller_filter` builds the filter (and the shield only for the default
    guard); `apply(FilterInput)` gives what the filter's own `__call__` gives with the pairs its
    form takes (the critical pair; the candidates nearby; everything and U for the guard)."""
    from jssa.filters import controller_filter
    from jssa.geometry import Obstacle
    from jssa.human import human_capsules
    from jssa.safety import FilterInput, admissible_jerk

    table = Obstacle("box", center=np.array([0.55, 0.0, 0.45]), size=np.array([0.4, 1.2, 0.9]))
    config = ControllerConfig(algorithm=algorithm, paper=paper, constraints=constraints)
    ctrl = Controller(robot, "home", config, [table], start=np.radians([0, 30, -10, 0, -60, 0]))
    assert type(ctrl.filter).__name__ == kind and (ctrl.shield is not None) == (kind == "GuardFilter") == ctrl.guarded

    def build():
        return controller_filter(algorithm, robot, config.params, config.tau, paper=paper, constraints=constraints,
                                 activation=config.activation, guard=config.guard, distance=ctrl.distance,
                                 chain=ctrl.chain)[0]

    q, dq, ddq = robot.home + np.radians([5, 20, -10, 0, -30, 0]), np.full(6, 0.3), np.full(6, -0.5)
    u_nom = np.linspace(-300.0, 300.0, 6)
    for x_person in (1.2, 0.75, 0.55):
        seg = human_capsules(HumanPose(x_person, 0.1, np.pi), ctrl.human_shape)
        vel = np.zeros_like(seg)
        vel[..., 0] = -0.8  # walking at the arm
        robot.prepare(q, dq, ddq)
        pair = ctrl.distance.critical_pair(seg, vel, ctrl._person_pairs if ctrl.guarded else None,
                                           q=q if ctrl.guarded else None)
        bounds = admissible_jerk(ddq, robot.limits, config.tau, q, dq)
        a, b = build(), build()
        for given in (bounds, None):  # U given, or computed by the filter that needs it
            out = a.apply(FilterInput(q, dq, ddq, u_nom, pair, ctrl.distance, seg, vel, given, config.activation))
            if kind == "GuardFilter":
                ref = b(q, dq, ddq, u_nom, pair, ctrl.distance, seg, vel, bounds)
            elif kind in ("SSMFilter", "MultiJSSAFilter"):
                ref = b(q, dq, ddq, u_nom, pair, b.candidate_pairs(ctrl.distance, seg, vel, config.activation))
            else:
                ref = b(q, dq, ddq, u_nom, pair)
            assert _same_output(out, ref), (x_person, given is None)


def test_the_registry_names_every_algorithm_and_the_filters_do_not_import_it():
    import subprocess
    import sys
    from pathlib import Path

    from jssa.filters import FILTERS
    from jssa.scenario import ALGORITHMS

    for name in ALGORITHMS:  # every name a scenario, the command line or the page takes builds its filter
        assert FILTERS[name].name == name
    code = ("import sys, jssa.safety, jssa.baselines, jssa.multi, jssa.guard; "
            "print(sorted(m for m in ('jssa.filters', 'jssa.controller') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    r = subprocess.run([sys.executable, "-c", "import sys, jssa.safety; print('jssa.baselines' in sys.modules)"],
                       capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr


def test_a_human_path_that_teleports_does_not_kick_the_velocity_estimate(robot):
    """A person standing 2.5 m away is at 1.2 m one tick later and stands there: the controller
    refuses the jump until it is confirmed, then takes it without a velocity (the estimate
    restarts at zero; a kick of the 1.3 m over one tick would read as a person running in)."""
    sc = copy.deepcopy(load_scenario("approach_retreat"))
    sc.path = np.array([[0.0, 2.5, 0.0, np.pi], [1.0, 2.5, 0.0, np.pi], [1.008, 1.2, 0.0, np.pi], [3.0, 1.2, 0.0, np.pi]])
    sc.duration = 2.0
    res = run_scenario(sc, "jssa", robot=robot)
    assert res.metrics["violation_ticks"] == 0
    ctrl = Controller(robot, "home")
    speeds = []
    for k in range(int(round(2.0 / ctrl.config.tau))):
        ctrl.step(sc.human_pose(k * ctrl.config.tau))
        speeds.append(np.abs(ctrl.humans.velocity).max())
    assert max(speeds) < 1e-9          # the person never moved but for the jump


def test_a_confirmed_jump_restarts_the_velocity_estimate_even_below_the_estimators_teleport_speed(robot):
    """With max_jump = 0.1 m a 0.2 m jump (25 m/s over one tick, below the estimator's own
    teleport threshold of 30 m/s) is refused, then confirmed: the controller restarts the
    estimate, so the person who stands at the new place has no velocity."""
    ctrl = Controller(robot, "home", ControllerConfig(max_jump=0.1))
    for _ in range(5):
        ctrl.step(HumanPose(2.0, 0.0, np.pi))
    for _ in range(ctrl.config.reacquire_ticks + 3):
        ctrl.step(HumanPose(1.8, 0.0, np.pi))
    assert ctrl.refused_poses == ctrl.config.reacquire_ticks - 1
    assert np.abs(ctrl.humans.velocity).max() < 1e-9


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


def test_a_person_standing_beside_the_working_arm_sees_the_guard_switch_at_most_once_a_second(robot):
    sc = load_scenario("pick_place")
    for x, y in ((0.9, 0.0), (0.95, 0.4)):
        standing = dataclasses.replace(sc, path=np.array([[0.0, x, y, np.pi], [12.0, x, y, np.pi]]), right_hand=None)
        m = run_scenario(standing, "jssa", robot=robot).metrics
        assert m["active_switches"] <= standing.duration       # at most one a second
        assert m["violation_ticks"] == 0 and m["waypoints_reached"] >= 3  # and the work goes on


def test_a_planning_error_is_kept_and_the_host_is_asked_again_after_its_delay(robot):
    """The host's planner fails (a goal it cannot reach in its limits, say): the tick goes on with
    the arm at rest, the error is kept in `last_error`, no plan is loaded, and the host is asked
    again `host_delay` later (and its plan loaded once it has one)."""
    from jssa.jpc import PlanningError
    from jssa.tasks import HomeTask

    class Failing(HomeTask):
        fail = True

        def __init__(self, *args):
            super().__init__(*args)
            self.calls = []

        def plan(self, x, hand):
            self.calls.append(len(self.calls))
            if self.fail:
                raise PlanningError("no plan within the limits")
            return super().plan(x, hand)

    ctrl = Controller(robot, "home", start=robot.home + np.radians([10, 0, 0, 0, 0, 0]))
    task = Failing(robot, ctrl.planner)
    ctrl.set_task(task)
    far = HumanPose(3.0, 0.0, np.pi)
    delay_ticks = math.ceil(ctrl.config.host_delay / ctrl.config.tau - 1e-9)   # 13 ticks of 8 ms
    ticks = [ctrl.step(far) for _ in range(2 * delay_ticks + 1)]
    assert ctrl.last_error == "no plan within the limits"
    assert len(task.calls) == 3                               # at tick 0, after one delay, after two
    assert not any(t.host_replan for t in ticks) and ctrl.host_replans == 0
    assert np.all(ctrl.dq == 0) and np.all(ctrl.ddq == 0)     # at rest where it started
    task.fail = False
    ticks = [ctrl.step(far) for _ in range(delay_ticks + 1)]
    assert sum(t.host_replan for t in ticks) == 1 and ctrl.host_replans == 1


def test_a_person_who_walked_into_the_arm_gets_no_plan_that_moves_it_into_another_part_of_them(robot):
    """Campaign episode 149 at 1.6 m/s: the person walks into the pedestal and on into the tool.
    Plans that kept the closest pair's distance (from a moving arm, or after a stop) pushed the
    tool into the person's other arm for 13-15 ticks; with someone within d_min no plan loads."""
    from jssa.campaign import CampaignConfig, episode

    cfg = CampaignConfig(v_max=1.6)
    m = run_scenario(episode(149, cfg), "jssa", cfg.index_params("jssa"), robot=robot).metrics
    assert m["human_caused_violation_ticks"] > 0 and m["robot_caused_violation_ticks"] == 0


def test_a_person_standing_inside_the_arm_is_not_backed_out_of_into_their_other_arm(robot):
    """Campaign episode 893 at 1.6 m/s: the person stands with their body inside the wrist and
    their left arm around the tool. The rows back the wrist out of the body, which the shield
    took while the closest pair got clearer, and the tool went into the left arm (5 robot-caused
    ticks at -0.09 m). The shield now compares person capsule by person capsule."""
    from jssa.campaign import CampaignConfig, episode

    cfg = CampaignConfig(v_max=1.6)
    m = run_scenario(episode(893, cfg), "jssa", cfg.index_params("jssa"), robot=robot).metrics
    assert m["human_caused_violation_ticks"] > 0 and m["robot_caused_violation_ticks"] == 0


def test_the_guard_replans_as_often_in_time_at_1_khz_as_at_125_hz(robot):
    """The guard's rolling replans and its quiet time are durations: over the first 3 s of the
    handover the host plans about as many times at tau = 1 ms as at 8 ms (in ticks they would
    be eight times as many)."""
    from jssa.guard import GUARD_INDEX
    from jssa.simulation import controller_for

    sc = load_scenario("handover")
    counts = {}
    for tau in (0.008, 0.001):
        ctrl = controller_for(sc, robot, "jssa", GUARD_INDEX, tau)
        for k in range(int(round(3.0 / tau))):
            ctrl.step(sc.human_pose(k * tau))
        counts[tau] = ctrl.host_replans
    assert counts[0.008] >= 5
    assert counts[0.001] <= 2 * counts[0.008], counts
