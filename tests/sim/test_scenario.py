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

SHIPPED = ["paper_default", "open_crossing", "corridor", "doorway", "dense_crowd", "office"]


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
        ({"obstacles": {"random": {"count": 200}}}, "too crowded"),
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


@pytest.mark.parametrize(
    "text, field",
    [
        ('{"name": "x", "robots": {"count": 1}, "obstacles": {"fixed": [{"x": NaN, "y": 5, "radius": 0.5}]}}', r"obstacles\.fixed\.0\.x"),
        ('{"name": "x", "robots": {"fixed": [{"start": [0, Infinity], "goal": [1, 1]}]}}', r"robots\.fixed\.0\.start\.1"),
        ('{"name": "x", "robots": {"count": 1}, "walls": [{"start": [-Infinity, 0], "end": [1, 1]}]}', r"walls\.0\.start\.0"),
        ('{"name": "x", "robots": {"count": 1}, "arena_size": NaN}', "arena_size"),
        ('{"name": "x", "robots": {"count": 1}, "sim": {"human": {"social_force": {"tau": NaN}}}}', r"sim\.human\.social_force\.tau"),
        ('{"name": "x", "robots": {"count": 1}, "sim": {"reward": {"collision": -Infinity}}}', r"sim\.reward\.collision"),
    ],
)
def test_non_finite_numbers_are_refused_with_their_field(text, field):
    # json.loads reads the literals NaN and Infinity; every comparison with NaN is false, so only
    # the schema's finite-number rule keeps such a value out.
    with pytest.raises(ScenarioError, match=f"{field}: Input should be a finite number"):
        parse_scenario(text)


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"arena_size": 1e300}, "arena_size"),  # its square overflowed in the crowding bound
        ({"obstacles": {"fixed": [{"x": 0, "y": 0, "radius": 1e300}]}}, "radius"),
        ({"obstacles": {"random": {"count": 10**30}}}, "obstacles.random.count"),
        ({"sim": {"lidar": {"num_rays": 10**9}}}, "num_rays"),  # numpy's allocation failed
        ({"sim": {"detection": {"horizon": 10**12}}}, "horizon"),
        ({"sim": {"robot": {"pref_speed": 1e300}}}, "pref_speed"),  # the state went non-finite
        ({"humans": {"count": 200, "fixed": [{"start": [0, 0], "goal": [1, 1]}] * 60}}, "humans"),
    ],
)
def test_huge_values_are_refused_by_name(patch, field):
    data = {"name": "x", "robots": {"count": 1}} | patch
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(json.dumps(data))


def test_validate_command_names_the_non_finite_field(tmp_path, capsys):
    from hamron.cli import main

    path = tmp_path / "nan.json"
    path.write_text('{"name": "nan", "robots": {"count": 1}, "obstacles": {"fixed": [{"x": NaN, "y": 5, "radius": 0.5}]}}')
    assert main(["scenario", "validate", str(path)]) != 0
    err = capsys.readouterr().err
    assert "obstacles.fixed.0.x: Input should be a finite number" in err and "Traceback" not in err
