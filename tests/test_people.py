"""Several people (issue 6): [[humans]] in scenarios, every person's capsules in the distance."""

import numpy as np
import pytest

from jssa.controller import Controller
from jssa.geometry import human_agent_id, human_index
from jssa.human import HumanPose
from jssa.scenario import ScenarioError, dump_scenario, load_scenario
from jssa.simulation import run_scenario

TWO = """name = "two_people"
duration = 9.0
[robot]
task = "home"
[[humans]]
path = [[0.0, 2.5, 0.0, 3.1416], [3.0, 0.72, 0.0, 3.1416], [4.0, 0.72, 0.0, 3.1416], [7.0, 2.5, 0.0, 3.1416]]
[[humans]]
path = [[0.0, 0.4, -2.5, 1.5708], [3.5, 0.4, -0.55, 1.5708], [5.0, 0.4, -0.55, 1.5708], [8.0, 0.4, -2.5, 1.5708]]
right_hand = [[0.0, 0.5, -2.3, 1.0], [3.5, 0.45, -0.3, 1.3], [5.0, 0.45, -0.3, 1.3], [8.0, 0.5, -2.3, 1.0]]
"""


@pytest.fixture
def two(tmp_path):
    p = tmp_path / "two.toml"
    p.write_text(TWO)
    return p


def test_agent_ids_number_each_persons_capsules_from_1_and_11():
    assert [human_agent_id(0, c) for c in range(6)] == [1, 2, 3, 4, 5, 6]
    assert [human_agent_id(1, c) for c in range(6)] == [11, 12, 13, 14, 15, 16]
    assert [human_index(human_agent_id(p, c)) for p in range(3) for c in range(6)] == list(range(18))


def test_a_scenario_of_two_people_loads_and_round_trips(two, tmp_path):
    sc = load_scenario(two)
    assert sc.people == 2
    poses = sc.human_poses(3.5)
    assert poses[0].x == pytest.approx(0.72) and poses[1].y == pytest.approx(-0.55)
    assert poses[0].right_hand is None and poses[1].right_hand is not None
    back = tmp_path / "back.toml"
    back.write_text(dump_scenario(sc))
    sc2 = load_scenario(back)
    assert sc2.people == 2
    np.testing.assert_array_equal(sc2.others[0][0], sc.others[0][0])


def test_human_and_humans_together_is_one_clear_error(two, tmp_path):
    p = tmp_path / "both.toml"
    p.write_text(TWO + '[human]\npath = [[0.0, 2.0, 0.0, 0.0]]\n')
    with pytest.raises(ScenarioError, match=r"both.toml: human: .*one of the two"):
        load_scenario(p)


def test_every_person_is_guarded_and_the_second_can_be_the_critical_one(two, robot):
    sc = load_scenario(two)
    guarded = run_scenario(sc, "jssa", robot=robot)
    assert guarded.metrics["violation_ticks"] == 0
    assert np.any(guarded.log.agent_id > 10)  # person 2's capsules were the critical pair at times
    assert run_scenario(sc, "none", robot=robot).metrics["violation_ticks"] > 0


def test_a_controller_for_two_people_wants_two_poses(robot):
    ctrl = Controller(robot, "home", people=2)
    ctrl.step([HumanPose(2.0, 0.0, np.pi), HumanPose(0.0, 2.0, -np.pi / 2)])
    with pytest.raises(ValueError, match="1 human poses for a controller of 2 people"):
        ctrl.step(HumanPose(2.0, 0.0, np.pi))
