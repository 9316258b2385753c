import json

import numpy as np
import pytest

from hamron.sim.scenario import (
    Scenario,
    ScenarioError,
    check_name,
    list_scenarios,
    load_scenario,
    parse_scenario,
    save_scenario,
)
from hamron.sim.simulator import Simulator
from hamron.sim.spawn import GenerationError

SHIPPED = ["paper_default", "open_crossing", "corridor", "doorway", "dense_crowd"]


def test_shipped_scenarios_present():
    assert set(SHIPPED) <= set(list_scenarios())


def test_paper_default_matches_the_paper():
    sc = load_scenario("paper_default")
    assert sc.num_obstacles == 15 and sc.num_humans == 15
    assert sc.sim.lidar.fov_deg == 230 and sc.sim.detection.fov_deg == 360
    assert sc.sim.reward.collision == -1 and sc.sim.reward.success == 10
    assert sc.with_robots(1).num_robots == 1 and sc.with_robots(10).num_robots == 10


def test_unknown_field_is_refused_with_its_name():
    data = json.loads(load_scenario("paper_default").model_dump_json())
    data["humans"]["cuont"] = 3
    with pytest.raises(ScenarioError, match=r"humans\.cuont"):
        parse_scenario(json.dumps(data))


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"arena_size": -1}, "arena_size"),
        ({"obstacles": {"random": {"count": -2}}}, "obstacles.random.count"),
        ({"humans": {"mode": "dancing"}}, "humans.mode"),
        ({"robots": {"count": 0}}, "at least one robot"),
        ({"robots": {"fixed": [{"start": [9, 0], "goal": [0, 0]}]}}, r"robots.fixed\[0\].start"),
        ({"obstacles": {"fixed": [{"x": 0, "y": 0, "radius": 1}]}, "robots": {"fixed": [{"start": [-3, 0], "goal": [0.5, 0]}]}}, "inside obstacles"),
        ({"obstacles": {"random": {"count": 400}}}, "too crowded"),
        ({"name": "../evil"}, "name"),
    ],
)
def test_malformed_scenarios_name_field_and_reason(patch, field):
    data = {"name": "x", "robots": {"count": 1}}
    data.update(patch)
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(json.dumps(data))


def test_not_json():
    with pytest.raises(ScenarioError, match="not valid JSON"):
        parse_scenario("{nope")


@pytest.mark.parametrize("name", ["../x", "a/b", "", ".hidden", "x" * 80, "a b"])
def test_bad_names_refused(name):
    with pytest.raises(ScenarioError):
        check_name(name)


def test_save_load_round_trip(tmp_path):
    sc = load_scenario("doorway")
    path = save_scenario(sc, tmp_path, name="copy")
    back = load_scenario("copy", tmp_path)
    assert back.model_copy(update={"name": "doorway"}) == sc
    assert not list(tmp_path.glob("*.tmp"))  # written atomically, nothing left behind
    assert path.name == "copy.json"


def test_unknown_scenario_lists_known():
    with pytest.raises(ScenarioError, match="paper_default"):
        load_scenario("nope")


def test_infeasible_generation_is_an_error_not_a_hang():
    # Passes the area bound, but a 5 m arena has no two points 8 m apart (min_goal_distance).
    sc = Scenario.model_validate({"name": "tight", "arena_size": 5.0, "robots": {"count": 1}})
    with pytest.raises(GenerationError, match=r"min_goal_distance.*in 20 fresh layouts"):
        Simulator(sc, 2).reset(np.random.default_rng(0))
