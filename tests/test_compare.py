"""hamron compare: policies x scenarios, each cell from its own evaluation."""

from __future__ import annotations

import json

import pytest

from hamron.cli import main as hamron_main
from hamron.compare import compare, parse_policy, parse_scenario, render_markdown
from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.scenario import load_scenario


def test_specs_parse_and_bad_seeds_are_refused():
    assert parse_policy("orca+waypoints") == ("orca", True)
    assert parse_policy("hamron_paper_default_3r") == ("hamron_paper_default_3r", False)
    assert parse_scenario("procedural@20000", 0) == ("procedural", 20000)
    assert parse_scenario("doorway", 5) == ("doorway", 5)
    with pytest.raises(ValueError, match="evaluation seed"):
        parse_scenario("doorway@x", 0)


def test_every_cell_is_its_own_evaluation(tmp_path):
    result = compare(["straight", "orca+waypoints"], ["doorway", "procedural@7"], robots=None, episodes=2, seed=3, jobs=1, log=lambda m: None)
    cells = result["cells"]
    assert set(cells) == {"straight", "orca+waypoints"} and all(set(c) == {"doorway", "procedural@7"} for c in cells.values())
    assert cells["straight"]["doorway"]["waypoints"] is False
    assert cells["orca+waypoints"]["doorway"]["waypoints"] is True
    assert cells["straight"]["procedural@7"]["waypoints"] is True  # the scenario file plans
    assert cells["straight"]["procedural@7"]["seed"] == 7 and cells["straight"]["doorway"]["seed"] == 3
    sc = load_scenario("doorway")
    direct = evaluate(load_policy("straight", sc.sim), sc, episodes=2, seed=3).summary()
    assert cells["straight"]["doorway"]["figures"]["success"]["mean"] == pytest.approx(direct["success"].mean)
    assert cells["straight"]["doorway"]["robot_episodes"] == 6
    text = render_markdown(result)
    assert text.count("\n| ") == 3  # heading row and one row per policy
    assert "procedural (seed 7)" in text and "doorway (seed 3)" in text


def test_the_cli_writes_markdown_and_json(tmp_path, capsys):
    out, js = tmp_path / "t.md", tmp_path / "t.json"
    code = hamron_main(["compare", "--policy", "straight", "--scenario", "corridor", "--episodes", "1", "--jobs", "1", "--out", str(out), "--json", str(js)])
    assert code == 0
    assert out.read_text().startswith("# Policies across scenarios")
    assert json.loads(js.read_text())["cells"]["straight"]["corridor"]["robot_episodes"] == 3
    assert hamron_main(["compare", "--policy", "no_such_policy", "--scenario", "corridor", "--episodes", "1", "--jobs", "1"]) == 2
    assert "no_such_policy" in capsys.readouterr().err
