"""The metrics of a run: who moved into whom, the guard's switches."""

import numpy as np

from jssa.controller import HUMAN_CAUSED, ROBOT_CAUSED
from jssa.dynamics import TAU
from jssa.metrics import format_table, run_metrics
from jssa.simulation import RunLog

D_MIN = 0.05


def quiet_log(robot, ticks: int) -> RunLog:
    """A run of the arm at rest at home, the person 0.5 m away and the table 0.02 m under the
    tool (the critical pair, below d_min on every tick)."""
    log = RunLog(ticks)
    log.t[:] = np.arange(ticks) * TAU
    log.q[:] = robot.home
    log.d[:] = 0.02
    log.d_person[:] = 0.5
    return log


def test_ticks_below_d_min_are_of_the_person_and_split_by_who_moved_into_whom(robot):
    log = quiet_log(robot, 20)
    log.d_person[3:6] = [0.04, 0.01, -0.02]   # the arm drives in
    log.violation[3:6] = ROBOT_CAUSED
    log.d_person[10:12] = [0.03, 0.049]       # the person walks in
    log.violation[10:12] = HUMAN_CAUSED
    m = run_metrics(log, robot.limits, D_MIN, TAU, robot.home)
    assert m["violation_ticks"] == 5            # the table below d_min does not count
    assert m["robot_caused_violation_ticks"] == 3
    assert m["human_caused_violation_ticks"] == 2
    assert m["collision_ticks"] == 1
    assert m["min_person_distance"] == -0.02
    assert m["min_distance"] == 0.02            # Table I's distance stays the critical pair's
    assert "ticks below d_min: robot- / human-caused  3 / 2" in format_table(m)


def test_active_switches_count_the_idle_to_active_edges(robot):
    log = quiet_log(robot, 12)
    log.active[:] = [1, 1, 0, 0, 1, 0, 1, 1, 1, 0, 0, 1]
    assert run_metrics(log, robot.limits, D_MIN, TAU, robot.home)["active_switches"] == 4
    log.active[:] = False
    assert run_metrics(log, robot.limits, D_MIN, TAU, robot.home)["active_switches"] == 0
