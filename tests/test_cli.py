import json

from hamron.cli import main


def test_simulate_json(capsys):
    assert main(["simulate", "--scenario", "open_crossing", "--robots", "2", "--policy", "straight", "--episodes", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["robot_episodes"] == 6 and 0 <= out["metrics"]["success"]["mean"] <= 1


def test_simulate_table(capsys):
    assert main(["simulate", "--scenario", "open_crossing", "--policy", "straight", "--episodes", "2"]) == 0
    assert "success" in capsys.readouterr().out


def test_scenario_validate_and_show(tmp_path, capsys):
    assert main(["scenario", "validate", "scenarios/doorway.json"]) == 0
    png = tmp_path / "d.png"
    assert main(["scenario", "show", "scenarios/doorway.json", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_scenario_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "bad", "robots": {"count": 1}, "humanz": {}}))
    assert main(["scenario", "validate", str(bad)]) == 2
    assert "humanz" in capsys.readouterr().err


def test_unknown_policy(capsys):
    assert main(["simulate", "--policy", "nope", "--episodes", "1"]) == 2
    assert "nope" in capsys.readouterr().err
