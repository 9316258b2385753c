"""Training across layouts (``TrainConfig.scenario_mix``): the config and its option, a run on a
two-scenario mixture that resumes exactly (one process and two), its checkpoint (the mixture
stored, the main component as ``scenario``) evaluated on each component, the per-scenario
evaluation scalars, and the refusals."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from hamron.cli import main
from hamron.evaluate import evaluate
from hamron.policy.checkpoint import POLICY_FILE, TRAINING_FILE, load_checkpoint_policy, read_checkpoint
from hamron.sim.mixture import MixedVectorEnv
from hamron.sim.scenario import Scenario, ScenarioError
from hamron.train.cli import option_text, parse_weights
from hamron.train.config import TrainConfig
from hamron.train.ppo import Trainer
from tests.helpers import make_scenario
from tests.train.test_ppo import tiny_config, tiny_scenario
from tests.train.test_training_checkpoint import assert_same, without_clocks


def open_room() -> Scenario:
    """tiny_scenario's 2 robots in a room with a wall and 3 walking humans (N = 5 against 3), a
    shorter episode (12 steps against 20)."""
    sc = make_scenario(
        robots=[((-4.0, 4.0), (4.0, -4.0)), ((4.0, 4.0), (-4.0, -4.0))],
        humans=[((-5.0, -2.0), (5.0, -2.0)), ((5.0, 2.0), (-5.0, 2.0)), ((0.0, -5.0), (0.0, 5.0))],
        walls=[(-1.0, 0.0, 1.0, 0.0)],
        max_steps=12,
    )
    return sc.model_copy(update={"name": "room"})


def mix_scenarios() -> dict[str, Scenario]:
    return {"tiny": tiny_scenario().model_copy(update={"name": "tiny"}), "room": open_room()}


def mix_config(**kw) -> TrainConfig:
    """3 environments (2 tiny, 1 room) of 2 robots, 4 updates of 16 steps."""
    return tiny_config(
        **({"num_envs": 3, "total_steps": 4 * 16 * 3 * 2, "scenario_mix": {"tiny": 2.0, "room": 1.0}} | kw)
    )


# ------------------------------------------------------------------ config


def test_weights_are_validated_by_name():
    assert TrainConfig(scenario_mix={"paper_default": 0.4, "corridor": 0}).scenario_mix == {
        "paper_default": 0.4,
        "corridor": 0.0,
    }
    for bad, match in (
        ({"a": -0.5}, "scenario_mix.a\n  Input should be greater than or equal to 0"),
        ({"a": float("nan")}, "scenario_mix.a\n  Input should be a finite number"),
        ({"a": float("inf")}, "scenario_mix.a\n  Input should be a finite number"),
        ({"a": 0.0, "b": 0.0}, "scenario_mix: give at least one scenario with a weight > 0"),
        ({}, "scenario_mix: give at least one scenario with a weight > 0"),
    ):
        with pytest.raises(ValidationError, match=match):
            TrainConfig(scenario_mix=bad)
    with pytest.raises(
        ValidationError,
        match=r"3 scenarios with weight > 0 need at least 3 environments in each process, not 2 \(num_envs 4 / workers 2\)",
    ):
        TrainConfig(scenario_mix={"a": 1, "b": 1, "c": 1}, num_envs=4, workers=2)


def test_the_option_parses_and_writes_name_weight_pairs():
    text = "paper_default=0.4, corridor=0.2,doorway=0.2,dense_crowd=0.2"
    weights = parse_weights(text)
    assert weights == {"paper_default": 0.4, "corridor": 0.2, "doorway": 0.2, "dense_crowd": 0.2}
    assert (
        option_text("scenario_mix", weights)
        == "--scenario-mix paper_default=0.4,corridor=0.2,doorway=0.2,dense_crowd=0.2"
    )
    assert parse_weights(option_text("scenario_mix", weights).split(" ", 1)[1]) == weights
    for bad, match in (
        ("paper_default", "NAME=WEIGHT pairs"),
        ("a=1,a=2", "'a' is given twice"),
        ("a=x", "weight of 'a' must be a number, not 'x'"),
    ):
        with pytest.raises(argparse.ArgumentTypeError, match=match):
            parse_weights(bad)


def test_the_trainer_refuses_an_unknown_name_and_unequal_robot_counts(tmp_path):
    with pytest.raises(ScenarioError, match="scenario_mix: unknown scenario 'no_such_layout'"):
        Trainer(mix_config(scenario_mix={"paper_default": 1.0, "no_such_layout": 1.0}), tmp_path / "a")
    three = open_room().with_robots(3)
    with pytest.raises(ValueError, match="component 'room' has 3 robots, 'tiny' has 2"):
        Trainer(mix_config(robots=None), tmp_path / "b", mix_scenarios=mix_scenarios() | {"room": three})
    with pytest.raises(ValueError, match="takes its scenarios from mix_scenarios, not scenario"):
        Trainer(mix_config(), tmp_path / "c", scenario=tiny_scenario())


def test_cli_refuses_scenario_with_a_mixture(tmp_path, capsys):
    assert (
        main(["train", "--run", str(tmp_path / "r"), "--scenario", "corridor", "--scenario-mix", "paper_default=1"])
        == 2
    )
    assert "give --scenario or --scenario-mix, not both" in capsys.readouterr().err
    assert (
        main(["train", "--run", str(tmp_path / "r"), "--scenario-mix", "paper_default=1,nowhere=1", "--num-envs", "2"])
        == 2
    )
    assert "scenario_mix: unknown scenario 'nowhere'" in capsys.readouterr().err


# ------------------------------------------------------------------ training


def test_a_mixture_run_trains_resumes_exactly_and_its_checkpoint_runs_on_each_component(tmp_path):
    a = Trainer(mix_config(), tmp_path / "a", mix_scenarios=mix_scenarios())
    assert isinstance(a.env, MixedVectorEnv) and a.env.names == ["tiny", "room"]
    assert [sl.stop - sl.start for sl in a.env.slices] == [2, 1] and a.env.max_steps.tolist() == [20, 20, 12]
    assert a.scenario.name == "tiny" and a.obs.nodes.shape == (3, 2, 5, 16)  # padded to room's N
    a.train(progress=False)
    b = Trainer(mix_config(), tmp_path / "b", mix_scenarios=mix_scenarios())
    b.train(progress=False, stop_after=2)
    assert b.update == 2
    saved = read_checkpoint(tmp_path / "b" / TRAINING_FILE)
    assert [c["name"] for c in saved["scenario_mix"]] == ["tiny", "room"] and saved["scenario"]["name"] == "tiny"
    assert saved["env"]["mixture"] == [{"name": "tiny", "num_envs": 2}, {"name": "room", "num_envs": 1}]
    del b
    c = Trainer.from_checkpoint(tmp_path / "b")
    assert c.update == 2 and c.mix_scenarios == a.mix_scenarios
    c.train(progress=False)
    assert c.update == a.update == 4 and c.global_step == a.global_step
    for (k, pa), (_, pc) in zip(a.net.state_dict().items(), c.net.state_dict().items(), strict=True):
        assert torch.equal(pa, pc), k
    for ea, ec in zip(a.env.envs, c.env.envs, strict=True):
        np.testing.assert_array_equal(ea.state.robot_pos, ec.state.robot_pos)
        np.testing.assert_array_equal(ea.state.human_pos, ec.state.human_pos)
    assert_same(
        without_clocks(read_checkpoint(tmp_path / "a" / TRAINING_FILE)),
        without_clocks(read_checkpoint(tmp_path / "b" / TRAINING_FILE)),
    )
    # The export runs as a policy on each component (each with its own node count).
    for sc in mix_scenarios().values():
        policy = load_checkpoint_policy(tmp_path / "a" / POLICY_FILE, sc.sim)
        log = evaluate(policy, sc, episodes=2, seed=0)
        assert len(log) == 2 * sc.num_robots


def test_waypoints_and_robots_apply_to_every_component(tmp_path):
    t = Trainer(mix_config(waypoints=True, total_steps=1), tmp_path / "w", mix_scenarios=mix_scenarios())
    assert all(sc.sim.planner.enabled for sc in t.mix_scenarios.values()) and t.scenario.sim.planner.enabled
    assert all(env.state.plans is not None for env in t.env.envs)
    t = Trainer(
        mix_config(scenario_mix={"paper_default": 1.0, "corridor": 3.0}, robots=2, num_envs=4, total_steps=1),
        tmp_path / "r",
    )
    assert [sc.num_robots for sc in t.mix_scenarios.values()] == [2, 2] and t.R == 2
    assert t.scenario.name == "corridor" and t.env.names == ["paper_default", "corridor"]
    assert [sl.stop - sl.start for sl in t.env.slices] == [1, 3]


class Recorder:
    """What the trainer sends to its recording: scalars and evaluation frames."""

    def __init__(self):
        self.scalars: dict[str, list[tuple[int, float]]] = {}
        self.episodes: set[tuple[int, int | None]] = set()

    def log_scalars(self, step, scalars):
        for k, v in scalars.items():
            self.scalars.setdefault(k, []).append((step, v))

    def log_world(self, sim_time, frame, step, *, episode=None):
        self.episodes.add((step, episode))

    def flush(self):
        pass


def test_evaluation_draws_each_component_and_logs_its_rates(tmp_path):
    rec = Recorder()
    t = Trainer(mix_config(eval_every=2), tmp_path / "e", mix_scenarios=mix_scenarios(), recorder=rec)
    t.train(progress=False)
    per_update = t.batch_steps
    assert rec.episodes == {(2 * per_update, 0), (2 * per_update, 1), (4 * per_update, 0), (4 * per_update, 1)}
    for name in ("tiny", "room"):
        for rate in ("success_rate", "collision_rate"):
            values = rec.scalars[f"scenarios/{name}/{rate}"]
            assert [s for s, _ in values] == [2 * per_update, 4 * per_update] and all(
                0.0 <= v <= 1.0 for _, v in values
            )
    assert "charts/SPS" in rec.scalars  # the run's own scalars go on


def test_an_overlapped_mixture_run_collects_every_component_and_resumes_exactly(tmp_path):
    with Trainer(mix_config(overlap=True), tmp_path / "a", mix_scenarios=mix_scenarios()) as a:
        stats = [a.run_update()[0] for _ in range(4)]
    assert any(s.get("charts/episodes", 0) > 0 for s in stats)  # the rollout process's episodes reach the learner
    with Trainer(mix_config(overlap=True), tmp_path / "b", mix_scenarios=mix_scenarios()) as b:
        b.train(progress=False, stop_after=2)
    saved = read_checkpoint(tmp_path / "b" / TRAINING_FILE)
    assert saved["env"]["mixture"] == [{"name": "tiny", "num_envs": 2}, {"name": "room", "num_envs": 1}]
    with Trainer(mix_config(overlap=True), tmp_path / "c", mix_scenarios=mix_scenarios()) as c:
        c.train(progress=False)
    with Trainer.from_checkpoint(tmp_path / "b") as d:
        d.train(progress=False)
    assert_same(
        without_clocks(read_checkpoint(tmp_path / "c" / TRAINING_FILE)),
        without_clocks(read_checkpoint(tmp_path / "b" / TRAINING_FILE)),
    )


def test_two_workers_each_take_their_share_and_resume_exactly(tmp_path):
    cfg = dict(num_envs=4, workers=2, total_steps=4 * 16 * 4 * 2)
    with Trainer(mix_config(**cfg), tmp_path / "a", mix_scenarios=mix_scenarios()) as a:
        a.train(progress=False)
    with Trainer(mix_config(**cfg), tmp_path / "b", mix_scenarios=mix_scenarios()) as b:
        assert [sl.stop - sl.start for sl in b.env.slices] == [1, 1]  # 2 environments per process
        b.train(progress=False, stop_after=2)
    saved = read_checkpoint(tmp_path / "b" / TRAINING_FILE)
    assert saved["workers"][0]["env"]["mixture"] == [{"name": "tiny", "num_envs": 1}, {"name": "room", "num_envs": 1}]
    with Trainer.from_checkpoint(tmp_path / "b") as c:
        c.train(progress=False)
    assert c.update == a.update == 4
    assert_same(
        without_clocks(read_checkpoint(tmp_path / "a" / TRAINING_FILE)),
        without_clocks(read_checkpoint(tmp_path / "b" / TRAINING_FILE)),
    )


def test_hamron_train_on_a_mixture_resumes_and_exports(tmp_path, monkeypatch, capsys):
    """The command line end to end: a mixture of two shipped scenarios, recorded (an evaluation
    episode per component), resumed with a larger budget, exported."""
    from hamron.recording.reader import read_scalars

    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path))
    run = tmp_path / "runs" / "mix"
    small = [
        "--robots",
        "2",
        "--num-envs",
        "2",
        "--rollout-steps",
        "16",
        "--chunk-len",
        "8",
        "--num-minibatches",
        "2",
        "--no-progress",
    ]
    update = 2 * 2 * 16
    args = ["--scenario-mix", "open_crossing=1,corridor=1", *small, "--eval-every", "1"]
    assert main(["train", "--run", str(run), "--steps", str(update), *args]) == 0
    assert "training a mixture of open_crossing (1 envs), corridor (1 envs)" in capsys.readouterr().out
    assert (
        main(
            [
                "train",
                "--run",
                str(run),
                "--resume",
                "--steps",
                str(2 * update),
                "--scenario-mix",
                "open_crossing=1,corridor=1",
                "--no-progress",
            ]
        )
        == 0
    )
    data = read_checkpoint(run / TRAINING_FILE)
    assert data["progress"]["update"] == 2 and data["train_config"]["scenario_mix"] == {
        "open_crossing": 1.0,
        "corridor": 1.0,
    }
    assert data["scenario"]["name"] == "open_crossing" and [c["name"] for c in data["scenario_mix"]] == [
        "open_crossing",
        "corridor",
    ]
    scalars = read_scalars(run / "train.rrd")
    assert [s for s, _ in scalars["scenarios/corridor/success_rate"]] == [update, 2 * update]
    assert main(["train", "--run", str(run), "--resume", "--scenario-mix", "open_crossing=1,corridor=2"]) == 2
    assert "--scenario-mix open_crossing=1.0,corridor=2.0 differs from the run's saved value" in capsys.readouterr().err
    out = tmp_path / "checkpoints" / "mix"
    assert main(["export", "--run", str(run), "--out", str(out), "--episodes", "1"]) == 0
    assert [c["name"] for c in read_checkpoint(out / POLICY_FILE)["scenario_mix"]] == ["open_crossing", "corridor"]
