import json
import shutil
from pathlib import Path

import pytest

from hamron.cli import main
from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.metrics import MEANS, RATES, metrics_to_json
from hamron.sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def test_simulate_json_reports_the_evaluation_of_its_arguments(capsys):
    assert main(["simulate", "--scenario", "open_crossing", "--robots", "2", "--policy", "straight", "--episodes", "3", "--seed", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    sc = load_scenario("open_crossing").with_robots(2)
    log = evaluate(load_policy("straight", sc.sim), sc, episodes=3, seed=4)
    assert out["robot_episodes"] == len(log) == 6
    assert out["metrics"] == json.loads(json.dumps(metrics_to_json(log.summary())))
    assert list(out["metrics"]) == list(RATES + MEANS)  # intrusion_ratio_pred and travel_length_all too
    m = out["metrics"]
    assert m["success"]["mean"] + m["collision"]["mean"] + m["timeout"]["mean"] == pytest.approx(1.0)


def test_simulate_table(capsys):
    assert main(["simulate", "--scenario", "open_crossing", "--policy", "straight", "--episodes", "2"]) == 0
    rows = capsys.readouterr().out.splitlines()[2:]  # after the title and the header
    assert [r.split()[0] for r in rows] == list(RATES + MEANS)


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


def test_unknown_policy_lists_the_known_ones(capsys):
    assert main(["simulate", "--policy", "nope", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "orca" in err and "hamron_paper_default_3r" in err


def test_workspace_scenarios_and_checkpoints_are_found_by_name(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default workspace is the current folder
    (tmp_path / "scenarios").mkdir()
    shutil.copy(REPO / "scenarios/open_crossing.json", tmp_path / "scenarios/mine.json")
    assert main(["scenario", "validate", "mine"]) == 0
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)
    assert main(["scenario", "validate", "mine"]) == 2  # not in this workspace
    assert "unknown scenario 'mine'" in capsys.readouterr().err
    assert main(["scenario", "validate", "mine", "--workspace", str(tmp_path)]) == 0
    assert "mine: valid" in capsys.readouterr().out
    # A checkpoint in the workspace's checkpoints/ runs by name, like a shipped one.
    shutil.copytree(REPO / "checkpoints/hamron_paper_default_3r", tmp_path / "checkpoints/copy")
    args = ["simulate", "--scenario", "open_crossing", "--episodes", "1", "--json"]
    assert main([*args, "--policy", "copy", "--workspace", str(tmp_path)]) == 0
    mine = json.loads(capsys.readouterr().out)
    assert main([*args, "--policy", "hamron_paper_default_3r"]) == 0
    assert mine["metrics"] == json.loads(capsys.readouterr().out)["metrics"]  # the same weights


def test_an_unreadable_checkpoint_is_a_one_line_error(tmp_path, capsys):
    good = (REPO / "checkpoints/hamron_paper_default_3r/policy.pt").read_bytes()
    cases = {"truncated.pt": good[: len(good) // 2], "junk.pt": b"\x00\x01 not torch", "empty.pt": b""}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        assert main(["simulate", "--policy", str(tmp_path / name), "--episodes", "1"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"hamron: error: {tmp_path / name}: not a readable checkpoint") and err.count("\n") == 1, err


def test_an_old_checkpoint_is_refused_then_converted_by_one_command(tmp_path, capsys):
    import torch

    from hamron.policy.checkpoint import UNSAFE_FORMAT_VERSION, read_checkpoint

    shipped = REPO / "checkpoints/hamron_paper_default_3r/policy.pt"
    old = tmp_path / "checkpoints/old/policy.pt"
    old.parent.mkdir(parents=True)
    torch.save({**read_checkpoint(shipped), "format_version": UNSAFE_FORMAT_VERSION, "extra": torch.zeros(1).numpy()}, old)
    args = ["simulate", "--scenario", "open_crossing", "--episodes", "1", "--json", "--workspace", str(tmp_path)]
    assert main([*args, "--policy", "old"]) == 2
    err = capsys.readouterr().err
    assert f"hamron checkpoint convert {old}" in err and err.count("\n") == 1
    new = tmp_path / "checkpoints/new/policy.pt"
    assert main(["checkpoint", "convert", str(old), str(new)]) == 0
    assert f"wrote {new}" in capsys.readouterr().out
    assert torch.load(new, weights_only=True)["extra"]["dtype"] == "<f4"  # the array in its safe form
    assert main(["checkpoint", "convert", str(old)]) == 0  # in place
    assert main(["checkpoint", "convert", str(old)]) == 0
    assert "already in checkpoint format 2" in capsys.readouterr().out
    assert main([*args, "--policy", "old"]) == 0
    converted = json.loads(capsys.readouterr().out)["metrics"]
    assert main([*args, "--policy", "hamron_paper_default_3r"]) == 0
    assert converted == json.loads(capsys.readouterr().out)["metrics"]  # the same weights
    assert main(["checkpoint", "convert", str(tmp_path / "nothing.pt")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err


def test_convert_help_says_it_unpickles(capsys):
    with pytest.raises(SystemExit):
        main(["checkpoint", "convert", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "the one command that unpickles an old file" in out and "convert only files you trust" in out


@pytest.mark.parametrize("arch", ["lidar_nav", "height"])
def test_simulate_runs_a_baseline_checkpoint(arch, tmp_path, capsys):
    from hamron.sim.scenario import load_scenario
    from tests.helpers import save_network_checkpoint

    save_network_checkpoint(tmp_path / arch, arch, load_scenario("open_crossing"))
    assert main(["simulate", "--scenario", "open_crossing", "--policy", str(tmp_path / arch), "--episodes", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["policy"] == str(tmp_path / arch) and out["robot_episodes"] == out["robots"]
