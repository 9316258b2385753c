"""``hamron table1`` on tiny untrained checkpoints and two episodes: the table's shape, and every
figure traced back to an evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hamron.cli import main
from hamron.evaluate import evaluate
from hamron.policy.registry import load_policy
from hamron.sim.scenario import load_scenario
from hamron.table1 import HEADINGS, METRICS, RATES, ROWS, SEEDS, SETTINGS, checkpoint_dir, seed_interval
from tests.helpers import save_network_checkpoint

ARCH_OF = {"lidar_nav_1r": "lidar_nav", "height_1r": "height", "hamron_1r": "hamron", "hamron_3r": "hamron"}
EPISODES = 2


def drive_ahead(net) -> None:
    """Untrained, but driving ahead at full speed: short episodes, different per seed."""
    actor = [p for n, p in net.named_parameters() if n.startswith("actor")]
    actor[-2].normal_(0.0, 0.3)
    actor[-1].copy_(torch.tensor([3.0, 0.0]))  # the last layer's bias: tanh(3) = full speed ahead


def make_checkpoints(root, rows=ROWS):
    sc = load_scenario("paper_default")
    for i, row in enumerate(rows):
        for s in SEEDS:
            save_network_checkpoint(checkpoint_dir(root, row, s), ARCH_OF[row.key], sc.with_robots(row.trained_robots), 100 * i + s, drive_ahead)


def run_table1(*args) -> int:
    return main(["table1", *map(str, args)])


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("table1")
    make_checkpoints(tmp / "ckpt")
    assert run_table1("--checkpoints", tmp / "ckpt", "--episodes", EPISODES, "--seed", 3, "--jobs", 2, "--out", tmp / "t.md", "--json", tmp / "t.json") == 0
    return tmp, (tmp / "t.md").read_text(), json.loads((tmp / "t.json").read_text())


def test_the_markdown_has_the_papers_two_blocks_rows_and_columns(table):
    _, md, _ = table
    blocks = md.split("\n## ")[1:]
    assert [b.splitlines()[0] for b in blocks] == [f"{t}" for t in ("Single-robot setting (1 robot, 15 humans, 15 obstacles)", "Multi-robot setting (3 robots, 15 humans, 15 obstacles)")]
    for block, setting in zip(blocks, SETTINGS, strict=True):
        rows = [line for line in block.splitlines() if line.startswith("| ")]
        header, body = rows[0], rows[1:]
        assert header.count("|") == len(METRICS) + 3 and all(HEADINGS[m] in header for m in METRICS)
        ours = [r for r in body if not r.startswith("| *paper*")]
        assert [r.split(" | ")[0][2:] for r in ours] == [row.label for row in ROWS]
        papers = [r for r in body if r.startswith("| *paper*")]
        assert len(papers) == sum(row.paper[setting] is not None for row in ROWS)  # HAMRON(3) has no single-robot figure
        for r in body:
            assert r.count("|") == len(METRICS) + 3
        assert all("3 seeds" in r for r in ours)
    assert "| *paper* | | 0.69 | 0.25 | 0.05 | 15.75 | 15.75 | 12.25 | 12.03 | 12.03 |" in md  # HAMRON(3), multi-robot


def test_every_figure_is_the_mean_of_its_seeds_evaluations(table):
    _, _, data = table
    assert data["episodes"] == EPISODES and data["seed"] == 3
    for setting, robots in SETTINGS.items():
        block = data["settings"][setting]
        assert block["robots"] == robots
        for row in ROWS:
            entry = block["rows"][row.key]
            assert sorted(entry["seeds"]) == [str(s) for s in SEEDS]
            for s, ev in entry["seeds"].items():
                assert ev["robot_episodes"] == EPISODES * robots
                assert ev["checkpoint"].endswith(f"{row.key}_s{s}")
            for m in METRICS:
                values = [ev["metrics"][m] for ev in entry["seeds"].values() if ev["metrics"][m] is not None]
                fig = entry["figures"][m]
                if not values:
                    assert fig["mean"] is None
                    continue
                assert fig["seeds"] == len(values) and fig["mean"] == pytest.approx(np.mean(values))
                if len(values) > 1 and np.ptp(values) > 0:
                    assert fig["low"] <= fig["mean"] <= fig["high"] and fig["low"] < fig["high"]
                    assert fig["low"] >= 0 and (m not in RATES or fig["high"] <= 1)


def test_a_cell_equals_an_evaluation_made_here(table):
    tmp, _, data = table
    row = next(r for r in ROWS if r.key == "height_1r")
    sc = load_scenario("paper_default").with_robots(3)
    path = checkpoint_dir(tmp / "ckpt", row, 1)
    m = evaluate(load_policy(str(path), sc.sim), sc, episodes=EPISODES, seed=3).summary()
    got = data["settings"]["multi"]["rows"]["height_1r"]["seeds"]["1"]["metrics"]
    for k in ("success", "collision", "timeout", "intrusion_ratio", "intrusion_ratio_pred", "travel_length_all"):
        assert got[k] == pytest.approx(m[k].mean)
    seeds = data["settings"]["multi"]["rows"]["height_1r"]["seeds"]
    assert len({json.dumps(s["metrics"]) for s in seeds.values()}) > 1  # seeds are different policies


def test_missing_checkpoints_are_named_and_partial_marks_their_rows(tmp_path, capsys):
    make_checkpoints(tmp_path / "ckpt", rows=[r for r in ROWS if r.key == "hamron_3r"])
    assert run_table1("--checkpoints", tmp_path / "ckpt", "--episodes", 1, "--out", tmp_path / "t.md") == 2
    err = capsys.readouterr().err
    assert "checkpoints missing" in err and "lidar_nav_1r_s0" in err
    assert not (tmp_path / "t.md").exists()
    assert run_table1("--checkpoints", tmp_path / "ckpt", "--episodes", 1, "--jobs", 1, "--partial", "--out", tmp_path / "t.md") == 0
    md = (tmp_path / "t.md").read_text()
    assert md.count("not trained yet") == 2 * 3  # three rows missing, in both settings
    assert "| HAMRON (trained with 3 robots, MARL) | 3 robots, 3 seeds |" in md


def test_seed_intervals_stay_inside_the_figures_range():
    rate = seed_interval([0.10, 0.30], "collision")  # 2 seeds: mean 0.2, t half-width 1.27
    assert rate["mean"] == pytest.approx(0.2) and rate["low"] == 0.0 and rate["high"] == 1.0
    length = seed_interval([12.0, 12.5, None], "travel_time")  # a seed without successes has no travel time
    assert length["seeds"] == 2 and length["low"] > 0 and length["high"] > 12.5
    assert seed_interval([None, None], "travel_time")["mean"] is None
